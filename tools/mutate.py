"""Mutation testing of the numeric core, one module at a time (run through `./dev mutate`).

For module M this makes build/mutate/M/ with links to usdlightvol/ and tests/ and a setup.cfg
that tells mutmut to mutate only M's file (SOURCES: usdlightvol/<folder>/M.py) and to run only
the tests that cover it (MODULES below), then runs mutmut there on one core and prints killed /
total.  mutmut itself
only re-runs, per mutant, the tests that called the mutated function.
Usage: python tools/mutate.py [module ...]      (no module: all of them, one after the other)
"""

from __future__ import annotations

import fnmatch
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# module -> (tests that cover it, mutant-name patterns or None for every function)
MODULES: dict[str, tuple[list[str], list[str] | None]] = {
    "sh": (["tests/numeric/test_sh.py"], None),
    # the distributions and the power heuristic (added for issue 10) are exercised by the dome,
    # emitter and MIS tests
    "sampling": (
        [
            "tests/numeric/test_sampling.py",
            "tests/numeric/test_sampling_maps.py",
            "tests/lights/test_dome_sampling.py",
            "tests/lights/test_emitters.py",
            "tests/transport/test_mis.py",
        ],
        None,
    ),
    # with the fill-ratio tests of tests/store/test_pack.py (synthetic atlases: island_voxels, the tightest variant kept)
    "atlas": (
        [
            "tests/store/test_storage.py",
            "tests/store/test_atlas_sampling.py",
            "tests/store/test_atlas_layout.py",
            "tests/store/test_pack.py::test_fill_ratio_is_island_texels_over_atlas_texels",
            "tests/store/test_pack.py::test_mask_islands_are_packed_with_the_sh_islands",
        ],
        None,
    ),
    "evaluate": (
        [
            "tests/store/test_atlas_sampling.py",
            "tests/runtime/test_evaluate.py",
            "tests/runtime/test_evaluate_checks.py",
        ],
        None,
    ),
    "validity": (["tests/transport/test_validity.py", "tests/transport/test_validity_fill.py"], None),
    # the tests that bake a stage (overlap sample, schema checks) are left out: they only reach
    # blend.py through volume_sh, which the synthetic-atlas tests cover exactly, in a fraction of the time
    "blend": (
        [
            "tests/runtime/test_blend.py",
            "tests/runtime/test_blend_pieces.py",
            "tests/runtime/test_moved_volumes.py::test_rotation_of_removes_scale_and_keeps_mirrors",
            "--deselect",
            "tests/runtime/test_blend.py::test_overlap_sample_blends_continuously",
            "--deselect",
            "tests/runtime/test_blend.py::test_inputs_are_type_checked",
            "--deselect",
            "tests/runtime/test_blend.py::test_bad_runtime_inputs_are_one_line_errors",
        ],
        None,
    ),
    "modes": (
        [
            "tests/runtime/test_modes.py",
            "--deselect",
            "tests/runtime/test_modes.py::test_evaluate_takes_the_mode",
        ],
        None,
    ),
    # the formulas and the packing of what the bake's UsdLux reader (lights.read_light, covered by
    # the lights tests) returns; not the attribute checks, authoring and reading back
    "pointlights": (
        [
            "tests/runtime/test_pointlights.py",
            "tests/runtime/test_pointlights_exact.py",
            "tests/runtime/test_pointlight_range_cap.py",
            "--deselect",
            "tests/runtime/test_pointlights.py::test_speed_1e5_points_x_128_lights",
            "--deselect",
            "tests/runtime/test_pointlights.py::test_pack_stage_and_the_sample",
        ],
        [
            f"usdlightvol.runtime.pointlights.x_{f}__mutmut_*"
            for f in (
                "_pack_sphere",
                "_pack_planar",
                "_range",
                "_model_of",
                "_groups",
                "_clamp01",
                "_sphere",
                "_lobe",
                "_rect",
                "_quad",
                "_disk",
                "_near",
                "_evaluate_chunk",
                "_morton_order",
                "evaluate_lights",
                "irradiance",
            )
        ]
        + [
            "usdlightvol.runtime.pointlights.x\u01c1_Block\u01c1*__mutmut_*",
            "usdlightvol.runtime.pointlights.x\u01c1PackedLight\u01c1quantised__mutmut_*",
        ],
    ),
    # light transport (issue 16, as the modules landed): only the tests that call each module directly;
    # the bakes that reach it through the integrator are left out for time
    "stopping": (
        [
            "tests/transport/test_adaptive_sampling.py::test_pooled_error_and_stopping_rule",
            "tests/transport/test_stopping.py",
        ],
        None,
    ),
    "sequence": (
        [
            "tests/transport/test_adaptive_sampling.py::test_continued_sequence_converges_faster_than_reshifting",
            "tests/transport/test_adaptive_sampling.py::test_sequence_numbers_are_uniform_and_probes_decorrelated",
            "tests/numeric/test_sequence.py",
        ],
        None,
    ),
    "emitters": (
        [
            "tests/lights/test_emitters.py",
            "--deselect",
            "tests/lights/test_emitters.py::test_small_emissive_quad_by_quadrature",
            "--deselect",
            "tests/lights/test_emitters.py::test_furnace_of_six_emissive_prims",
            "tests/lights/test_emissive_mesh.py",
        ],
        None,
    ),
    # every DomeLight test reads an EXR texture through the scene (or DomeMap directly): all fast
    "dome": (
        ["tests/lights/test_dome_sampling.py", "tests/lights/test_dome.py", "tests/lights/test_dome_format.py"],
        None,
    ),
    # the direct tests (not the lamp bake); test_lightsampler_pmf.py runs both code paths
    # (compiled kernels and numpy), as does the kernels' BVH comparison
    "lightsampler": (
        [
            "tests/lights/test_lightsampler.py",
            "tests/lights/test_lightsampler_pmf.py",
            "tests/numeric/test_kernels.py::test_light_bvh_kernels_match_numpy",
            "--deselect",
            "tests/lights/test_lightsampler.py::test_lamps_against_the_analytic_sum",
        ],
        None,
    ),
    # the code that landed after the bbe10ea run (per-cell pick tables, the probes' control
    # variate, the rewritten PickTable): those functions only, with the many-lights tests that
    # call them without a bake of the floor scenes
    "lightsampler-new": (
        [
            "tests/lights/test_lightsampler.py",
            "tests/lights/test_lightsampler_pmf.py",
            "tests/transport/test_many_lights.py",
            "--deselect",
            "tests/lights/test_lightsampler.py::test_lamps_against_the_analytic_sum",
            "--deselect",
            "tests/transport/test_many_lights.py::test_lamps_over_a_floor_against_quadrature",
            "--deselect",
            "tests/transport/test_many_lights.py::test_unshadowed_lamps_are_exact",
        ],
        [
            f"usdlightvol.lights.sampler.x{chr(0x1C1)}{c}{chr(0x1C1)}{f}__mutmut_*"
            for c, f in (
                ("LightSet", "unoccluded"),
                ("LightSampler", "table"),
                ("LightSampler", "sample"),
                ("LightSampler", "pmf"),
                ("CellTables", "*"),
                ("_RowCache", "*"),
                ("PickTable", "*"),
            )
        ]
        + [
            f"usdlightvol.lights.sampler.x_{f}__mutmut_*" for f in ("_cos_past", "cell_importance", "surface_cell_size")
        ],
    ),
    # the cdf helpers of the row-search fix (d09ccaa) and the functions that use them, with the
    # emitter and MIS tests of the `sampling` entry (the emitters' two slow ones left out)
    "sampling-new": (
        [
            "tests/numeric/test_sampling.py",
            "tests/numeric/test_sampling_maps.py",
            "tests/lights/test_dome_sampling.py",
            "tests/lights/test_lightsampler_pmf.py",
            "tests/lights/test_emitters.py",
            "tests/transport/test_mis.py",
            "--deselect",
            "tests/lights/test_emitters.py::test_small_emissive_quad_by_quadrature",
            "--deselect",
            "tests/lights/test_emitters.py::test_furnace_of_six_emissive_prims",
        ],
        [f"usdlightvol.numeric.sampling.x_{f}__mutmut_*" for f in ("closed_cdf", "search_rows", "power_heuristic")]
        + [
            f"usdlightvol.numeric.sampling.x{chr(0x1C1)}{c}{chr(0x1C1)}{f}__mutmut_*"
            for c, f in (("Distribution1D", "__init__"), ("Distribution2D", "__init__"), ("Distribution2D", "sample"))
        ],
    ),
    "lighthits": (
        [
            "tests/lights/test_lights.py::test_rays_see_every_light_they_cross_before_the_surface",
            "tests/lights/test_hits.py",
        ],
        None,
    ),
    # the radiance cache: its direct tests (builds on small Embree scenes, no bake); the three bakes
    # (option, CLI flag, the target given to the cache) and the NEE-alone comparison of the
    # integrator are left out for time: test_cache_build.py calls for_scene with a target directly.
    # The numba kernels (cell_keys, _slot, hash_slots, hash_lookup, take_rows, add_cached,
    # jacobi_step) are not mutated (mutmut skips decorated functions)
    "cache": (
        [
            "tests/transport/test_cache.py",
            "tests/transport/test_cache_build.py",
            "--deselect",
            "tests/transport/test_cache.py::test_bake_option_and_result",
            "--deselect",
            "tests/transport/test_cache.py::test_cli_no_cache_flag",
            "--deselect",
            "tests/transport/test_cache.py::test_the_bake_gives_its_target_to_the_cache",
            "--deselect",
            "tests/transport/test_cache.py::test_light_sampling_alone_after_a_cache_hit_agrees_with_mis",
        ],
        None,
    ),
}

