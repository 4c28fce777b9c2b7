#version 430
// Depth image view: distance from the camera mapped to grey, near = white, far = black,
// between depth_range.x and depth_range.y (view-space distances along -Z).
uniform vec2 depth_range;

in vec3 v_view_position;

out vec4 frag_color;

void main() {
    float d = -v_view_position.z;
    float t = clamp((depth_range.y - d) / max(depth_range.y - depth_range.x, 1e-12), 0.0, 1.0);
    frag_color = vec4(vec3(t), 1.0);
}
