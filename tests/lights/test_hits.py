"""lighthits.LightHits against brute force: every ray tested against every light's own exact
hit() (lights.py), with more hittable lights than ANALYTIC_MAX (the Embree proxy walk) and
with few (the direct tests); rays aimed at points near each light's edges, so a proxy that
does not enclose its light loses hits."""

import numpy as np
import pytest

from usdlightvol.lights import hits as lighthits
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.hits import LightHits
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sampler import LightSet
from usdlightvol.lights.sphere import SphereLight


def _lights():
    x, y, z = np.eye(3)
    return [
        SphereLight("/S0", np.array([1.0, 2.0, 3.0]), centre=np.array([0.0, 0.0, 2.0]), radius=0.5),
        PointLight("/P", np.ones(3), position=np.array([0.3, 0.3, 0.3]), min_distance=1e-3),  # not hittable
        SphereLight("/S1", np.ones(3), centre=np.array([0.0, 0.0, 4.0]), radius=0.3),
        AreaLight(
            "/R0", np.array([2.0, 1.0, 1.0]), centre=np.array([1.5, 0.5, 3.0]), ex=0.4 * x, ey=0.25 * y, shape="rect"
        ),  # emits along -(ex x ey) = -Z
        AreaLight(
            "/R1", np.ones(3), centre=np.array([-1.5, 0.2, 3.5]), ex=0.3 * y, ey=0.5 * x, shape="rect"
        ),  # emits along +Z: seen from behind
        DistantLight("/Sun", np.ones(3), direction=np.array([0, 1.0, 0]), angle=0.0),  # not hittable
        AreaLight(
            "/D0", np.array([0.5, 0.5, 4.0]), centre=np.array([0.5, -1.5, 3.0]), ex=0.4 * x, ey=-0.4 * y, shape="disk"
        ),  # emits along +Z? -(x cross -y) = +Z
        AreaLight("/D1", np.ones(3), centre=np.array([-0.5, -1.2, 5.0]), ex=0.35 * y, ey=0.35 * x, shape="disk"),
        AreaLight(
            "/C",
            np.array([3.0, 3.0, 0.5]),
            centre=np.array([1.0, 1.5, 5.0]),
            ex=0.6 * x,
            ey=0.15 * y,
            ez=0.15 * z,
            shape="cylinder",
        ),
        SphereLight("/S2", np.zeros(3), centre=np.array([-1.0, 1.5, 2.5]), radius=0.4),  # black
    ]


