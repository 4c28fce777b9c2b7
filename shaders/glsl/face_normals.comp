#version 430
// Pass 1 of the normals: one area-weighted normal per triangle of the skinned mesh,
// n_f = (p1 - p0) x (p2 - p0), whose length is twice the triangle's area.
layout(local_size_x = 128) in;

layout(std430, binding = 0) readonly buffer Positions { vec4 positions[]; };  // xyz, w unused
layout(std430, binding = 1) readonly buffer Faces { uint faces[]; };
layout(std430, binding = 2) writeonly buffer FaceNormals { vec4 face_normals[]; };

uniform uint n_faces;

vec3 position(uint v) {
    return positions[v].xyz;
}

void main() {
    uint f = gl_GlobalInvocationID.x;
    if (f >= n_faces) {
        return;
    }
    vec3 p0 = position(faces[3u * f]);
    vec3 p1 = position(faces[3u * f + 1u]);
    vec3 p2 = position(faces[3u * f + 2u]);
    face_normals[f] = vec4(cross(p1 - p0, p2 - p0), 0.0);
}
