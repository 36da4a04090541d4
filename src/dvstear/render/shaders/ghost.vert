#version 330
// Ghost instruments drawn straight into the raw (distorted) endoscope image.
// Each vertex is projected with the camera's own lens model (OpenCV's radial-tangential model,
// rational terms included), so the overlay bends exactly as the video does; meshes are tessellated
// finely enough that straight edges between vertices stay within a fraction of a pixel.
// Only a region of interest (ROI) of the image is rasterised: u_roi = (x0, y0, width, height).
#define MAX_PARTS 16
uniform mat4 u_c_T_part[MAX_PARTS];  // OpenCV camera frame <- part frame
uniform float u_visible[MAX_PARTS];
uniform vec4 u_color[MAX_PARTS];     // rgb, opacity
uniform vec4 u_K;                    // fx, fy, cx, cy
uniform float u_skew;
uniform vec4 u_roi;
uniform vec2 u_near_far;
uniform vec2 u_depth;                // window-depth sub-range of this frame (see GhostRenderer)
uniform float u_ambient;
uniform float u_rim;
uniform float u_specular;
in vec3 in_position;
in vec3 in_normal;
in float in_part;
out vec4 v_shade;  // premultiplied rgb, 1 - opacity

#include "lens.glsl"

void main() {
    int i = int(in_part + 0.5);
    vec4 p = u_c_T_part[i] * vec4(in_position, 1.0);
    // headlight shading (the endoscope's light is at the camera), silhouettes a little more
    // opaque than faces seen head-on so the shape reads through the video
    vec4 c = u_color[i];
    vec3 n = normalize(mat3(u_c_T_part[i]) * in_normal);
    float facing = abs(dot(n, normalize(-p.xyz)));
    float f2 = facing * facing, f4 = f2 * f2, f8 = f4 * f4, f16 = f8 * f8;
    vec3 rgb = clamp(c.rgb * (u_ambient + (1.0 - u_ambient) * facing) + vec3(f16 * f16 * u_specular), 0.0, 1.0);
    float a = clamp(c.a * (1.0 + u_rim * (1.0 - facing)), 0.0, 1.0);
    v_shade = vec4(rgb * a, 1.0 - a);
    float z = p.z;
    // near and far planes as user clip planes: the depth below is remapped to this frame's sub-range,
    // so the clip volume's own z bounds no longer cut at near and far
    gl_ClipDistance[0] = z - u_near_far.x;
    gl_ClipDistance[1] = u_near_far.y - z;
    if (u_visible[i] < 0.5) {
        gl_Position = vec4(0.0, 0.0, 2.0, 1.0);  // outside the clip volume: dropped
        gl_ClipDistance[0] = -1.0;
        return;
    }
    // pixel * z, linear in p (exact clipping at the near plane), plus the lens shift
    vec2 uvz = vec2(u_K.x * p.x + u_skew * p.y + u_K.z * z, u_K.y * p.y + u_K.w * z);
    if (z > 1e-6) {
        vec2 shift = distortion_shift(p.xy / z);
        uvz += vec2(u_K.x * shift.x + u_skew * shift.y, u_K.y * shift.y) * z;
    }
    // ROI pixel centres to NDC; image row 0 at the framebuffer's bottom, so rows read back top first
    float xn = 2.0 * (uvz.x + 0.5 * z - u_roi.x * z) / u_roi.z - z;
    float yn = 2.0 * (uvz.y + 0.5 * z - u_roi.y * z) / u_roi.w - z;
    float zn = u_near_far.x, zf = u_near_far.y;
    // perspective depth (NDC z, times w), then squeezed into the window-depth range u_depth: each
    // frame draws nearer than every earlier frame, so the depth buffer needs no clear per frame
    float zc = ((zf + zn) * z - 2.0 * zf * zn) / (zf - zn);
    float span = u_depth.y - u_depth.x;
    gl_Position = vec4(xn, yn, (2.0 * u_depth.x - 1.0 + span) * z + span * zc, z);
}
