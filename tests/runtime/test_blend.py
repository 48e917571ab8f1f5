"""Blending of many volumes as the reference system's shader does it (usdlightvol.runtime.blend)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd

import usdlightvol
from tests.support.runtime_scenes import baked_overlap, box_volume, synthetic
from usdlightvol.runtime import blend
from usdlightvol.usd import schema


def _constant(value, res=(4, 4, 4), l1=(0.0, 0.0, 0.0)):
    n = int(np.prod(res))
    L0 = np.tile(np.asarray(value, float), (n, 1))
    L1 = np.tile(np.asarray(l1, float)[None, :], (n, 3, 1)).reshape(n, 3, 3)
    return L0, L1, res


def _ramp(res, slope):
    """L0 linear in local x (exact under trilinear filtering), L1 zero."""
    rx, ry, rz = res
    x = (np.arange(rx) + 0.5) / rx - 0.5
    xs = np.tile(x, ry * rz)
    L0 = np.stack([1.0 + slope * xs] * 3, axis=1)
    return L0, np.zeros((len(L0), 3, 3)), res


def _eval(volumes, at, pts):
    return blend.volume_sh(volumes, [at.image], pts)


def test_weights_decide_priority():
    at, e = synthetic([_constant((1.0, 1.0, 1.0)), _constant((3.0, 3.0, 3.0))])
    p = np.array([[0.0, 0.0, 0.0]])  # deep inside both (blend width 0.25 of 4 m)
    a = box_volume(e[0], (0, 0, 0), (4, 4, 4), weight=1.0, path="/A")
    b = box_volume(e[1], (0, 0, 0), (4, 4, 4), weight=0.0, path="/B")
    assert _eval([a, b], at, p)[0][0] == pytest.approx([1, 1, 1], abs=1e-3)
    a.weight, b.weight = 0.0, 1.0
    assert _eval([a, b], at, p)[0][0] == pytest.approx([3, 3, 3], abs=1e-3)
    c = box_volume(e[0], (0, 0, 0), (2, 2, 2), weight=0.0, path="/C")  # equal weights: the smaller first
    b.weight = 0.0
    assert _eval([b, c], at, p)[0][0] == pytest.approx([1, 1, 1], abs=1e-3)


def test_edge_mask_fades_the_first_over_the_second():
    at, e = synthetic([_constant((1.0, 1.0, 1.0)), _constant((3.0, 3.0, 3.0))])
    a = box_volume(e[0], (0, 0, 0), (2, 2, 2), weight=1.0, blend_width=0.5, path="/A")
    b = box_volume(e[1], (0, 0, 0), (6, 6, 6), weight=0.0, path="/B")
    # 0.1 m inside A's +x face: mask 0.2 (y, z deep inside): 0.2 * 1 + 0.8 * 3
    L0, _ = _eval([a, b], at, np.array([[0.9, 0.0, 0.0]]))
    assert L0[0] == pytest.approx([2.6, 2.6, 2.6], abs=2e-3)
    # A alone (no second volume) is not faded
    L0, _ = _eval([a], at, np.array([[0.9, 0.0, 0.0]]))
    assert L0[0] == pytest.approx([1, 1, 1], abs=1e-3)
    # outside every volume: 0
    L0, L1 = _eval([a, b], at, np.array([[10.0, 0.0, 0.0]]))
    assert not L0.any() and not L1.any()


def test_additive_volumes_add_and_the_cap_holds():
    fields = [_constant((1.0, 2.0, 3.0))] + [_constant((0.5, 0.5, 0.5))] * 6
    at, e = synthetic(fields)
    base = box_volume(e[0], (0, 0, 0), (4, 4, 4), path="/Base")
    adds = [box_volume(e[i], (0, 0, 0), (2 + 0.1 * i, 2, 2), additive=True, path=f"/Add{i}") for i in range(1, 7)]
    p = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])  # inside all / inside the base only
    L0, _ = _eval([base] + adds[:2], at, p)
    assert L0[0] == pytest.approx([2.0, 3.0, 4.0], abs=2e-3)  # two additive volumes add
    assert L0[1] == pytest.approx([1.0, 2.0, 3.0], abs=2e-3)
    L0, _ = _eval([base] + adds, at, p)
    assert L0[0] == pytest.approx([3.0, 4.0, 5.0], abs=2e-3)  # six contain it: four are summed
    L0, _ = blend.volume_sh([base] + adds, [at.image], p, max_overdraw=1)
    assert L0[0] == pytest.approx([1.5, 2.5, 3.5], abs=2e-3)


def test_colour_intensity_and_rotation_are_applied():
    at, e = synthetic([_constant((1.0, 1.0, 1.0), l1=(0.2, 0.0, 0.0))])
    rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # +x -> +y (row vectors)
    v = box_volume(e[0], (0, 0, 0), (2, 2, 2), colour=np.array([2.0, 1.0, 0.5]), rotation=rot)
    L0, L1 = _eval([v], at, np.zeros((1, 3)))
    assert L0[0] == pytest.approx([2.0, 1.0, 0.5], abs=2e-3)
    assert L1[0, 0] == pytest.approx([0.0, 0.4, 0.0], abs=1e-3)
    assert L1[0, 2] == pytest.approx([0.0, 0.1, 0.0], abs=1e-3)


def _max_jump(volumes, at, start, end, steps):
    t = np.linspace(0.0, 1.0, steps)[:, None]
    L0, _ = _eval(volumes, at, start + t * (end - start))
    return float(np.abs(np.diff(L0[:, 0])).max())


def test_blending_is_continuous_across_an_overlap():
    # A (weight 1) ramps 0.5 -> 1.5 over x, B (weight 0) is 5: along a line through both the
    # largest jump halves with the step (continuous); with a hard edge it does not
    at, e = synthetic([_ramp((8, 4, 4), 1.0), _constant((5.0, 5.0, 5.0), res=(6, 6, 6))])
    a = box_volume(e[0], (0, 0, 0), (2, 2, 2), weight=1.0, blend_width=0.25, path="/A")
    b = box_volume(e[1], (0.5, 0, 0), (4, 3, 3), weight=0.0, path="/B")
    start, end = np.array([-0.9, 0.1, 0.2]), np.array([2.3, 0.1, 0.2])
    coarse, fine = _max_jump([a, b], at, start, end, 2001), _max_jump([a, b], at, start, end, 4001)
    step = np.linalg.norm(end - start) / 4000
    # bound: |d/dx| <= |grad A| + max |A - B| / blend width = 0.5 + 4.5 / 0.25 per metre
    assert fine <= (0.5 + 4.5 / 0.25) * step * 1.01
    assert fine == pytest.approx(coarse / 2, rel=0.05)
    hard = box_volume(e[0], (0, 0, 0), (2, 2, 2), weight=1.0, blend_width=0.0, path="/A")
    assert _max_jump([hard, b], at, start, end, 4001) > 2.5  # the jump the mask removes


def test_overlap_sample_blends_continuously(overlap_lit):
    stage = Usd.Stage.Open(str(overlap_lit))
    # a line from the Room-only region through Detail's +x face (x = 0) into Detail
    start, end = np.array([0.6, 1.0, -1.2]), np.array([-0.6, 1.0, -1.2])
    jumps = []
    for steps in (1201, 2401):
        t = np.linspace(0.0, 1.0, steps)[:, None]
        v = usdlightvol.evaluate(stage, start + t * (end - start), (0.0, 1.0, 0.0))
        jumps.append(float(np.abs(np.diff(v, axis=0)).max()))
    assert jumps[1] == pytest.approx(jumps[0] / 2, rel=0.25)  # no step: halves with the spacing
    smooth = schema.SMOOTH_BLENDING
    stage.GetPrimAtPath("/Overlap/Detail").GetAttribute(smooth).Set(0.0)
    t = np.linspace(0.0, 1.0, 2401)[:, None]
    hard = usdlightvol.evaluate(stage, start + t * (end - start), (0.0, 1.0, 0.0))
    assert float(np.abs(np.diff(hard, axis=0)).max()) > 3 * jumps[1]


def test_inputs_are_type_checked(tmp_path_factory):
    from pxr import Sdf

    stage = Usd.Stage.Open(str(baked_overlap(tmp_path_factory.mktemp("overlap"))))
    layer = stage.GetSessionLayer()
    spec = Sdf.CreatePrimInLayer(layer, "/Overlap/Room")
    attr = Sdf.AttributeSpec(spec, schema.WEIGHT, Sdf.ValueTypeNames.String)
    attr.default = "2"
    with pytest.raises(usdlightvol.BakeError, match="lightVolume:weight is authored as string"):
        usdlightvol.evaluate(stage, [[0.0, 1.0, 0.0]], (0, 1, 0))
    spec.RemoveProperty(attr)
    stage.GetPrimAtPath("/Overlap/Room").GetAttribute(schema.INTENSITY).Set(-1.0)
    with pytest.raises(usdlightvol.BakeError, match="lightVolume:intensity must be >= 0"):
        usdlightvol.evaluate(stage, [[0.0, 1.0, 0.0]], (0, 1, 0))


@pytest.fixture(scope="module")
def overlap_lit(tmp_path_factory):
    """The overlap sample baked once for this module's tests that read it (the input checks edit a
    session layer only)."""
    return baked_overlap(tmp_path_factory.mktemp("overlap"))


@pytest.mark.parametrize(
    "name, type_name, value, message",
    [
        (schema.ADDITIVE, "Int", 1, "lightVolume:additive is authored as int; the schema declares bool"),
        (schema.COLOR, "Color3f", (1.0, -0.5, 1.0), "lightVolume:color has a negative component"),
        (schema.SMOOTH_BLENDING, "Float", -0.1, "lightVolume:smoothBlending must be >= 0"),
        (schema.EXPOSURE, "Float", 100.0, "lightVolume:exposure must be within"),
        (schema.DERING, "Token", "bakery", "lightVolume:dering must be one of none, vrc"),
        (schema.WEIGHT, "Float", float("nan"), "lightVolume:weight is not finite"),
    ],
)
def test_bad_runtime_inputs_are_one_line_errors(tmp_path_factory, overlap_lit, name, type_name, value, message):
    from pxr import Gf, Sdf

    stage = Usd.Stage.Open(str(overlap_lit))  # the bad input goes to this stage's session layer only
    spec = Sdf.CreatePrimInLayer(stage.GetSessionLayer(), "/Overlap/Detail")
    attr = Sdf.AttributeSpec(spec, name, getattr(Sdf.ValueTypeNames, type_name))
    attr.default = Gf.Vec3f(*value) if type_name == "Color3f" else value
    with pytest.raises(usdlightvol.BakeError, match="/Overlap/Detail: " + message.replace("(", r"\(")):
        usdlightvol.evaluate(stage, [[0.0, 1.0, 0.0]], (0, 1, 0))
    with pytest.raises(usdlightvol.BakeError, match=message.replace("(", r"\(")):
        usdlightvol.bake(stage, data_dir=str(tmp_path_factory.mktemp("d")), samples=8)


def test_shadow_masks_blend_with_the_sh_weights():
    """Baked point-light shadow channels follow the SH blend: A x mask + B x (1 - mask) over the
    regular volumes, 1 for a volume without a mask and outside every regular volume, and
    additive volumes carry none.  Each mask here is texture 0 of a constant island, whose four
    channels are (L0 rgb, L1r.z) = c."""
    fields = [_constant((c,) * 3, l1=(0.0, 0.0, c)) for c in (0.2, 0.8, 0.05)]
    at, e = synthetic(fields + [_constant((1.0,) * 3)] * 3)
    mask = [(e[i][0][0], e[i][0][1]) for i in range(3)]
    a = box_volume(e[3], (0, 0, 0), (2, 2, 2), weight=1.0, blend_width=0.5, path="/A", shadow_uvw=mask[0])
    b = box_volume(e[4], (0, 0, 0), (6, 6, 6), weight=0.0, path="/B", shadow_uvw=mask[1])
    add = box_volume(e[5], (0, 0, 0), (8, 8, 8), additive=True, path="/Add", shadow_uvw=mask[2])
    p = np.array([[0.9, 0.0, 0.0], [0.0, 0.0, 0.0], [2.5, 0.0, 0.0], [3.5, 0.0, 0.0], [10.0, 0.0, 0.0]])
    _, _, S = blend.volume_sh([a, b, add], [at.image], p, shadows=True)
    # 0.1 m inside A's +x face, mask weight 0.2; deep in A; B only; the additive one only; nothing
    expect = [0.2 * 0.2 + 0.8 * 0.8, 0.2, 0.8, 1.0, 1.0]
    assert S == pytest.approx(np.repeat(np.array(expect)[:, None], 4, axis=1), abs=2e-3)
    b.shadow_uvw = None  # a volume without a mask counts as 1
    _, _, S = blend.volume_sh([a, b], [at.image], p[:1], shadows=True)
    assert S[0] == pytest.approx([0.2 * 0.2 + 0.8] * 4, abs=2e-3)
    L0, L1 = blend.volume_sh([a, b], [at.image], p[:1])  # without shadows: the SH pair only
    assert L0[0] == pytest.approx([1.0] * 3, abs=2e-3)