# module -> its file under usdlightvol/ (without .py): the package's folders
SOURCES = {
    "sh": "sh",
    "sampling": "numeric/sampling",
    "sequence": "numeric/sequence",
    "atlas": "store/atlas",
    "evaluate": "runtime/evaluate",
    "blend": "runtime/blend",
    "modes": "runtime/modes",
    "pointlights": "runtime/pointlights",
    "validity": "transport/validity",
    "stopping": "transport/stopping",
    "cache": "transport/radiance_cache",
    "emitters": "lights/emitters",
    "dome": "lights/dome",
    "lightsampler": "lights/sampler",
    "lighthits": "lights/hits",
}

# modules whose tests read EXR files but fork safely once OpenImageIO starts no thread pools
# (its own and OpenEXR's): a plain fork is several times faster than the fork server
SINGLE_THREADED_OIIO = ("emitters", "dome")

FORKSERVER = """process_isolation = forkserver
forkserver_warmup = import
preload_modules =
    numpy
    scipy.ndimage
    scipy.stats
    pxr.Usd
    pxr.Sdf
    pxr.UsdGeom
    pxr.UsdLux
    OpenImageIO
    embreex.rtcore_scene
    usdlightvol
    usdlightvol.runtime.evaluate
    usdlightvol.scene.scene
    usdlightvol.transport.integrator"""

