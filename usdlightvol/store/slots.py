"""Shadow slots: which of a volume's four mask channels (R, G, B, A) a shadowed light uses.

Lights with `pointLightVolume:bakedShadows` get slots 0-3 greedily so that no two lights whose
cull ranges overlap (|c_i - c_j| < R_i + R_j, centres c and ranges R in stage units) share a
slot: then at any point at most one light of a slot reaches, and one RGBA mask texture per
volume holds every light's shadow.  Lights are taken in order of decreasing range (the
brightest first, as the range grows with brightness), ties by prim path; each takes the lowest
slot no overlapping, already placed light uses.  A light left without one gets slot -1 (it is
evaluated unshadowed) and a warning naming it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

SLOTS = 4
NO_SLOT = -1


def assign_slots(paths: Sequence[str], centres: np.ndarray, ranges: np.ndarray) -> tuple[dict[str, int], list[str]]:
    """({prim path: slot 0-3 or -1}, warnings) for lights at centres (M, 3) with ranges (M,)."""
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    ranges = np.asarray(ranges, np.float64).reshape(-1)
    m = len(paths)
    if m == 0:
        return {}, []
    gap = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2)
    overlap = gap < ranges[:, None] + ranges[None, :]
    np.fill_diagonal(overlap, False)
    order = sorted(range(m), key=lambda i: (-ranges[i], paths[i]))
    slot = np.full(m, NO_SLOT, np.int64)
    warnings: list[str] = []
    for i in order:  # one step per light (a handful), not per voxel
        used = set(slot[overlap[i] & (slot >= 0)].tolist())
        free = [s for s in range(SLOTS) if s not in used]
        if free:
            slot[i] = free[0]
            continue
        rivals = sorted(paths[j] for j in np.nonzero(overlap[i] & (slot >= 0))[0])
        warnings.append(
            f"{paths[i]}: no free shadow slot (its range overlaps {len(rivals)} shadowed lights "
            f"holding all {SLOTS} slots: {', '.join(rivals)}); it is evaluated without baked shadows"
        )
    return {p: int(s) for p, s in zip(paths, slot)}, warnings


def assign_lights(lights: list) -> list[str]:
    """Set `shadow_slot` on the PackedLights with baked_shadows (slot -1 on the others);
    returns the warnings for shadowed lights left without a slot."""
    shadowed = [lt for lt in lights if lt.baked_shadows and lt.range > 0]
    for lt in lights:
        lt.shadow_slot = NO_SLOT
    found, warnings = assign_slots(
        [lt.path for lt in shadowed],
        np.array([lt.position for lt in shadowed]).reshape(-1, 3),
        np.array([lt.range for lt in shadowed]),
    )
    for lt in shadowed:
        lt.shadow_slot = found[lt.path]
    return warnings
