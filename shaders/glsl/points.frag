#version 430
// A filled disc with a dark outline.
uniform vec4 color;

out vec4 frag_color;

void main() {
    vec2 d = 2.0 * gl_PointCoord - 1.0;
    float r = length(d);
    if (r > 1.0) {
        discard;
    }
    frag_color = r > 0.7 ? vec4(0.05, 0.05, 0.05, 1.0) : color;
}
