"""The child volumes a "lighting" bake authors under a volume (pipeline/resolution.py).

Each is `def Xform "<CHILD_PREFIX><level>_<i>"` below its volume's prim with LightVolumeAPI,
an xformOp:transform placing its box inside the parent's [-0.5, 0.5]^3 (so it moves with the
parent), lightVolume:generated = true, its grid (resolution, adaptiveResolution = false) and its
smoothBlending (metres); its other run-time inputs are its parent's (inputs.volume_settings).
A bake re-authors them and removes, from the layer it writes, the generated children it no
longer makes.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf

from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume

CHILD_PREFIX = "Lighting_L"


def is_child_name(name: str) -> bool:
    """Whether a prim name is one a lighting bake gives its children."""
    return name.startswith(CHILD_PREFIX)


def define(layer: Sdf.Layer, child: LightVolume, parent_world: np.ndarray) -> None:
    """Author the child's prim (see the module docstring) in layer."""
    T = Sdf.ValueTypeNames
    spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(child.path))
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = "Xform"
    spec.SetInfo("apiSchemas", Sdf.TokenListOp.CreateExplicit([schema.LIGHT_VOLUME_API]))
    local = np.asarray(child.world, np.float64) @ np.linalg.inv(np.asarray(parent_world, np.float64))
    values = {
        "xformOp:transform": (T.Matrix4d, Gf.Matrix4d(*local.ravel().tolist())),
        "xformOpOrder": (T.TokenArray, ["xformOp:transform"]),
        schema.GENERATED: (T.Bool, True),
        schema.ADAPTIVE: (T.Bool, False),
        schema.RESOLUTION: (T.Int3, Gf.Vec3i(*child.resolution)),
        schema.SMOOTH_BLENDING: (T.Float, float(child.smooth_blending or 0.0)),
    }
    for name, (type_name, value) in values.items():
        attr = spec.attributes.get(name)
        if attr is None:
            attr = Sdf.AttributeSpec(
                spec,
                name,
                type_name,
                variability=Sdf.VariabilityUniform if name == "xformOpOrder" else Sdf.VariabilityVarying,
            )
        attr.default = value


def clear_stale(layer: Sdf.Layer, parent_path: str, keep: set[str]) -> list[str]:
    """Remove from layer the generated children of parent_path not in `keep`; their paths."""
    spec = layer.GetPrimAtPath(Sdf.Path(parent_path))
    if spec is None:
        return []
    gone = [c.name for c in spec.nameChildren if is_child_name(c.name) and str(c.path) not in keep]
    for name in gone:
        del spec.nameChildren[name]
    return [f"{parent_path}/{n}" for n in gone]
