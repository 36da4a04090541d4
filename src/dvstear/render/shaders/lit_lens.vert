#version 330
// The twin's lit scene drawn straight into the raw (distorted) endoscope image, as a real
// endoscope delivers it: each vertex projected with the eye's own lens model (lens.glsl), so no
// pinhole canvas and no remap are needed. Meshes are tessellated finely enough (Mesh.subdivided)
// that straight edges between vertices stay within a small fraction of a pixel of the lens' curves.
// Image row 0 is the framebuffer's bottom row: rows read back top first, no flip.
#include "lens.glsl"
uniform mat4 u_c_T_obj;      // OpenCV camera frame <- object (rigid)
uniform vec4 u_K;            // fx, fy, cx, cy
uniform float u_skew;
uniform vec2 u_size;         // image width, height (px)
uniform vec2 u_near_far;
in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
out vec3 v_eye_pos;
out vec3 v_normal;
out vec2 v_uv;
void main() {
    vec4 p = u_c_T_obj * vec4(in_position, 1.0);
    v_eye_pos = p.xyz;  // the headlight shading needs only the direction to the camera
    v_normal = mat3(u_c_T_obj) * in_normal;
    v_uv = in_uv;
    float z = p.z;
    // pixel * z, linear in p, plus the lens shift
    vec2 uvz = vec2(u_K.x * p.x + u_skew * p.y + u_K.z * z, u_K.y * p.y + u_K.w * z);
    if (z > 1e-6) {
        vec2 shift = distortion_shift(p.xy / z);
        uvz += vec2(u_K.x * shift.x + u_skew * shift.y, u_K.y * shift.y) * z;
    }
    // OpenCV pixel centres (integers) to the centres of the framebuffer's pixels
    float xn = 2.0 * (uvz.x + 0.5 * z) / u_size.x - z;
    float yn = 2.0 * (uvz.y + 0.5 * z) / u_size.y - z;
    float zn = u_near_far.x, zf = u_near_far.y;
    gl_Position = vec4(xn, yn, ((zf + zn) * z - 2.0 * zf * zn) / (zf - zn), z);
}
