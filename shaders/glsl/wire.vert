#version 430
// Wireframe overlay: mesh edges drawn as lines, pulled a little toward the camera in clip space
// so they win the depth test against the surface they lie on.
uniform mat4 view;
uniform mat4 projection;
uniform float depth_bias;

in vec3 in_position;

void main() {
    vec4 p = projection * view * vec4(in_position, 1.0);
    p.z -= depth_bias * p.w;
    gl_Position = p;
}