SETUP_CFG = """[mutmut]
source_paths = usdlightvol
only_mutate = usdlightvol/{path}.py
pytest_add_cli_args_test_selection =
{tests}
pytest_add_cli_args = -p no:cacheprovider -q -x --tb=no
timeout_multiplier = 5.0
timeout_constant = 10.0
{isolation}

[tool:pytest]
testpaths = tests
markers = slow: accuracy tests against converged references
addopts = -m 'not slow'
"""


def run(module: str) -> dict:
    tests, patterns = MODULES[module]
    source = module.partition("-")[0]  # "lightsampler-new": a subset of lightsampler.py
    work = ROOT / "build" / "mutate" / module
    work.mkdir(parents=True, exist_ok=True)
    for name in ("usdlightvol", "tests"):
        link = work / name
        if not link.exists():
            link.symlink_to(ROOT / name)
    # modules whose tests read or write EXR files: OpenImageIO's thread pools hang in a plain fork()
    # of a process that has used them, so workers come from a fork server that never touches it
    # (validity's tests bake stages, so it needs one too: in a plain fork its bakes hang, and the
    # hangs end as "timeout", which is not a kill; so do sampling's dome / emitter / MIS tests, and
    # pointlights' tests read stages and run a thread pool)
    isolation = FORKSERVER if source in ("atlas", "evaluate", "validity", "sampling", "pointlights") else ""
    (work / "setup.cfg").write_text(
        SETUP_CFG.format(path=SOURCES[source], isolation=isolation, tests="\n".join("    " + t for t in tests))
    )
    mutmut = [sys.executable, "-m", "mutmut"]
    env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    if module in SINGLE_THREADED_OIIO:
        env["OPENIMAGEIO_OPTIONS"] = "threads=1,exr_threads=-1"
    subprocess.run(mutmut + ["run", "--max-children", "1"] + (patterns or []), cwd=work, env=env, check=True)
    out = subprocess.run(
        mutmut + ["results", "--all", "true"], cwd=work, env=env, check=True, capture_output=True, text=True
    ).stdout
    status: dict[str, str] = {}
    for line in out.splitlines():
        name, _, st = line.strip().rpartition(": ")
        if name.startswith(f"usdlightvol.{SOURCES[source].replace('/', '.')}."):
            if patterns and not any(fnmatch.fnmatch(name, p) for p in patterns):
                continue
            status[name] = st
    (work / "status.json").write_text(json.dumps(status, indent=1, sort_keys=True))
    counts: dict[str, int] = {}
    for st in status.values():
        counts[st] = counts.get(st, 0) + 1
    # a timeout is listed with the survivors: it is a kill only if the mutant really loops, which
    # has to be checked by hand (a worker that hangs, or a loaded machine, also times out)
    survivors = sorted(n for n, st in status.items() if st != "killed")
    print(
        f"mutate {module}: "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        + f"; killed {counts.get('killed', 0)} / {len(status)}"
    )
    for n in survivors:
        diff = subprocess.run(mutmut + ["show", n], cwd=work, env=env, capture_output=True, text=True).stdout
        change = [ln for ln in diff.splitlines() if ln[:1] in "-+" and ln[:3] not in ("---", "+++")]
        print(f"  {status[n]}: {n}")
        for ln in change:
            print(f"      {ln.strip()}")
    return status


def main(argv: list[str]) -> int:
    names = argv or list(MODULES)
    unknown = [n for n in names if n not in MODULES]
    if unknown:
        print(f"mutate: unknown module(s) {unknown}; choose from {list(MODULES)}", file=sys.stderr)
        return 2
    for n in names:
        run(n)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
