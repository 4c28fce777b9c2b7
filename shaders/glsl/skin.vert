#version 430
// Linear blend skinning, v' = sum_k w_k T[j_k] v, up to 8 influences per vertex.
// The result is captured by transform feedback (out_position, w = 1: a 16-byte stride, which the
// normals pass reads as one vec4 per vertex) and then feeds the normals pass and every draw.
// The uniform block holds D_j = T_j - I (T_j relative to the rest pose), and
// v' = v + sum_k w_k D[j_k] v, which equals the above for weights summing to 1 and gives exactly
// the rest pose for identity transforms.
#ifndef MAX_JOINTS
#define MAX_JOINTS 128
#endif

layout(std140) uniform Joints {
    mat4 joint_deltas[MAX_JOINTS];
};

in vec3 in_position;
in ivec4 in_joints0;
in ivec4 in_joints1;
in vec4 in_weights0;
in vec4 in_weights1;

out vec4 out_position;

void main() {
    mat4 m = in_weights0.x * joint_deltas[in_joints0.x]
           + in_weights0.y * joint_deltas[in_joints0.y]
           + in_weights0.z * joint_deltas[in_joints0.z]
           + in_weights0.w * joint_deltas[in_joints0.w]
           + in_weights1.x * joint_deltas[in_joints1.x]
           + in_weights1.y * joint_deltas[in_joints1.y]
           + in_weights1.z * joint_deltas[in_joints1.z]
           + in_weights1.w * joint_deltas[in_joints1.w];
    out_position = vec4(in_position + (m * vec4(in_position, 1.0)).xyz, 1.0);
}
