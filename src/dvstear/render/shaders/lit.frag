#version 330
// Endoscope lighting: the light source sits at the camera (a headlight), with fall-off.
uniform vec3 u_color;
uniform float u_use_texture;
uniform sampler2D u_texture;
uniform float u_ambient;
uniform float u_specular;
uniform float u_shininess;
uniform float u_falloff_m;
// vignetting drawn in (lit_lens.vert's images): brightness lost towards the image's edge, by the
// pixel's distance from the principal point (u_vignette.xy) over the half width (1 / u_vignette.z)
uniform float u_vignetting;  // 0: none (the canvas path vignettes on the CPU)
uniform vec3 u_vignette;
in vec3 v_eye_pos;
in vec3 v_normal;
in vec2 v_uv;
out vec4 f_color;
void main() {
    vec3 base = u_color;
    if (u_use_texture > 0.5) {
        base *= texture(u_texture, v_uv).rgb;
    }
    vec3 n = normalize(v_normal);
    vec3 to_light = normalize(-v_eye_pos);
    if (dot(n, to_light) < 0.0) n = -n;  // two-sided
    float diffuse = max(dot(n, to_light), 0.0);
    vec3 h = normalize(to_light + to_light);
    float spec = 0.0;
    if (u_specular > 0.0) spec = pow(max(dot(n, h), 0.0), u_shininess) * u_specular;  // uniform: no divergence
    float dist = length(v_eye_pos);
    float q = dist / u_falloff_m;
    float atten = 1.0 / (1.0 + q * q);
    vec3 rgb = base * (u_ambient + (1.0 - u_ambient) * diffuse * atten) + vec3(spec * atten);
    if (u_vignetting > 0.0) {
        float r = clamp(length(gl_FragCoord.xy - vec2(0.5) - u_vignette.xy) * u_vignette.z, 0.0, 1.0);
        rgb *= 1.0 - u_vignetting * pow(r, 2.2);
    }
    f_color = vec4(clamp(rgb, 0.0, 1.0), 1.0);
}
