#version 430
// Orthographic depth image for registration: looking down -Z from +Z. Positions arrive centred
// on the bounds (float64 offsets removed on the CPU); ndc = (p - centre) / half_extent, and a
// larger z is nearer the viewer.
uniform vec3 half_extent;

in vec3 in_position;

out float v_z;

void main() {
    v_z = in_position.z;
    gl_Position = vec4(in_position.xy / half_extent.xy, -in_position.z / half_extent.z, 1.0);
}
