"""Time of an unchanged re-bake: a ground grid of about T triangles, V light volumes, one light.

    python bench/rebake_time.py [--triangles 1000000] [--volumes 16]

Bakes once in place (8 samples), then re-bakes unchanged and prints both BakeResult.seconds
(the re-bake reads the stage and the scene, hashes them and keeps every volume).
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import UsdGeom, UsdLux, Vt

import usdlightvol
from usdlightvol.usd.author import new_stage, volume


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--volumes", type=int, default=16)
    a = ap.parse_args()
    n = int(np.sqrt(a.triangles / 2)) + 1  # n x n vertices, 2 (n-1)^2 triangles
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "grid.usda"
        st = new_stage(str(path))
        x, z = np.meshgrid(np.linspace(-50, 50, n), np.linspace(-50, 50, n))
        pts = np.stack([x.ravel(), 0.05 * np.sin(x.ravel()) * np.cos(z.ravel()), z.ravel()], 1).astype(np.float32)
        i = np.arange(n - 1)
        q = (i[None, :] + n * i[:, None]).ravel()
        faces = np.stack([q, q + n, q + n + 1, q + 1], 1).astype(np.int32)
        m = UsdGeom.Mesh.Define(st, "/World/Ground")
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 4, np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        UsdLux.DistantLight.Define(st, "/World/Sun").CreateIntensityAttr(2.0)
        side = int(np.ceil(np.sqrt(a.volumes)))
        for k in range(a.volumes):
            volume(
                st,
                f"/World/Vol{k}",
                centre=(-40 + 80 * (k % side) / side, 2, -40 + 80 * (k // side) / side),
                size=(8, 4, 8),
                resolution=(8, 8, 8),
            )
        st.GetRootLayer().Save()
        first = usdlightvol.bake(str(path), samples=8, probes=False)
        t = time.perf_counter()
        again = usdlightvol.bake(str(path), samples=8, probes=False)
        wall = time.perf_counter() - t
    print(
        json.dumps(
            {
                "triangles": 2 * (n - 1) ** 2,
                "volumes": a.volumes,
                "first_bake_s": round(first.seconds, 2),
                "unchanged_rebake_s": round(wall, 2),
                "rebaked": sum(v.baked for v in again.volumes),
                "rays_in_rebake": again.rays,
            }
        )
    )


if __name__ == "__main__":
    main()
