"""The pxr boundary: the LightVolumeAPI schema, opening stages, composition, input checks, volume prims, authoring results."""
