#version 430
// FP names: one textured quad per glyph, drawn instanced as 4-vertex strips. Each glyph instance
// names its label (an index into anchors, the skinned FP positions), its pixel offset from the
// projected anchor (x right, y down) and its cell in the glyph atlas.
#ifndef MAX_LABELS
#define MAX_LABELS 64
#endif

uniform mat4 view;
uniform mat4 projection;
uniform vec3 anchors[MAX_LABELS];
uniform vec2 viewport_size;  // pixels
uniform vec2 glyph_size;     // pixels
uniform vec2 atlas_cell;     // one glyph's size in atlas texture coordinates

in int in_label;
in vec2 in_offset;
in vec2 in_cell;

out vec2 v_uv;

const vec2 CORNERS[4] = vec2[4](vec2(0.0, 0.0), vec2(1.0, 0.0), vec2(0.0, 1.0), vec2(1.0, 1.0));

void main() {
    vec2 corner = CORNERS[gl_VertexID];
    vec4 clip = projection * view * vec4(anchors[in_label], 1.0);
    vec2 pixel = in_offset + corner * glyph_size;  // y down, like the atlas rows
    clip.xy += 2.0 * vec2(pixel.x, -pixel.y) / viewport_size * clip.w;
    clip.z = -clip.w;  // labels sit in front of everything
    gl_Position = clip;
    v_uv = (in_cell + corner) * atlas_cell;
}
