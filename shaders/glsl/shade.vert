#version 430
// Shared vertex stage of the surface programs (skin shading, heatmap, depth view):
// skinned positions and normals come from the skinning and normals passes; the rest position
// (in_rest) carries skin-painted detail such as marker dots.
uniform mat4 view;
uniform mat4 projection;

in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in float in_heat;
in vec3 in_rest;

out vec3 v_view_position;
out vec3 v_view_normal;
out vec2 v_uv;
out float v_heat;
out vec3 v_rest_position;

void main() {
    vec4 p = view * vec4(in_position, 1.0);
    v_view_position = p.xyz;
    v_view_normal = mat3(view) * in_normal;
    v_uv = in_uv;
    v_heat = in_heat;
    v_rest_position = in_rest;
    gl_Position = projection * p;
}
