"""Reading UsdLux light prims into the lights (lights/light.py's interface): radiometry from
the UsdLux spec.

Radiance (nits) = intensity * 2^exposure * color (* blackbody(colorTemperature) when enabled),
divided by the world-space surface area (stage units^2) when inputs:normalize is on
(DistantLight: by pi sin^2(angle/2)).  SphereLight -> PointLight (treatAsPoint, radius 0) or
SphereLight; RectLight, DiskLight, CylinderLight -> AreaLight; DistantLight; DomeLight.
ShapingAPI -> Shaping, the light-link collection -> `link`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from usdlightvol.errors import BakeError
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight, resolve_format
from usdlightvol.lights.light import Light, Shaping
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.usd.volumes import gf_to_numpy


def base_radiance(prim: Usd.Prim, time) -> np.ndarray:
    """intensity * 2^exposure * color (* blackbody) * inputs:diffuse (the spec's multiplier
    of the diffuse response, which is all a bake sees): emission before normalisation."""
    light = UsdLux.LightAPI(prim)
    intensity = float(light.GetIntensityAttr().Get(time))
    exposure = float(light.GetExposureAttr().Get(time))
    color = np.array(light.GetColorAttr().Get(time), dtype=np.float64)
    value = intensity * 2.0**exposure * color * float(light.GetDiffuseAttr().Get(time))  # diffuse multiplier
    if light.GetEnableColorTemperatureAttr().Get(time):
        value = value * np.array(UsdLux.BlackbodyTemperatureAsRgb(float(light.GetColorTemperatureAttr().Get(time))))
    if not np.all(np.isfinite(value)):
        raise BakeError(f"{prim.GetPath()}: light emission is not finite ({value.tolist()})")
    return value


def _normalize(prim, time) -> bool:
    return bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(time))


def _shaping(prim: Usd.Prim, time, axis: np.ndarray) -> Shaping | None:
    if not prim.HasAPI(UsdLux.ShapingAPI):
        return None
    s = UsdLux.ShapingAPI(prim)
    return Shaping(
        axis=axis,
        focus=float(s.GetShapingFocusAttr().Get(time) or 0.0),
        focus_tint=np.array(s.GetShapingFocusTintAttr().Get(time) or (0, 0, 0), dtype=np.float64),
        cone_angle=float(s.GetShapingConeAngleAttr().Get(time)),
        softness=float(s.GetShapingConeSoftnessAttr().Get(time) or 0.0),
    )


def _link(prim: Usd.Prim):
    coll = UsdLux.LightAPI(prim).GetLightLinkCollectionAPI()
    query = coll.ComputeMembershipQuery()
    include_root = coll.GetIncludeRootAttr().Get()
    if include_root and not coll.GetExcludesRel().GetTargets() and not coll.GetIncludesRel().GetTargets():
        return None
    return query


def read_light(prim: Usd.Prim, xf: UsdGeom.XformCache, time, load_texture) -> Light | None:
    """One UsdLux light prim -> Light (None for light types without emission here)."""
    path = str(prim.GetPath())
    m = gf_to_numpy(xf.GetLocalToWorldTransform(prim))
    if not np.all(np.isfinite(m)):
        raise BakeError(f"{path}: light transform is not finite")
    centre = m[3, :3].copy()
    ax = m[:3, :3]
    axis = -ax[2] / max(np.linalg.norm(ax[2]), 1e-300)  # primary axis: local -Z
    L = base_radiance(prim, time)
    norm = _normalize(prim, time)
    link = _link(prim)
    shaping = _shaping(prim, time, axis)
    if prim.IsA(UsdLux.SphereLight):
        sl = UsdLux.SphereLight(prim)
        r = abs(float(sl.GetRadiusAttr().Get(time))) * float(np.mean(np.linalg.norm(ax, axis=1)))
        if sl.GetTreatAsPointAttr().Get(time) or r <= 0:
            intensity = L / 4.0 if norm else L * np.pi * r * r
            return PointLight(path, intensity, shaping, link, position=centre, min_distance=r)
        if norm:
            L = L / (4.0 * np.pi * r * r)
        return SphereLight(path, L, shaping, link, centre=centre, radius=r)
    for name in ("inputs:width", "inputs:height", "inputs:radius", "inputs:length", "inputs:angle"):
        attr = prim.GetAttribute(name)
        value = attr.Get(time) if attr else None
        if value is not None and not np.isfinite(value):
            raise BakeError(f"{path}: {name} is not finite ({value})")
    if prim.IsA(UsdLux.RectLight) or prim.IsA(UsdLux.DiskLight) or prim.IsA(UsdLux.CylinderLight):
        if prim.IsA(UsdLux.RectLight):
            rl = UsdLux.RectLight(prim)
            w, h = abs(float(rl.GetWidthAttr().Get(time))), abs(float(rl.GetHeightAttr().Get(time)))
            light = AreaLight(
                path, L, shaping, link, centre=centre, ex=ax[0] * w / 2, ey=ax[1] * h / 2, ez=ax[2], shape="rect"
            )
        elif prim.IsA(UsdLux.DiskLight):
            r = abs(float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(time)))
            light = AreaLight(path, L, shaping, link, centre=centre, ex=ax[0] * r, ey=ax[1] * r, ez=ax[2], shape="disk")
        else:
            cl = UsdLux.CylinderLight(prim)
            length, r = abs(float(cl.GetLengthAttr().Get(time))), abs(float(cl.GetRadiusAttr().Get(time)))
            light = AreaLight(
                path,
                L,
                shaping,
                link,
                centre=centre,
                ex=ax[0] * length / 2,
                ey=ax[1] * r,
                ez=ax[2] * r,
                shape="cylinder",
            )
        if light.area <= 0 or not np.isfinite(light.area):
            return None
        if light.shape != "cylinder" and np.dot(np.cross(light.ex, light.ey), light.ez) < 0:
            light.ey = -light.ey  # mirrored transform: same shape, emitting side stays local -Z
        if norm:
            light.radiance = light.radiance / light.area
        if prim.IsA(UsdLux.RectLight):
            tex_attr = prim.GetAttribute("inputs:texture:file")
            if tex_attr and tex_attr.Get(time) and tex_attr.Get(time).path:  # radiance x texture over the rect:
                texels = load_texture(tex_attr, path).reshape(-1, 3)  # its mean keeps the power and colour
                light.radiance = light.radiance * texels.mean(axis=0)
                light.texture_averaged = True
        return light
    if prim.IsA(UsdLux.DistantLight):
        angle = float(np.radians(np.clip(UsdLux.DistantLight(prim).GetAngleAttr().Get(time), 0.0, 360.0)))
        half = min(angle / 2.0, np.pi)
        if norm and half > 0:
            s2 = np.sin(half) ** 2
            L = L / ((s2 if half <= np.pi / 2 else 2.0 - s2) * np.pi)
        direction = ax[2] / np.linalg.norm(ax[2])  # light travels along -Z
        return DistantLight(path, L, None, link, direction=direction, angle=angle)
    if prim.IsA(UsdLux.DomeLight) or prim.GetTypeName() == "DomeLight_1":
        tex_attr = prim.GetAttribute("inputs:texture:file")
        texture, layout = None, "latlong"
        if tex_attr and tex_attr.Get(time) and tex_attr.Get(time).path:
            texture = load_texture(tex_attr, path)
            fmt = prim.GetAttribute("inputs:texture:format")
            layout = resolve_format(fmt.Get(time) if fmt else "automatic", tex_attr.Get(time).resolvedPath or "", path)
        rot = ax / np.linalg.norm(ax, axis=1, keepdims=True)  # rows: dome axes in world
        to_dome = rot  # world dir d -> local: d @ rot.T
        pole = prim.GetAttribute("poleAxis").Get() if prim.GetTypeName() == "DomeLight_1" else "Y"
        if pole == "scene":
            pole = str(UsdGeom.GetStageUpAxis(prim.GetStage()))
        if pole == "Z":  # Y-up lat-long frame from a Z-up one: (x, y, z) -> (x, z, -y)
            to_dome = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) @ rot
        return DomeLight(path, L, None, link, texture=texture, to_dome=to_dome, layout=layout)
    return None


def with_solid_angle_threshold(light: Light, min_solid_angle: float) -> Light:
    """`light` itself, or for a rect light with another threshold, a copy that samples by solid
    angle where a receiver sees it under at least min_solid_angle (sr)."""
    if isinstance(light, AreaLight) and light.shape == "rect" and light.min_solid_angle != min_solid_angle:
        return dataclasses.replace(light, min_solid_angle=float(min_solid_angle))
    return light
