#version 430
// Skin material: wrapped Lambert (a cheap stand-in for light bleeding under the skin), a broad
// Blinn-Phong sheen, a cool fill light, a sky/ground ambient and a soft rim light.
// Lights are fixed in view space so the face stays lit however the camera orbits.
// Marker dots (variant USE_MARKERS, n_markers of them) are ink painted on the skin: discs of
// marker_radius about each marker's rest position, measured on the rest surface, so they stretch,
// foreshorten and hide with the skin; the rim is anti-aliased over one pixel.
// The skin colour is base_color, or the albedo texture at v_uv in variant USE_TEXTURE.
// Variants are separate programs (programs.py) rather than runtime branches: llvmpipe pays for
// every varying in triangle setup, and for derivatives inside a branch (see the marker loop).
#ifndef MAX_MARKERS
#define MAX_MARKERS 32
#endif
uniform vec3 base_color;
uniform float rim_strength;

in vec3 v_view_position;
in vec3 v_view_normal;
#ifdef USE_TEXTURE
uniform sampler2D albedo;
in vec2 v_uv;
#endif
#ifdef USE_MARKERS
uniform int n_markers;
uniform vec3 marker_rest[MAX_MARKERS];
uniform float marker_radius;
uniform vec3 marker_color;
in vec3 v_rest_position;
#endif

out vec4 frag_color;

const vec3 KEY_DIR = normalize(vec3(0.45, 0.55, 0.70));
const vec3 KEY_COLOR = vec3(0.95, 0.90, 0.84);
const vec3 FILL_DIR = normalize(vec3(-0.60, 0.10, 0.50));
const vec3 FILL_COLOR = vec3(0.18, 0.21, 0.28);
const vec3 SKY = vec3(0.16, 0.16, 0.19);
const vec3 GROUND = vec3(0.07, 0.05, 0.05);
const vec3 SUBSURFACE = vec3(0.60, 0.20, 0.12);  // tint of the wrapped light at the terminator
const float WRAP = 0.35;
const float SHININESS = 24.0;
const float SPECULAR = 0.12;

void main() {
    vec3 n = normalize(v_view_normal);
    vec3 v = normalize(-v_view_position);
    if (!gl_FrontFacing) {
        n = -n;
    }
#ifdef USE_TEXTURE
    vec3 albedo_color = texture(albedo, v_uv).rgb;
#else
    vec3 albedo_color = base_color;
#endif
    float ink = 0.0;
#ifdef USE_MARKERS
    // No `if (n_markers > 0)` around this loop: on llvmpipe, fwidth() inside that branch cost
    // 2.7x the frame time at 10k vertices even with no markers (bench/render_bench.py).
    for (int k = 0; k < n_markers; ++k) {
        float d = distance(v_rest_position, marker_rest[k]);
        float pixel = max(fwidth(d), 1e-12);
        ink = max(ink, clamp((marker_radius - d) / pixel + 0.5, 0.0, 1.0));
    }
    albedo_color = mix(albedo_color, marker_color, ink);
#endif

    float nk = dot(n, KEY_DIR);
    float wrapped = max((nk + WRAP) / (1.0 + WRAP), 0.0);
    float lambert = max(nk, 0.0);
    vec3 key = KEY_COLOR * (lambert + SUBSURFACE * (wrapped - lambert));
    vec3 fill = FILL_COLOR * max((dot(n, FILL_DIR) + WRAP) / (1.0 + WRAP), 0.0);
    vec3 ambient = mix(GROUND, SKY, 0.5 + 0.5 * n.y);

    vec3 h = normalize(KEY_DIR + v);
    float spec = (1.0 - ink) * SPECULAR * pow(max(dot(n, h), 0.0), SHININESS) * step(0.0, nk);

    float rim = rim_strength * pow(1.0 - max(dot(n, v), 0.0), 3.0);

    vec3 color = albedo_color * (key + fill + ambient) + KEY_COLOR * spec + vec3(0.85, 0.90, 1.0) * rim;
    frag_color = vec4(pow(color, vec3(1.0 / 2.2)), 1.0);
}