def _targets(lights, per=60, seed=0):
    """Points on (and at the very edges of) every finite light."""
    rng = np.random.default_rng(seed)
    out = []
    for light in lights:
        u = rng.random((per, 2))
        u[: per // 3] = np.where(rng.random((per // 3, 2)) < 0.5, 0.0005, 0.9995)  # edges / rim
        if isinstance(light, SphereLight):
            w = rng.normal(size=(per, 3))
            out.append(light.centre + light.radius * 0.9995 * w / np.linalg.norm(w, axis=1, keepdims=True))
        elif isinstance(light, AreaLight):
            out.append(light.points(u)[0])
    return np.concatenate(out)


def _brute(lights, o, d, tmax):
    """(ray, light, t, radiance) sorted by (ray, light), from each light's own hit()."""
    rows = []
    for li, light in enumerate(lights):
        t, rad = light.hit(o, d)
        ok = np.isfinite(t) & (t < tmax) & np.any(rad > 0, axis=1)
        for r in np.nonzero(ok)[0]:
            rows.append((r, li, t[r], *rad[r]))
    return np.array(sorted(rows, key=lambda row: (row[0], row[1]))).reshape(-1, 6)


def _got(hits, o, d, tmax):
    ray, lid, t, rad = hits.along(o, d, tmax)
    assert ray.dtype.kind == "i" and lid.dtype.kind == "i" and rad.shape == (len(ray), 3)
    rows = np.column_stack([ray, lid, t, rad])
    return rows[np.lexsort((lid, ray))]


def _rays(lights, seed):
    rng = np.random.default_rng(seed)
    q = _targets(lights, seed=seed)
    o = np.concatenate(
        [
            rng.uniform(-3, 3, (len(q) // 2, 3)) * [1, 1, 0.3],
            rng.uniform(-3, 3, (len(q) - len(q) // 2, 3)) * [1, 1, 0.3] + [0, 0, 8.0],
        ]
    )
    d = q - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # half the rays unbounded; the others end at a random fraction of the way to the target and beyond
    tmax = np.where(rng.random(len(o)) < 0.5, np.inf, np.linalg.norm(q - o, axis=1) * rng.uniform(0.5, 1.5, len(o)))
    return o, d, tmax


@pytest.mark.parametrize("seed", [1, 2])
def test_proxy_walk_finds_exactly_the_lights_each_ray_crosses(seed):
    lights = _lights()
    hits = LightHits(LightSet(lights))
    assert hits.ids.tolist() == [0, 2, 3, 4, 6, 7, 8, 9] and len(hits.ids) > lighthits.ANALYTIC_MAX
    o, d, tmax = _rays(lights, seed)
    ref, got = _brute(lights, o, d, tmax), _got(hits, o, d, tmax)
    assert len(ref) > 0.5 * len(o)
    assert np.array_equal(got[:, :2], ref[:, :2])
    assert np.allclose(got[:, 2:], ref[:, 2:], rtol=1e-12, atol=0)


def test_a_ray_through_a_row_of_lights_sees_each_once():
    """Twelve spheres on one line (24 proxy faces before the last one's far side); a ray ending
    at t = 4 sees the four whose near side (t = 0.7 .. 3.7) comes before."""
    lights = [
        SphereLight(f"/S{i}", np.full(3, 1.0 + i), centre=np.array([0.0, 0.0, 1.0 + i]), radius=0.3) for i in range(12)
    ]
    hits = LightHits(LightSet(lights))
    o = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.05, 0.02, 30.0]])
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    ray, lid, t, rad = hits.along(o, d, np.array([np.inf, 4.0, np.inf]))
    order = np.lexsort((lid, ray))
    ray, lid, t, rad = ray[order], lid[order], t[order], rad[order]
    assert ray.tolist() == [0] * 12 + [1] * 4 + [2] * 12 and lid.tolist() == list(range(12)) + [0, 1, 2, 3] + list(
        range(12)
    )
    assert np.allclose(t[:12], np.arange(12) + 0.7, rtol=1e-12)
    far = 30.0 - (1.0 + np.arange(12)) - np.sqrt(0.09 - 0.05**2 - 0.02**2)
    assert np.allclose(t[16:], far, rtol=1e-12)
    assert np.array_equal(rad[:, 0], 1.0 + lid)


def test_few_lights_are_tested_directly():
    lights = [_lights()[i] for i in (0, 3, 8, 9)] + [PointLight("/P", np.ones(3), position=np.zeros(3))]
    hits = LightHits(LightSet(lights))
    assert hits.ids.tolist() == [0, 1, 2, 3]  # the last one black: hits on it are not reported
    o, d, tmax = _rays(lights, 3)
    ref, got = _brute(lights, o, d, tmax), _got(hits, o, d, tmax)
    assert len(ref) > 0.3 * len(o)
    assert np.array_equal(got[:, :2], ref[:, :2]) and np.allclose(got[:, 2:], ref[:, 2:], rtol=1e-12, atol=0)


def test_no_hittable_lights_and_no_rays():
    for hits in (LightHits(LightSet([PointLight("/P", np.ones(3), position=np.zeros(3))])), LightHits(LightSet([]))):
        assert hits.empty and hits.ids.tolist() == []
        ray, lid, t, rad = hits.along(np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)), np.full(2, np.inf))
        assert ray.shape == lid.shape == t.shape == (0,) and rad.shape == (0, 3)
    hits = LightHits(LightSet(_lights()))
    ray, lid, t, rad = hits.along(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    assert ray.shape == (0,) and rad.shape == (0, 3)
    # rays that miss every light
    ray, lid, t, rad = hits.along(np.zeros((2, 3)), np.array([[0, 0, -1.0], [0, -1.0, 0]]), np.full(2, np.inf))
    assert len(ray) == 0 and rad.shape == (0, 3) and ray.dtype.kind == "i"


def test_rays_grazing_a_sphere_near_its_bounding_box_faces():
    """Chords through points 0.9995 r from a sphere's centre along each axis: the sphere bulges
    to within 0.05% of its box proxy there, so a proxy any smaller loses these hits."""
    lights = _lights()
    hits = LightHits(LightSet(lights))
    o, d = [], []
    for light in lights:
        if not isinstance(light, SphereLight):
            continue
        for k in range(3):
            for sign in (1.0, -1.0):
                q = light.centre.copy()
                q[k] += sign * 0.9995 * light.radius
                for j in range(3):
                    if j != k:
                        e = np.zeros(3)
                        e[j] = 1.0
                        o.append(q - 5.0 * e)
                        d.append(e)
    o, d = np.array(o), np.array(d)
    tmax = np.full(len(o), np.inf)
    ref, got = _brute(lights, o, d, tmax), _got(hits, o, d, tmax)
    assert len(ref) >= 0.6 * len(o)  # the black sphere's chords carry no radiance
    assert np.array_equal(got[:, :2], ref[:, :2]) and np.allclose(got[:, 2:], ref[:, 2:], rtol=1e-12, atol=0)


@pytest.mark.parametrize("which", [(0, 3, 9), tuple(range(10))])
def test_a_hit_exactly_at_tmax_is_not_reported(which):
    """Lights count only strictly before tmax (0 < t < tmax); black lights never."""
    lights = [_lights()[i] for i in which]
    hits = LightHits(LightSet(lights))
    o, d, _ = _rays(lights, 4)
    ls = LightSet(lights)
    first = np.full(len(o), np.inf)
    for i in range(len(lights)):  # the distances LightSet.hit reports (to the last bit)
        t, rad = ls.hit(np.full(len(o), i), o, d)
        first = np.minimum(first, np.where(np.any(rad > 0, axis=1), t, np.inf))
    hit = np.isfinite(first)
    assert hit.sum() > 20
    ray, lid, t, rad = hits.along(o[hit], d[hit], first[hit])  # tmax = the first hit itself
    assert np.all(t < first[hit][ray])
    # the first light of each ray is not among them; a little beyond it (past the float32
    # rounding of the proxies' distances), it is
    firsts = {(r, round(x, 9)) for r, x in zip(ray.tolist(), t.tolist())}
    assert not any((i, round(x, 9)) in firsts for i, x in enumerate(first[hit].tolist()))
    ray, lid, t, rad = hits.along(o[hit], d[hit], first[hit] * (1 + 1e-5) + 1e-5)
    assert set(ray.tolist()) == set(range(hit.sum())) and np.all(rad.max(axis=1) > 0)


def test_empty_answers_have_integer_indices():
    for hits in (
        LightHits(LightSet([PointLight("/P", np.ones(3), position=np.zeros(3))])),
        LightHits(LightSet(_lights())),
    ):
        ray, lid, t, rad = hits.along(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        assert ray.dtype == lid.dtype == np.int64 and t.shape == (0,) and rad.shape == (0, 3)
