#version 430
// Pass 2 of the normals: each vertex sums the area-weighted normals of its triangles
// (a CSR list: faces of vertex v are face_ids[offsets[v] .. offsets[v + 1]]) and normalises.
// No atomics, so the result does not depend on the order threads run in.
layout(local_size_x = 128) in;

layout(std430, binding = 2) readonly buffer FaceNormals { vec4 face_normals[]; };
layout(std430, binding = 3) readonly buffer Offsets { uint offsets[]; };
layout(std430, binding = 4) readonly buffer FaceIds { uint face_ids[]; };
layout(std430, binding = 5) writeonly buffer Normals { vec4 normals[]; };  // xyz, w = 0

uniform uint n_vertices;

void main() {
    uint v = gl_GlobalInvocationID.x;
    if (v >= n_vertices) {
        return;
    }
    vec3 n = vec3(0.0);
    uint end = offsets[v + 1u];
    for (uint k = offsets[v]; k < end; ++k) {
        n += face_normals[face_ids[k]].xyz;
    }
    float len = length(n);
    n = len > 0.0 ? n / len : vec3(0.0);
    normals[v] = vec4(n, 0.0);
}
