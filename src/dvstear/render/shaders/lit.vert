#version 330
// Opaque lit geometry: positions in the part frame, transformed by model (world_T_part).
uniform mat4 u_view_model;   // eye_T_part (OpenGL eye frame)
uniform mat4 u_projection;
uniform mat3 u_normal_matrix;
in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
out vec3 v_eye_pos;
out vec3 v_normal;
out vec2 v_uv;
void main() {
    vec4 eye = u_view_model * vec4(in_position, 1.0);
    v_eye_pos = eye.xyz;
    v_normal = u_normal_matrix * in_normal;
    v_uv = in_uv;
    gl_Position = u_projection * eye;
}
