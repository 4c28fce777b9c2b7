#version 430
// Writes the surface z (relative to the bounds centre) and the triangle index.
in float v_z;

layout(location = 0) out float out_z;
layout(location = 1) out int out_triangle;

void main() {
    out_z = v_z;
    out_triangle = gl_PrimitiveID;
}
