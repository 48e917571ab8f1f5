"""The Python API a DCC hook calls: progress and cancel, argument checks, documentation, and
evaluate()'s input checks."""

import dataclasses
import inspect
import threading
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import BakeCancelled, BakeError, BakeOptions, sh
from usdlightvol.runtime.evaluate import evaluate_sh

ROOT = Path(__file__).resolve().parents[2]


def _scene(stage, resolution=(2, 2, 2)):
    cube(stage, "/Room", size=4.0, inward=True, mat=material(stage, "/M", (0.5,) * 3, (1, 1, 1)))
    volume(stage, "/Vol", size=(3, 3, 3), resolution=resolution)
    return stage


def _src(tmp_path, resolution=(2, 2, 2)) -> Path:
    st = _scene(new_stage(str(tmp_path / "s.usda")), resolution)
    st.GetRootLayer().Save()
    return tmp_path / "s.usda"


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# -- progress and cancel ---------------------------------------------------------------------


def test_progress_reports_fraction_and_status_from_the_calling_thread(tmp_path):
    calls = []
    me = threading.get_ident()
    usdlightvol.bake(
        str(_src(tmp_path, (4, 4, 4))),
        samples=64,
        threads=2,
        progress=lambda f, s: calls.append((f, s, threading.get_ident())),
    )
    fractions = [c[0] for c in calls]
    assert all(c[2] == me for c in calls)
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and calls[-1][:2] == (1.0, "done")
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert any(s == "tracing /Vol (1 of 1)" for _, s, _ in calls) and any(s == "writing files" for _, s, _ in calls)


@pytest.mark.parametrize("when", ["reading the stage", "tracing /Vol (1 of 1)", "writing files"])
def test_cancel_stops_cleanly_at_every_step(tmp_path, when):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=8)  # earlier results to keep
    before = _tree(tmp_path)
    ev = threading.Event()

    def progress(fraction, status):
        if status == when:
            ev.set()

    with pytest.raises(BakeCancelled):
        usdlightvol.bake(str(src), samples=8, seed=4, progress=progress, cancel=ev)
    assert _tree(tmp_path) == before
    assert not Sdf.Layer.FindOrOpen(str(src)).dirty


def test_cancel_from_another_thread_stops_a_long_bake_quickly_and_restores_a_live_stage(tmp_path):
    stage = _scene(new_stage(str(tmp_path / "s.usda")), (8, 8, 8))
    stage.GetRootLayer().Save()
    before_layer = stage.GetRootLayer().ExportToString()
    before = _tree(tmp_path)
    ev = threading.Event()
    timer = threading.Timer(0.5, ev.set)
    timer.start()
    import time

    t0 = time.perf_counter()
    with pytest.raises(BakeCancelled):
        usdlightvol.bake(stage, samples=65536, cancel=ev)  # minutes if not cancelled
    assert time.perf_counter() - t0 < 5
    assert stage.GetRootLayer().ExportToString() == before_layer and _tree(tmp_path) == before


def test_a_progress_callback_that_raises_stops_the_bake(tmp_path):
    src = _src(tmp_path)
    before = _tree(tmp_path)

    def progress(fraction, status):
        if status.startswith("tracing"):
            raise RuntimeError("the host application closed")

    with pytest.raises(RuntimeError, match="host application"):
        usdlightvol.bake(str(src), samples=8, progress=progress)
    assert _tree(tmp_path) == before


# -- arguments ----------------------------------------------------------------------------------


