"""stage_info / format_info: what a stage holds for the baker and what a bake will cost."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import usdlightvol
from usdlightvol.options import DEFAULT_SAMPLES
from usdlightvol.transport.integrator import PREPASS_FIRST, PREPASS_RAYS
from usdlightvol.views import report

SAMPLES = Path(__file__).resolve().parents[2] / "samples"
CORNELL = SAMPLES / "cornell" / "cornell.usda"


def test_unbaked_cornell():
    info = report.stage_info(str(CORNELL), measure=False)
    json.dumps(info)
    assert info["meters_per_unit"] == 0.01 and info["up_axis"] == "Y"
    (v,) = info["volumes"]
    assert v["path"] == "/Cornell/LightVolume" and v["resolution"] == [17, 17, 17] and v["voxels"] == 4913
    assert not v["baked"] and v["bake"] and v["vdb_bytes_estimated"] and v["stats"] == {}
    assert v["atlas_bytes"] == 19**3 * 3 * 4 * 2
    assert v["voxel_size"] == pytest.approx([555 / 17] * 3)
    (light,) = info["lights"]
    assert light["path"] == "/Cornell/Lights/CeilingLight" and light["type"] == "AreaLight"
    assert light["radiance"] == pytest.approx([17.0, 17 * 0.7058824, 17 * 0.23529412], rel=1e-6)
    assert info["meshes"] == 7 and info["triangles"] == 5 * 2 + 2 * 12 and info["emissive_triangles"] == 0
    e = info["estimate"]
    assert e["voxels"] == 4913 and e["samples"] == DEFAULT_SAMPLES and e["method"].startswith("assumed")
    assert e["seconds"] == pytest.approx(
        4913 * (DEFAULT_SAMPLES * e["rays_per_sample"] + e["prepass_rays_per_voxel"]) / e["rays_per_second"]
    )
    text = report.format_info(info)
    assert "/Cornell/LightVolume" in text and "17x17x17" in text and "CeilingLight" in text and "estimate" in text


def test_baked_cornell_reports_files_stats_and_a_measured_estimate(tmp_path):
    src = tmp_path / "cornell.usda"
    shutil.copy(CORNELL, src)
    out = tmp_path / "lit.usda"
    result = usdlightvol.bake(str(src), output=str(out), samples=16)
    info = report.stage_info(str(out), measure=True)
    json.dumps(info)
    (v,) = info["volumes"]
    assert v["baked"] and not v["vdb_bytes_estimated"]
    assert v["vdb_bytes"] == os.path.getsize(tmp_path / "lit.Cornell_LightVolume.vdb")
    s = v["stats"]
    assert s["samples"] == 16 and s["rays"] == result.volumes[0].rays
    assert s["invalidVoxels"] == result.volumes[0].invalid
    assert s["seconds"] > 0 and len(s["meanL0"]) == 3
    (atlas,) = info["atlases"]
    assert atlas["file"] == str(tmp_path / "lit.lightvolumes.exr") and atlas["bytes"] > 0
    assert np.prod(atlas["size"]) * 8 == atlas["gpu_bytes"] >= v["atlas_bytes"]
    e = info["estimate"]
    assert e["samples"] == 16 and e["method"].startswith("measured")
    # rays per sample measured on a voxel subset is close to what the whole bake traced
    traced = 4913 - s["invalidVoxels"]  # voxels inside the blocks are skipped
    assert PREPASS_FIRST <= e["prepass_rays_per_voxel"] <= PREPASS_RAYS
    pre = 4913 * e["prepass_rays_per_voxel"]  # the pre-pass of the subset, per voxel
    assert e["rays_per_sample"] == pytest.approx((s["rays"] - pre) / (traced * 16), rel=0.15)
    assert e["rays_per_second"] > 0 and e["seconds"] > 0
    again = report.stage_info(str(out), samples=1024, measure=False)["estimate"]
    assert again["samples"] == 1024 and again["method"].startswith("rays per sample from")
    assert "yes" in report.format_info(info) and "lit.lightvolumes.exr" in report.format_info(info)


def test_info_shows_what_the_read_approximated():
    from pxr import UsdGeom

    from tests.support.scenes import new_stage, volume

    st = new_stage()
    volume(st, "/V", size=(2, 2, 2), resolution=(4, 4, 4))
    UsdGeom.Sphere.Define(st, "/A")
    UsdGeom.Sphere.Define(st, "/B")
    UsdGeom.BasisCurves.Define(st, "/Hair")
    info = report.stage_info(st, measure=False)
    assert info["approximations"] == [
        "2 implicit shapes (Sphere, Cube, Cylinder, Cone, Capsule, Plane) tessellated",
        "1 BasisCurves prim ignored (not a mesh or implicit shape)",
    ]
    text = report.format_info(info)
    assert "approx.   2 implicit shapes" in text and "approx.   1 BasisCurves prim ignored" in text
