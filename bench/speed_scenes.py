"""The benchmark's extra scenes (bench/run.py), written as .usda files so Mitsuba reads them too.

- outdoor: a 30 x 30 m ground (albedo 0.3) with six boxes (0.55), lit only by a lat-long
  DomeLight (2048 x 1024 EXR): a sky brighter towards the zenith and a 0.5-degree sun at 35
  degrees elevation whose irradiance facing it is 3x the sky's on the ground.  One volume over
  the ground among the boxes.
- many_lights: 1024 small SphereLights (2 cm, 32 x 32 grid 2.5 m up) over an 8 x 8 m floor
  (0.5) with two boxes: many lights of equal power, each seen by every voxel.
- million: a 40 x 40 m terrain of about 1M triangles (a height field of sine bumps, 0.4) under
  a sun (DistantLight, 0.53 degrees) and a constant sky (DomeLight); 16 volumes, 4 x 4 over it.
Sizes are metres (metersPerUnit 1, Y up).  Builders return the path of the saved layer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Sdf, UsdGeom, UsdLux, UsdShade, Vt

from usdlightvol.usd.author import cube, material, new_stage, place, quad, volume

ROOT = Path(__file__).resolve().parents[1]

SUN_ELEVATION = np.radians(35.0)
SUN_AZIMUTH = 0.6  # radians from +Z towards +X
SUN_RADIUS = np.radians(0.25)  # a 0.5-degree disc


def sky_texture(path: Path, width: int = 2048, height: int = 1024) -> Path:
    """Write the sky-and-sun lat-long EXR (the dome.py layout: u = 0 at -Z, 0.25 at +X, top row
    +Y) and return its path.  The sun's radiance makes its irradiance facing it 3x the sky's on
    a horizontal surface (texel solid angles exact)."""
    import OpenImageIO as oiio

    lat = np.pi / 2 - (np.arange(height) + 0.5) / height * np.pi
    lon = np.pi - (np.arange(width) + 0.5) / width * 2 * np.pi
    LAT, LON = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(LAT) * np.sin(LON), np.sin(LAT), np.cos(LAT) * np.cos(LON)], -1)
    top = np.pi / 2 - np.arange(height) / height * np.pi
    solid = ((np.sin(top) - np.sin(top - np.pi / height)) * 2 * np.pi / width)[:, None] * np.ones((1, width))
    sky = np.where(LAT > 0, 0.6 + 0.4 * np.sin(LAT), 0.15)[..., None] * np.array([0.7, 0.85, 1.0])
    sun = np.array(
        [
            np.cos(SUN_ELEVATION) * np.sin(SUN_AZIMUTH),
            np.sin(SUN_ELEVATION),
            np.cos(SUN_ELEVATION) * np.cos(SUN_AZIMUTH),
        ]
    )
    in_sun = d @ sun >= np.cos(SUN_RADIUS)
    e_sky = float((sky[..., 1] * solid * np.maximum(d[..., 1], 0))[LAT > 0].sum())
    e_sun_per_l = float((solid * np.maximum(d @ sun, 0))[in_sun].sum())
    img = sky.copy()
    img[in_sun] = 3.0 * e_sky / e_sun_per_l * np.array([1.0, 0.95, 0.85])
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(width, height, 3, oiio.FLOAT))
    out.write_image(img.astype(np.float32))
    out.close()
    return path


def _box(st, path, centre, size, mat):
    """An axis-aligned closed box (outward normals) of size (sx, sy, sz) standing at centre."""
    m = cube(st, path, (0, 0, 0), 1.0, mat=mat)
    api = UsdGeom.XformCommonAPI(m)
    api.SetTranslate(tuple(float(x) for x in centre))
    api.SetScale(tuple(float(x) for x in size))
    return m


def outdoor(folder: Path, res: int = 24) -> Path:
    """The outdoor scene; its volume is res x res/4 x res voxels over 12 x 3 x 12 m."""
    path = folder / "outdoor.usda"
    st = new_stage(str(path))
    quad(st, "/World/Ground", (0, 0, 0), 15.0, normal_axis=1, up=True, mat=material(st, "/Looks/Ground", (0.3,) * 3))
    wall = material(st, "/Looks/Wall", (0.55, 0.5, 0.45))
    for i, (x, z, sx, sy, sz) in enumerate(
        [
            (-4, -3, 3, 4, 2.5),
            (3.5, -4, 2, 6, 2),
            (4, 3, 3.5, 3, 3),
            (-3, 4, 2, 2.5, 3.5),
            (0, 0, 1.2, 1.5, 1.2),
            (8, 8, 3, 8, 3),
        ]
    ):
        _box(st, f"/World/Box{i}", (x, sy / 2, z), (sx, sy, sz), wall)
    sky = UsdLux.DomeLight.Define(st, "/World/Sky")
    sky.CreateTextureFileAttr(Sdf.AssetPath(str(sky_texture(folder / "sky_sun.exr"))))
    sky.CreateTextureFormatAttr("latlong")
    volume(st, "/World/Volume", (0, 1.5, 0), (12, 3, 12), (res, max(1, res // 4), res))
    st.GetRootLayer().Save()
    return path


def many_lights(folder: Path, res: int = 16, side: int = 32) -> Path:
    """side^2 SphereLights of equal power (total as 1024 lamps of intensity 2000) over a floor;
    the volume is res x res/4 x res voxels over 8 x 2 x 8 m."""
    path = folder / f"many_lights_{side * side}.usda"
    st = new_stage(str(path))
    quad(st, "/World/Floor", (0, 0, 0), 4.0, normal_axis=1, up=True, mat=material(st, "/Looks/Grey", (0.5,) * 3))
    grey = material(st, "/Looks/Box", (0.6,) * 3)
    _box(st, "/World/BoxA", (-1.5, 0.5, -1.0), (1.0, 1.0, 1.0), grey)
    _box(st, "/World/BoxB", (1.8, 0.75, 1.5), (0.8, 1.5, 0.8), grey)
    xs = (np.arange(side) + 0.5) / side * 8 - 4
    intensity = 2000.0 * 1024 / (side * side)
    for i, x in enumerate(xs):
        for j, z in enumerate(xs):
            lamp = place(UsdLux.SphereLight.Define(st, f"/World/Lamps/L{i}_{j}"), translate=(x, 2.5, z))
            lamp.CreateRadiusAttr(0.02)
            lamp.CreateIntensityAttr(intensity)
    volume(st, "/World/Volume", (0, 1.0, 0), (8, 2, 8), (res, max(1, res // 4), res))
    st.GetRootLayer().Save()
    return path


def terrain_height(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Height (m) of the million scene's terrain at (x, z)."""
    return 0.6 * np.sin(0.45 * x) * np.cos(0.35 * z) + 0.25 * np.sin(1.3 * x + 0.7 * z)


