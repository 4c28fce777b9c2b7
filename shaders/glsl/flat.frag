#version 430
// One colour, for overlays.
uniform vec4 color;

out vec4 frag_color;

void main() {
    frag_color = color;
}
