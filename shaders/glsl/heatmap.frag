#version 430
// Weight heatmap: the influence of one FP on each vertex (0 blue .. 1 red, a turbo-like ramp),
// lightly shaded so the shape still reads.
in vec3 v_view_normal;
in float v_heat;

out vec4 frag_color;

vec3 ramp(float t) {
    t = clamp(t, 0.0, 1.0);
    vec3 c0 = vec3(0.19, 0.07, 0.23);
    vec3 c1 = vec3(0.16, 0.47, 0.93);
    vec3 c2 = vec3(0.18, 0.87, 0.55);
    vec3 c3 = vec3(0.98, 0.73, 0.20);
    vec3 c4 = vec3(0.80, 0.10, 0.05);
    if (t < 0.25) return mix(c0, c1, t / 0.25);
    if (t < 0.50) return mix(c1, c2, (t - 0.25) / 0.25);
    if (t < 0.75) return mix(c2, c3, (t - 0.50) / 0.25);
    return mix(c3, c4, (t - 0.75) / 0.25);
}

void main() {
    vec3 n = normalize(v_view_normal);
    if (!gl_FrontFacing) {
        n = -n;
    }
    float light = 0.55 + 0.45 * max(dot(n, normalize(vec3(0.3, 0.5, 0.8))), 0.0);
    frag_color = vec4(ramp(v_heat) * light, 1.0);
}