def million(folder: Path, n: int = 708, res: int = 8) -> Path:
    """The terrain (2 (n-1)^2 triangles: n = 708 gives 1.0M) and 16 volumes of res x res/2 x
    res voxels (6 x 3 x 6 m each)."""
    path = folder / "million.usdc"
    st = new_stage(str(path))
    s = np.linspace(-20.0, 20.0, n)
    X, Z = np.meshgrid(s, s, indexing="xy")
    pts = np.stack([X, terrain_height(X, Z), Z], -1).reshape(-1, 3).astype(np.float32)
    i = np.arange(n - 1)
    a = (i[None, :] + n * i[:, None]).ravel()
    quads = np.stack([a, a + n, a + n + 1, a + 1], 1)  # counter-clockwise seen from +Y
    m = UsdGeom.Mesh.Define(st, "/World/Terrain")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(quads), 4, np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.astype(np.int32).ravel()))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material(st, "/Looks/Terrain", (0.4, 0.38, 0.3)))
    sun = UsdLux.DistantLight.Define(st, "/World/Sun")
    sun.CreateAngleAttr(0.53)
    sun.CreateIntensityAttr(30000.0)
    place(sun, rotate=(-35.0, 30.0, 0.0))
    sky = UsdLux.DomeLight.Define(st, "/World/Sky")
    sky.CreateIntensityAttr(1.0)
    sky.CreateColorAttr((0.6, 0.75, 1.0))
    for k in range(16):
        cx, cz = -12.0 + 8.0 * (k % 4), -12.0 + 8.0 * (k // 4)
        cy = float(terrain_height(np.array(cx), np.array(cz))) + 2.0
        volume(st, f"/World/Volume{k:02d}", (cx, cy, cz), (6, 3, 6), (res, max(1, res // 2), res))
    st.GetRootLayer().Save()
    return path