def test_options_given_twice_raise(tmp_path):
    with pytest.raises(BakeError, match="options given twice: options= and samples="):
        usdlightvol.bake(str(_src(tmp_path)), options=BakeOptions(samples=8), samples=64)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"samples": "32"}, "samples must be a whole number, got str '32'"),
        ({"samples": 3.5}, "samples must be a whole number, got float"),
        ({"samples": True}, "samples must be a whole number, got bool"),
        ({"samples": 0}, "samples must be >= 1"),
        ({"samples": 1 << 21}, "samples must be <= 1048576"),
        ({"seed": -1}, "seed must be >= 0"),
        ({"seed": None}, "seed must be a whole number"),
        ({"threads": 0}, "threads must be >= 1"),
        ({"threads": 5000}, "threads must be <= 1024"),
        ({"max_depth": -1}, "max_depth must be >= 0"),
        ({"target_error": 0.0}, "target_error must be > 0"),
        ({"target_error": float("nan")}, "target_error must be finite"),
        ({"target_error": "0.1"}, "target_error must be a number"),
        ({"time_budget": -1.0}, "time_budget must be > 0"),
        ({"time_budget": float("inf")}, "time_budget must be finite"),
        ({"max_samples": 0}, "max_samples must be >= 1"),
        ({"time": float("nan")}, "time must be finite"),
        ({"qmc": 1}, "qmc must be True or False, got int"),
        ({"probes": "no"}, "probes must be True or False"),
        ({"sample": 8}, "unknown bake option 'sample'"),
        ({"progress": 5}, "progress must be a callable"),
        ({"cancel": True}, "cancel must be a threading.Event"),
        ({"output": 3}, "output must be a file path"),
        ({"output": ""}, "output must not be empty"),
        ({"data_dir": ["x"]}, "data_dir must be a file path"),
        ({"options": {"samples": 8}}, "options must be a usdlightvol.BakeOptions, got dict"),
    ],
)
def test_argument_errors_name_the_argument(tmp_path, kwargs, needle):
    src = _src(tmp_path)
    before = _tree(tmp_path)
    with pytest.raises(BakeError) as e:
        usdlightvol.bake(str(src), **kwargs)
    assert needle in str(e.value) and "\n" not in str(e.value)
    assert _tree(tmp_path) == before


def test_stage_argument_type_is_checked():
    with pytest.raises(BakeError, match="stage must be a Usd.Stage or a file path, got int"):
        usdlightvol.bake(42)
    with pytest.raises(BakeError, match="stage must be a Usd.Stage or a file path, got NoneType"):
        usdlightvol.evaluate(None, [[0, 0, 0]], [0, 1, 0])


def test_numpy_scalars_are_accepted(tmp_path):
    r = usdlightvol.bake(str(_src(tmp_path)), samples=np.int64(8), target_error=np.float32(0.5), qmc=np.bool_(True))
    assert r.samples == 8


def test_rounded_sample_count_is_reported(tmp_path):
    r = usdlightvol.bake(str(_src(tmp_path)), samples=9)
    assert r.samples == 16  # 8 replicates of ceil(9 / 8) = 2
    assert any(w.startswith("samples 9 rounded up to 16") for w in r.warnings)
    exact = usdlightvol.bake(str(_src(tmp_path)), samples=24)
    assert exact.samples == 24 and not any("rounded" in w for w in exact.warnings)


def test_missed_target_error_warns_naming_the_volume(tmp_path):
    # 1 % is out of reach at 16 samples (worst ~20 %); a far tighter target only makes the
    # radiance cache work to its cap (seconds) before the same warning
    r = usdlightvol.bake(str(_src(tmp_path)), samples=8, target_error=0.01, max_samples=16)
    msg = [w for w in r.warnings if w.startswith("target error 0.01 not reached in /Vol (8 of 8 voxels")]
    assert len(msg) == 1 and "--max-samples" in msg[0]
    easy = usdlightvol.bake(str(_src(tmp_path)), samples=8, target_error=1e6)
    assert not any("target error" in w for w in easy.warnings)


# -- documentation ------------------------------------------------------------------------------


def test_every_public_function_and_field_is_documented():
    from usdlightvol.pipeline import bake as baker
    from usdlightvol.pipeline import results
    from usdlightvol.runtime import evaluate
    from usdlightvol.usd import inputs, volumes, writeback

    missing = []
    for mod in (usdlightvol, baker, results, evaluate, inputs, volumes, writeback):
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj) or inspect.isclass(obj):
                if not (obj.__doc__ or "").strip():
                    missing.append(f"{mod.__name__}.{name}")
                for mname, m in vars(obj).items() if inspect.isclass(obj) else ():
                    if not mname.startswith("_") and (inspect.isfunction(m) or isinstance(m, property)):
                        if not (m.__doc__ or "").strip():
                            missing.append(f"{mod.__name__}.{name}.{mname}")
    assert not missing, missing
    for cls in (BakeOptions, usdlightvol.BakeResult, usdlightvol.pipeline.bake.VolumeStats):
        for f in dataclasses.fields(cls):
            assert len(f.metadata.get("doc", "")) > 10, f"{cls.__name__}.{f.name}"
            assert f"    {f.name}: " in cls.__doc__
    assert "progress(fraction, status)" in usdlightvol.bake.__doc__ and "cancel" in usdlightvol.bake.__doc__


