"""The runtime reference: what a shader computes from what was authored (evaluate, blending, modes, point light volumes, export, shaders)."""
