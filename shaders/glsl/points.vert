#version 430
// FP markers: one round point sprite per skinned FP position, drawn over the surface.
uniform mat4 view;
uniform mat4 projection;
uniform float point_size;

in vec3 in_position;

void main() {
    gl_Position = projection * view * vec4(in_position, 1.0);
    gl_PointSize = point_size;
}
