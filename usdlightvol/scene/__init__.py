"""The bake's view of a stage: triangles with materials, MaterialX, textures, subdivision, implicit shapes; only what the volumes need."""
