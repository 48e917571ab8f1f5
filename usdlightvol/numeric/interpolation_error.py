"""The runtime's error of a coarser grid, measured on one baked grid (a pilot), per voxel.

A runtime reads a volume trilinearly between voxel centres (and clamps beyond the outer
centres).  `grid_error` takes a pilot bake, makes the grid a coarser bake would have (the pilot
read at that grid's centres) and reads it back at the pilot's centres as a runtime would: the
difference is the error that grid shows there, interpolation and clamping together, measured
rather than modelled, for E(n)/pi at a random normal (L0, and L1 at half weight: |L1 . n|
averages |L1| / 2; luminance).  The pilot's own noise is taken out by soft thresholding
(NOISE_K noise widths), and the error is relative to max(|L0|, FLOOR x mean |L0|): the per-point
relative error with a floor that the benchmark measures (bench/runtime_error.py).  A grid as
fine as the pilot cannot be measured against it; numeric/refinement.py extrapolates those by
the square of the spacing (trilinear interpolation's error law for smooth fields).  Voxels
inside geometry count 0: no shader samples there.
"""

from __future__ import annotations

import numpy as np

from usdlightvol.numeric.trilinear import sample_trilinear  # the read a runtime makes
from usdlightvol.sh import LUMA

FLOOR = 0.05  # the relative error's floor, a fraction of the volume's mean |L0|
NOISE_K = 3.0  # differences below this many noise widths count as noise


def grid(values: np.ndarray, resolution) -> np.ndarray:
    """Flat voxel values (x fastest, (N, ...)) as an (Rx, Ry, Rz, ...) array."""
    rx, ry, rz = (int(r) for r in resolution)
    v = np.asarray(values).reshape((rz, ry, rx) + np.shape(values)[1:])
    return np.moveaxis(v, (0, 1, 2), (2, 1, 0))


def grid_error(L0: np.ndarray, L1: np.ndarray, se_L0: np.ndarray, valid: np.ndarray, pilot, coarse) -> np.ndarray:
    """(Px, Py, Pz): per pilot voxel, the relative error a grid of resolution `coarse` shows
    there, measured: the pilot read (trilinearly, as a runtime reads) at the coarse grid's
    centres gives the coarse grid's values, read back at the pilot's centres they give what a
    runtime shows; |that - pilot| (L0, and L1 at half weight; luminance) less NOISE_K x the
    pilot's noise, at least 0, over max(|L0|, FLOOR x mean |L0|).  Voxels inside geometry
    count 0 (L0, L1 as filled by the bake there).  Needs no second difference: a coarse grid's
    error is many noise widths, where a pilot's own second difference is not."""
    pilot = tuple(int(r) for r in pilot)
    coarse = tuple(int(r) for r in coarse)
    n = int(np.prod(pilot))
    values = np.concatenate([np.asarray(L0) @ LUMA[:, None], np.einsum("c,ncx->nx", LUMA, np.asarray(L1))], axis=1)
    image = values.reshape(pilot[2], pilot[1], pilot[0], 4)  # (D, H, W, C): x fastest
    ijk = np.stack(np.meshgrid(*[np.arange(c) for c in coarse], indexing="ij"), -1).reshape(-1, 3)
    at_coarse = sample_trilinear(image, (ijk + 0.5) / np.array(coarse, np.float64))
    cimage = at_coarse.reshape(coarse[0], coarse[1], coarse[2], 4).transpose(2, 1, 0, 3)
    pk = np.stack(np.meshgrid(*[np.arange(p) for p in pilot], indexing="ij"), -1).reshape(-1, 3)
    shown = sample_trilinear(cimage, (pk + 0.5) / np.array(pilot, np.float64))  # (x-major order)
    flat = pk[:, 0] + pilot[0] * (pk[:, 1] + pilot[1] * pk[:, 2])
    out = np.zeros(n)
    diff = shown - values[flat]
    ok = np.asarray(valid)[flat] > 0
    l0 = values[flat, 0]
    mean = float(np.abs(l0[ok]).mean()) if ok.any() else 0.0
    if mean <= 0:
        return np.zeros(pilot)
    s0 = np.sqrt(np.asarray(se_L0) ** 2 @ LUMA**2)[flat]
    e = np.maximum(0.0, np.abs(diff[:, 0]) + 0.5 * np.linalg.norm(diff[:, 1:], axis=1) - NOISE_K * 1.5 * s0)
    out[flat] = np.where(ok, e / np.maximum(np.abs(l0), FLOOR * mean), 0.0)
    return grid(out, pilot)