def test_py_typed_marker_is_shipped():
    assert (ROOT / "usdlightvol" / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "py.typed" in data["tool"]["setuptools"]["package-data"]["usdlightvol"]


# -- evaluate's inputs ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    folder = tmp_path_factory.mktemp("baked")
    usdlightvol.bake(str(_src(folder)), samples=16)
    return folder / "s.usda"


@pytest.mark.parametrize(
    "points, normals, needle",
    [
        (np.zeros((3, 5)), [0, 1, 0], r"points must have shape \(N, 3\), got \(3, 5\) \(transposed\? pass points.T\)"),
        (np.zeros(5), [0, 1, 0], r"points must have shape \(N, 3\), got \(5,\)"),
        (np.zeros(3), [0, 1, 0], r"points must have shape \(N, 3\), got \(3,\)"),
        (np.zeros((2, 3, 1)), [0, 1, 0], r"points must have shape \(N, 3\), got \(2, 3, 1\)"),
        (np.zeros((4, 2)), [0, 1, 0], r"got \(4, 2\)"),
        ("abc", [0, 1, 0], "points must be numbers"),
        ([[0, 0], [1, 1, 1]], [0, 1, 0], "points must be numbers"),
        ([[np.nan, 0, 0]], [0, 1, 0], r"points: 1 row\(s\) are not finite \(NaN or Inf\), the first at index 0"),
        ([[0, 0, 0], [np.inf, 0, 0]], [0, 1, 0], "the first at index 1"),
        (np.zeros((2, 3)), np.zeros((3, 3)), r"normals must have shape \(2, 3\) \(one per point\) or \(3,\)"),
        (np.zeros((2, 3)), [0, 1], r"normals must have shape"),
        (np.zeros((2, 3)), [[0, 0, 0], [0, 1, 0]], "normal\\(s\\) have zero length, the first at index 0"),
        (np.zeros((2, 3)), [0, np.nan, 0], "normals: 2 row"),
    ],
)
def test_evaluate_rejects_bad_inputs(baked, points, normals, needle):
    with pytest.raises(BakeError, match=needle):
        usdlightvol.evaluate(str(baked), points, normals)


def test_evaluate_broadcasts_one_normal_and_matches_the_sh_formula(baked):
    stage = Usd.Stage.Open(str(baked))
    pts = np.array([[0.1, 0.2, 0.3], [-0.9, 0.4, 1.1], [1.0, -1.0, 0.0]])
    n = np.array([0.0, 2.0, 0.0])  # not unit: normalised
    L0, L1 = evaluate_sh(stage, pts)
    expected = L0 + np.einsum("ncj,j->nc", L1, n / 2.0)
    one = usdlightvol.evaluate(stage, pts, n)
    assert np.allclose(one, expected, rtol=1e-12, atol=0)
    assert np.array_equal(one, usdlightvol.evaluate(stage, pts, [n]))
    assert np.array_equal(one, usdlightvol.evaluate(stage, pts, np.tile(n, (3, 1))))
    assert usdlightvol.evaluate(stage, np.zeros((0, 3)), n).shape == (0, 3)
    assert np.array_equal(sh.evaluate(L0, L1, np.tile(n / 2, (3, 1))), one)


def test_evaluate_of_an_unbaked_stage_warns(tmp_path):
    with pytest.warns(UserWarning, match="no baked light volumes"):
        out = usdlightvol.evaluate(_scene(new_stage()), [[0, 0, 0]], [0, 1, 0])
    assert np.array_equal(out, np.zeros((1, 3)))


def test_evaluate_of_a_baked_stage_does_not_warn(baked):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        usdlightvol.evaluate(str(baked), [[0, 0, 0]], [0, 1, 0])


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "delete"])
def test_damaged_atlas_is_a_bake_error_naming_the_file(tmp_path, damage):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=8)
    atlas = tmp_path / "s.lightvolumes.exr"
    data = atlas.read_bytes()
    if damage == "truncate":
        atlas.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        atlas.write_bytes(b"\x76\x2f\x31\x01" + b"\x00" * (len(data) - 4))
    elif damage == "empty":
        atlas.write_bytes(b"")
    else:
        atlas.unlink()
    with pytest.raises(BakeError) as e:
        usdlightvol.evaluate(str(src), [[0, 0, 0]], [0, 1, 0])
    assert "s.lightvolumes.exr" in str(e.value) and "\n" not in str(e.value)
