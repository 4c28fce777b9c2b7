#version 430
// Glyph coverage from the atlas, white text with a dark halo (the atlas's green channel).
uniform sampler2D atlas;

in vec2 v_uv;

out vec4 frag_color;

void main() {
    vec2 a = texture(atlas, v_uv).rg;
    float alpha = max(a.r, a.g);
    if (alpha < 0.05) {
        discard;
    }
    frag_color = vec4(vec3(a.r), alpha);
}
