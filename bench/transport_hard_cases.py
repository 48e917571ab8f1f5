"""Issue 10's hard cases for ray offsets, adaptive sampling and validity, measured.

    .venv/bin/python bench/transport_hard_cases.py [--samples 2048]

Prints a Markdown table; every scene is the one the matching test builds (tests/transport/test_offsets.py,
test_adaptive_sampling.py, test_validity.py; written out in bench/cases.py), baked at the given samples per round
(default: the CLI's 2048):

- leak: mean L0 in a closed 2 m room under a RectLight 2 cm above its ceiling, with one small
  triangle 5 km away, over the same probes' L0 without the room (done when <= 0.1%);
- acne: L0 of probes over a lit floor 5 km from the bake frame's origin over the same at 0;
- adaptive: mean L0 of a 6^3 volume lit only by a 10 cm emitter (the issue's case), and by a
  10 cm card lit by a light linked to it alone (rays find it only by hitting it, whatever the
  emitter sampling), --target-error 0.05, over a fixed-sample bake of 64x the samples (the
  adaptive cap) and over the analytic value (done when within 3%); the old rule (stop on the
  own error alone) for contrast;
- QMC: RMS error (vs analytic) of the same volume with a 1 m emitter after 16 rounds with
  continued sequences over re-shifted ones, at equal samples;
- card: light of the voxels 12 cm under a single-sided card over the same card double-sided
  (done when >= 90%), and closed blocks: invalid voxels against the voxel centres inside them.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cases
import numpy as np

import usdlightvol
from usdlightvol.numeric.sequence import ProbeSequence
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb
from usdlightvol.transport import stopping
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer, offset_along


def _integrator(scene, samples, seed=0):
    return ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), samples, seed)


def leak(samples):
    vals = {}
    for room in (False, True):
        scene = read_scene(cases.leak_stage(room))
        vol = scene.volumes[0]
        res = _integrator(scene, samples, 3).run(vol.centres_world() - scene.origin, vol.path)
        vals[room] = res.L0.mean()
        tracer = Tracer(scene.vertices, scene.triangles)
        ceiling = np.array([[0.0, 1.0, 0.0]]) - scene.origin
        eps = float(offset_along(ceiling, np.array([[0.0, -1.0, 0.0]]), tracer.epsilon)[0, 1] - ceiling[0, 1])
    return vals[True] / vals[False], -eps


def acne(samples):
    out = []
    for offset in ((0, 0, 0), (cases.FAR, 0, cases.FAR)):
        st, o = cases.lit_floor(offset)
        L0, _, _ = cases.probe_sh(st, o + np.array([[0.0, 1.0, 0.0], [0.7, 0.4, -0.5]]), samples=samples, max_depth=1)
        out.append(L0[:, 0])
    return float(np.max(np.abs(out[1] / out[0] - 1.0)))


def _rare_scene(res=6, half=cases.HALF):
    scene, _ = cases.rare_emitter_scene(half)
    vol = scene.volumes[0]
    vol.resolution = np.array([res, res, res])
    return scene, vol


def adaptive(samples, card=False):
    if card:
        scene, vol = cases.lit_card_scene()
        vol.resolution = np.array([6, 6, 6])
        exact = cases.card_l0(vol.centres_world()).mean()
    else:
        scene, vol = _rare_scene()
        exact = cases.emitter_l0(vol.centres_world()).mean()
    pts = vol.centres_world() - scene.origin
    kw = dict(target_error=0.05, max_samples=64 * samples, resolution=tuple(vol.resolution))
    t0 = time.perf_counter()
    a = _integrator(scene, samples).run(pts, vol.path, **kw)
    ta = time.perf_counter() - t0
    t0 = time.perf_counter()
    f = _integrator(scene, 64 * samples).run(pts, vol.path, resolution=tuple(vol.resolution))
    tf = time.perf_counter() - t0
    rule = stopping.may_stop
    stopping.may_stop = lambda own, pooled, rounds, target: own <= target
    try:
        old = _integrator(scene, samples).run(pts, vol.path, **kw)
    finally:
        stopping.may_stop = rule
    return dict(
        adaptive=a.L0[:, 0].mean(),
        fixed=f.L0[:, 0].mean(),
        exact=exact,
        old=old.L0[:, 0].mean(),
        samples=a.samples.mean(),
        missed=a.over_target,
        baked=a.baked,
        ta=ta,
        tf=tf,
        fixed_samples=64 * samples,
    )


def qmc(samples, rounds=16, half=0.5):
    scene, vol = _rare_scene(half=half)
    pts = vol.centres_world() - scene.origin
    exact = cases.emitter_l0(vol.centres_world(), n=256, half=half)
    err = {}
    for continues in (True, False):
        integ = _integrator(scene, samples)
        integ.sequence = ProbeSequence(
            integ.replicates, integ.per_replicate, integ.sequence.dims, integ.seed, continues=continues
        )
        # target 0 with no pooling: every probe takes every round up to the cap
        res = integ.run(pts, vol.path, target_error=0.0, max_samples=rounds * integ.samples)
        err[continues] = float(np.sqrt(np.mean((res.L0[:, 0] - exact) ** 2)) / exact.mean())
    return err[True], err[False]


def card(samples):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        got = {}
        for double in (False, True):
            src = cases.card_scene(tmp / f"card{int(double)}.usda", double)
            r = usdlightvol.bake(str(src), samples=samples)
            got[double] = vdb.read(r.volumes[0].vdb_file)
        idx = np.array([[x, y, z] for z in range(6) for y in range(3) for x in range(6)], float)
        world = (idx + 0.5) / (6, 3, 6) * (2, 1, 2) - (1, 0, 1)
        under = (np.abs(world[:, 0]) < 0.5) & (np.abs(world[:, 2]) < 0.5) & (world[:, 1] > 0.8)
        ratio = float((got[False]["L0"][under, 0] / got[True]["L0"][under, 0]).min())
        invalid_card = int((got[False]["validity"] == 0).sum())
    return ratio, invalid_card


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2048)
    args = ap.parse_args()
    s = args.samples
    rows = []
    ratio, eps = leak(s)
    rows.append(
        (
            "far triangle 5 km: room L0 / unoccluded L0",
            f"{ratio * 100:.3f}%",
            "<= 0.1%",
            f"ray offset at the ceiling {eps:.1e} m (was 3.8e-2)",
        )
    )
    rows.append(("lit floor 5 km from the origin: largest far / near - 1", f"{acne(s) * 100:.4f}%", "noise", ""))
    for lit_card, label in ((False, "10 cm emitter"), (True, "10 cm lit card (found by hits only)")):
        a = adaptive(s, lit_card)
        rows.append(
            (
                f"{label}, target 0.05: adaptive / fixed",
                f"{(a['adaptive'] / a['fixed'] - 1) * 100:+.2f}%",
                "within 3%",
                f"{a['samples']:.0f} samples/voxel in {a['ta']:.1f} s; fixed "
                f"{a['fixed_samples']} in {a['tf']:.1f} s; {a['missed']}/{a['baked']} voxels without a "
                "verified target",
            )
        )
        rows.append(
            (
                "  adaptive / analytic; fixed / analytic",
                f"{(a['adaptive'] / a['exact'] - 1) * 100:+.2f}%; {(a['fixed'] / a['exact'] - 1) * 100:+.2f}%",
                "",
                "",
            )
        )
        rows.append(("  old rule (stop on own error) / analytic", f"{(a['old'] / a['exact'] - 1) * 100:+.2f}%", "", ""))
    cont, shift = qmc(min(s, 256))
    rows.append(
        (
            f"1 m emitter: QMC continued / re-shifted RMS error, 16 rounds of {min(s, 256)}",
            f"{cont / shift:.2f}",
            "< 1",
            f"{cont * 100:.2f}% vs {shift * 100:.2f}% of mean L0",
        )
    )
    r, inv = card(min(s, 256))
    rows.append(
        (
            "single-sided card / double-sided: min over voxels under it",
            f"{r * 100:.1f}%",
            ">= 90%",
            f"{inv} invalid voxels",
        )
    )
    print("| case | measured | done when | notes |\n|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
