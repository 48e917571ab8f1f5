"""Chi-square tests of every sampling routine against its stated density (as Mitsuba does),
plus a check that the test rejects a biased sampler."""

import numpy as np
import pytest

from tests.support.stats import chi_square
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.numeric import sampling

N = 200_000
RNG = np.random.default_rng(12345)
P_MIN = 1e-4


def _frame(axis):
    """An orthonormal frame about axis built by Gram-Schmidt (independent of sampling.py)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    t = helper - a * (helper @ a)
    t /= np.linalg.norm(t)
    return t, np.cross(a, t), a


def _chi2_dirs(dirs, axis, cdf_z, z_range, nz=20, nphi=16):
    """Bins in (z = cos theta about axis, phi); expected mass from the z CDF, phi uniform."""
    t, b, a = _frame(axis)
    z = dirs @ a
    phi = np.arctan2(dirs @ b, dirs @ t) % (2 * np.pi)
    z_edges = np.linspace(*z_range, nz + 1)
    counts, _, _ = np.histogram2d(z, phi, bins=[z_edges, np.linspace(0, 2 * np.pi, nphi + 1)])
    pz = np.diff(cdf_z(z_edges))
    expected = np.outer(pz / pz.sum(), np.full(nphi, 1.0 / nphi)) * len(dirs)
    return chi_square(counts, expected)


def test_uniform_sphere():
    d = sampling.uniform_sphere(RNG.random((N, 2)))
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    assert _chi2_dirs(d, [0.3, -0.5, 0.8], lambda z: (z + 1) / 2, (-1, 1)) > P_MIN


@pytest.mark.parametrize("normal", [[0, 0, 1], [0, 0, -1], [0.6, 0.0, -0.8], [1, 2, 3]])
def test_cosine_hemisphere(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    d = sampling.cosine_hemisphere(RNG.random((N, 2)), np.tile(n, (N, 1)))
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    assert (d @ n).min() >= -1e-12
    assert _chi2_dirs(d, n, lambda z: z**2, (0, 1)) > P_MIN


@pytest.mark.parametrize("cos_max", [0.99, 0.5, -0.3])
def test_uniform_cone(cos_max):
    axis = np.array([0.2, 0.9, -0.4]) / np.linalg.norm([0.2, 0.9, -0.4])
    d = sampling.uniform_cone(RNG.random((N, 2)), np.tile(axis, (N, 1)), cos_max)
    assert (d @ axis).min() >= cos_max - 1e-9
    assert _chi2_dirs(d, axis, lambda z: (z - cos_max) / (1 - cos_max), (cos_max, 1)) > P_MIN


def test_concentric_disk_uniform():
    p = sampling.concentric_disk(RNG.random((N, 2)))
    r2 = (p**2).sum(axis=1)
    assert r2.max() <= 1 + 1e-12
    # r^2 uniform on [0,1] and angle uniform <=> uniform on the disk
    counts, _, _ = np.histogram2d(r2, np.arctan2(p[:, 1], p[:, 0]), bins=[20, 16])
    assert chi_square(counts) > P_MIN


def test_sobol_shift_is_uniform():
    table = sampling.sobol_table(64, 4, seed=3)
    u = sampling.shifted(table, RNG.random((2000, 4)))
    for dim in range(4):
        counts, _ = np.histogram(u[:, dim], bins=32, range=(0, 1))
        assert chi_square(counts) > P_MIN


def test_sphere_light_samples_uniform_in_cone():
    light = SphereLight("/L", np.ones(3), centre=np.array([0.0, 3.0, 0.0]), radius=1.0)
    p = np.zeros((N, 3))
    s = light.sample(p, RNG.random((N, 2)))
    cos_max = np.sqrt(1 - 1 / 9)
    assert _chi2_dirs(s.wi, [0, 1, 0], lambda z: (z - cos_max) / (1 - cos_max), (cos_max, 1)) > P_MIN
    # sampled points lie on the sphere
    q = p + s.wi * s.dist[:, None]
    assert np.allclose(np.linalg.norm(q - light.centre, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("shape", ["rect", "disk", "cylinder"])
def test_area_light_points_uniform(shape):
    light = AreaLight(
        "/L",
        np.ones(3),
        centre=np.zeros(3),
        ex=np.array([2.0, 0, 0]),
        ey=np.array([0, 1.0, 0]),
        ez=np.array([0, 0, 1.0]),
        shape=shape,
    )
    q, n = light.points(RNG.random((N, 2)))
    if shape == "rect":
        counts, _, _ = np.histogram2d(q[:, 0], q[:, 1], bins=[16, 8], range=[[-2, 2], [-1, 1]])
        assert chi_square(counts) > P_MIN
    elif shape == "disk":
        assert (((q[:, 0] / 2) ** 2 + q[:, 1] ** 2) <= 1 + 1e-9).all()
        r2 = (q[:, 0] / 2) ** 2 + q[:, 1] ** 2
        counts, _ = np.histogram(r2, bins=20, range=(0, 1))
        assert chi_square(counts) > P_MIN
    else:
        counts, _, _ = np.histogram2d(q[:, 0], np.arctan2(q[:, 2], q[:, 1]), bins=[16, 16])
        assert chi_square(counts) > P_MIN
        assert np.allclose(np.linalg.norm(q[:, 1:], axis=1), 1.0)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


def test_chi2_rejects_a_biased_sampler():
    u = RNG.random((N, 2))
    u[:, 0] = u[:, 0] ** 1.05  # slightly biased toward the pole
    d = sampling.uniform_sphere(u)
    assert _chi2_dirs(d, [0, 0, 1], lambda z: (z + 1) / 2, (-1, 1)) < 1e-6


@pytest.mark.parametrize("receiver", [[0.3, -0.2, -0.15], [2.0, 1.0, -3.0]])
def test_rect_light_samples_uniform_in_solid_angle(receiver):
    """Spherical rectangle sampling: mass of each patch of the light = its solid angle share."""
    light = AreaLight(
        "/L",
        np.ones(3),
        centre=np.zeros(3),
        ex=np.array([1.0, 0, 0]),
        ey=np.array([0, 0.5, 0]),
        ez=np.array([0, 0, 1.0]),
        shape="rect",
    )  # emits along -z
    p = np.tile(np.asarray(receiver, float), (N, 1))
    s = light.sample(p, RNG.random((N, 2)))
    q = p + s.wi * s.dist[:, None]
    assert np.allclose(q[:, 2], 0.0, atol=1e-9)
    bins = [np.linspace(-1, 1, 11), np.linspace(-0.5, 0.5, 6)]
    counts, _, _ = np.histogram2d(q[:, 0], q[:, 1], bins=bins)
    fine = 40
    gx = (np.arange(10 * fine) + 0.5) / (10 * fine) * 2 - 1
    gy = (np.arange(5 * fine) + 0.5) / (5 * fine) - 0.5
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    r = np.stack([X - receiver[0], Y - receiver[1], np.full_like(X, -receiver[2])], -1)
    dens = np.abs(r[..., 2]) / np.linalg.norm(r, axis=-1) ** 3  # cos / r^2
    expected = dens.reshape(10, fine, 5, fine).sum(axis=(1, 3))
    expected = expected / expected.sum() * N
    assert chi_square(counts, expected) > P_MIN
    omega = dens.sum() * (2 / (10 * fine)) * (1 / (5 * fine))
    assert np.allclose(s.value[:, 0], omega, rtol=2e-3)  # value = L * solid angle
