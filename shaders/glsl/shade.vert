#version 430
// Shared vertex stage of the surface programs (skin shading, heatmap, depth view):
// skinned positions and normals come from the skinning and normals passes.
// Optional inputs, each compiled in only by the program variants that read it (programs.py):
// every varying costs llvmpipe's single-threaded triangle setup work for each triangle, so a
// program carries no varying its fragment stage does not use.
//   USE_TEXTURE  texture coordinates (in_uv -> v_uv)
//   USE_HEAT     the heatmap's weight per vertex (in_heat -> v_heat)
//   USE_MARKERS  the rest position, which carries skin-painted detail such as marker dots
//                (in_rest -> v_rest_position)
uniform mat4 view;
uniform mat4 projection;

in vec3 in_position;
in vec3 in_normal;
out vec3 v_view_position;
out vec3 v_view_normal;
#ifdef USE_TEXTURE
in vec2 in_uv;
out vec2 v_uv;
#endif
#ifdef USE_HEAT
in float in_heat;
out float v_heat;
#endif
#ifdef USE_MARKERS
in vec3 in_rest;
out vec3 v_rest_position;
#endif

void main() {
    vec4 p = view * vec4(in_position, 1.0);
    v_view_position = p.xyz;
    v_view_normal = mat3(view) * in_normal;
#ifdef USE_TEXTURE
    v_uv = in_uv;
#endif
#ifdef USE_HEAT
    v_heat = in_heat;
#endif
#ifdef USE_MARKERS
    v_rest_position = in_rest;
#endif
    gl_Position = projection * p;
}
