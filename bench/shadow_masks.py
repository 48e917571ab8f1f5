"""Baked shadow masks, measured: the two-room sample's leak through the wall, the visible
fraction's error against closed forms, and the mask bake's time per voxel and light.

    .venv/bin/python bench/shadow_masks.py [--samples N]

Writes nothing but a temporary folder.  Figures are for this machine at the time of the run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cases
import numpy as np
from pxr import Usd

import usdlightvol
from usdlightvol.pipeline import shadowmask
from usdlightvol.runtime import pointlights
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import slots, vdb
from usdlightvol.transport.trace import Tracer


def fraction_errors(samples: int) -> dict:
    """Relative errors of V on the closed-form cases at `samples` rays per point."""
    out = {}
    p = np.stack([np.zeros(9), np.linspace(-1.5, 1.5, 9), np.linspace(-1.0, 0.5, 9)], 1)
    f, _ = shadowmask.visible_fraction(cases.half_plane(), cases.sphere(), p, samples=samples)
    out["half-plane through the centre (V = 1/2)"] = float(np.max(np.abs(f - 0.5) / 0.5))
    zs = np.array([-2.0, -1.0, 0.0, 0.5])
    p = np.stack([np.zeros(4), np.zeros(4), zs], 1)
    f, _ = shadowmask.visible_fraction(cases.disk_occluder(0.15, 1.5), cases.sphere(), p, samples=samples)
    d = cases.CENTRE[2] - zs
    exact = 1 - (1 - (1.5 - zs) / np.hypot(1.5 - zs, 0.15)) / (1 - np.sqrt(1 - (cases.RADIUS / d) ** 2))
    out["on-axis disk occluder (spherical cap)"] = float(np.max(np.abs(f - exact) / exact))
    rng = np.random.default_rng(3)
    z = rng.uniform(-1.0, 0.6, 64)
    hw = (1.0 - z) * cases.RADIUS / (cases.CENTRE[2] - z)
    p = np.column_stack([rng.uniform(-0.8, 0.8, 64) * hw, rng.uniform(-1, 1, 64), z])
    f, se = shadowmask.visible_fraction(cases.half_plane(), cases.sphere(), p, samples=samples, seed=1)
    exact = np.array([cases.exact_half_plane(q) for q in p])
    out["penumbra of a half-plane, 64 points: RMS abs error"] = float(np.sqrt(np.mean((f - exact) ** 2)))
    out["penumbra of a half-plane, 64 points: RMS estimated error"] = float(np.sqrt(np.mean(se**2)))
    return out


def two_rooms(samples: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "tworooms.usda"
        cases.tworooms.make(src, fill=False)
        out = Path(tmp) / "lit.usda"
        t0 = time.perf_counter()
        usdlightvol.bake(str(src), output=str(out), samples=8, shadow_samples=samples)
        bake_s = time.perf_counter() - t0
        stage = Usd.Stage.Open(str(out))
        vol = stage.GetPrimAtPath("/TwoRooms/LightVolume")
        data = vdb.read(str(Path(tmp) / "lit.TwoRooms_LightVolume.vdb"))
        p = cases.voxel_centres(vol, data["shadow_resolution"])
        L0, _ = usdlightvol.evaluate_sh(stage, p)
        a0, _ = cases.unoccluded(p)
        b = p[:, 0] > cases.tworooms.WALL
        margin = np.zeros(len(p))
        margin[b] = cases.doorway_margin(p[b])
        dark, lit, own = b & (margin < 0), b & (margin > 0), p[:, 0] < -cases.tworooms.WALL
        rng = np.random.default_rng(0)
        q = np.column_stack(
            [rng.uniform(cases.tworooms.WALL, 4, 40000), rng.uniform(0, 3, 40000), rng.uniform(-2, 2, 40000)]
        )
        q = q[cases.doorway_margin(q) < -np.sqrt(3) / 3]
        near = q[:, 0] < cases.tworooms.WALL + 1 / 3
        Lq, _ = usdlightvol.evaluate_sh(stage, q)
        aq, _ = cases.unoccluded(q)
        ratio = (Lq / aq).max(axis=1)
        # the mask bake alone, timed on the same scene
        src_stage = Usd.Stage.Open(str(src))
        scene = read_scene(src_stage)
        tracer = Tracer(scene.vertices, scene.triangles)
        lights = pointlights.pack_stage(src_stage)
        slots.assign_lights(lights)
        t0 = time.perf_counter()
        mask = shadowmask.bake_volume(scene.volumes[0], 1.0, lights, tracer, scene.origin, samples=samples)
        mask_s = time.perf_counter() - t0
    return {
        "bake s (SH at 8 samples + masks)": bake_s,
        "voxels in the lamp's room: max relative error vs unoccluded": float(
            np.max(np.abs(L0[own] - a0[own]) / a0[own])
        ),
        f"room B voxels away from the doorway ({int(dark.sum())}): max shadowed / unshadowed": float(
            np.max(L0[dark] / a0[dark])
        ),
        f"room B voxels lit through the doorway ({int(lit.sum())}): max relative error": float(
            np.max(np.abs(L0[lit] - a0[lit]) / a0[lit])
        ),
        f"room B points a voxel or more from the wall ({int((~near).sum())}): max ratio": float(ratio[~near].max()),
        f"room B points within a voxel of the wall ({int(near.sum())}): max ratio": float(ratio[near].max()),
        "mask voxel x light pairs": mask.pairs,
        "mask bake s": mask_s,
        "mask bake us per voxel and light": 1e6 * mask_s / mask.pairs,
        "shadow rays per second (M)": mask.rays / mask_s / 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=shadowmask.DEFAULT_SAMPLES, help="shadow rays per voxel and light")
    args = ap.parse_args()
    print(f"shadow samples per voxel and light: {args.samples}")
    for name, value in {**fraction_errors(args.samples), **two_rooms(args.samples)}.items():
        print(f"  {name:72s} {value:.4g}")


if __name__ == "__main__":
    main()
