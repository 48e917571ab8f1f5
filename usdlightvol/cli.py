"""Command line: `usdlightvol bake STAGE [-o OUT]`, `pack`, `export-runtime`, `preview`, `slices`, `info`."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys

from usdlightvol.errors import BakeBusy, BakeCancelled, BakeError

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERNAL, EXIT_BUSY = 0, 1, 2, 70, 75
EXIT_SIGINT, EXIT_SIGTERM = 128 + signal.SIGINT, 128 + signal.SIGTERM

EXIT_CODES = f"""\
exit codes:
  {EXIT_OK}    success
  {EXIT_ERROR}    bad input or a failed bake (one line on stderr naming the file, prim or option)
  {EXIT_USAGE}    bad command-line arguments (a wrong type or a value out of range)
  {EXIT_INTERNAL}   internal error (a bug: please report it; USDLIGHTVOL_DEBUG=1 shows the traceback)
  {EXIT_BUSY}   another bake is writing the same output (advisory lock); retry when it is done
  {EXIT_SIGINT}  interrupted (Ctrl-C, SIGINT)
  {EXIT_SIGTERM}  terminated (SIGTERM)
With --json, an error is printed on stdout as {{"error": message, "exit_code": code}}.
"""

DESCRIPTION = """\
Bake L1 spherical-harmonic light volumes for every prim with LightVolumeAPI in a USD stage.

Each volume is the unit cube [-0.5, 0.5]^3 of its prim's local space.  For every voxel the
baker path-traces the stage's UsdLux lights and emissive meshes (unbounded diffuse bounces)
and stores L0 and L1 such that  E(n)/pi ~= L0 + dot(L1, n)  for a surface normal n.

Results: one .vdb per volume (grids L0, L1r, L1g, L1b, validity, stderr), one packed
half-float .exr atlas for the stage, and attributes on each volume prim
(lightVolume:worldToLocal, lightVolume:atlas:uvwMin/uvwScale, asset paths,
lightVolume:stats:*, including the estimated error).  Lights with PointLightVolumeAPI are not
baked: their packed run-time data is authored on them (pointLightVolume:packed:*).
"""

EPILOG = """\
examples:
  usdlightvol bake shot.usda                     author results into shot.usda (atomically), each voxel
                                                 sampled until its estimated error is ~1%
  usdlightvol bake shot.usda -o shot_light.usda  new layer that sublayers shot.usda
  usdlightvol bake shot.usda --samples 512       a fixed 512 samples per voxel
  usdlightvol bake shot.usda --target-error 0.03 sample each voxel until ~3% error
  usdlightvol bake shot.usda --time-budget 60    best result in one minute of tracing
  usdlightvol bake shot.usda --json > stats.json

quality: noise falls as 1/sqrt(samples); the summary's rays/s tells the machine's speed.
samples: the sampler splits them into 8 independent replicates, so N above 8 that is not a
  multiple of 8 is rounded up (the bake says so in a warning and in --json "samples").
A failed, interrupted or terminated bake leaves the input layer untouched and no partial
files; the bake never moves, renames or deletes anything but its own outputs.
"""


class _UsageError(Exception):
    """A bad command line (argparse's error), reported in one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{self.prog}: {message}")


class _Terminated(KeyboardInterrupt):
    """SIGTERM, unwound exactly like Ctrl-C."""


def _integer(lo: int, hi: int | None = None):
    """An argparse type: a whole number in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            bound = f"at least {lo}" if hi is None else f"between {lo} and {hi}"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {value}")
        return value

    return parse


def _number(lo: float | None = None, exclusive: bool = True):
    """An argparse type: a finite number, > lo (or >= lo when not exclusive)."""

    def parse(text: str) -> float:
        try:
            value = float(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if lo is not None and (value <= lo if exclusive else value < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if exclusive else '>='} {lo:g}, got {value:g}")
        return value

    return parse


_positive = _integer(1)


def _parser() -> argparse.ArgumentParser:
    from usdlightvol import options
    from usdlightvol.options import MAX_SAMPLES_PER_ROUND
    from usdlightvol.version import VERSION

    p = _Parser(
        prog="usdlightvol",
        description="Light-volume baker for OpenUSD: bakes L1 SH "
        "light volumes (E(n)/pi ~= L0 + dot(L1, n)) into OpenVDB files and one EXR atlas.",
        epilog="start with: usdlightvol bake --help\n\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"usdlightvol {VERSION}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser(
        "bake",
        help="bake the light volumes of a stage",
        description=DESCRIPTION,
        epilog=EPILOG + "\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    b.add_argument("stage", help="input stage (.usda, .usdc, .usd)")
    b.add_argument(
        "-o",
        "--output",
        metavar="OUT.usda",
        help="write a new layer (.usda, .usdc or .usd; not a folder) that sublayers STAGE and "
        "holds only the bake's opinions (default: author into STAGE's root layer)",
    )
    options.cli_arguments(b, _integer, _number)  # every option of the table, declared once
    b.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no warnings")

    pv = sub.add_parser(
        "preview",
        help="render a baked stage as a game runtime shades it (PNG)",
        description="Render a baked stage from a camera with Embree primary rays, shaded as a "
        "runtime would: albedo x (L0 + dot(L1, n)) + emission, tone-mapped.  "
        "--reference also path-traces the same view and writes baked | path "
        "traced | false-colour difference side by side, printing the RMS difference.",
        epilog="example: usdlightvol preview shot_lit.usda -o shot.png --size 640x480 --reference",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pv.add_argument("stage", help="a baked stage (the layer `bake` wrote)")
    pv.add_argument("-o", "--output", required=True, metavar="PNG")
    pv.add_argument("--camera", metavar="PRIM", help="a UsdGeom.Camera prim (default: frame the volumes)")
    pv.add_argument("--size", default="480x360", metavar="WxH", help="image size (default 480x360)")
    pv.add_argument("--reference", action="store_true", help="also path-trace the view and compare")
    pv.add_argument(
        "--reference-samples",
        type=_integer(1, 1 << 16),
        default=256,
        metavar="N",
        help="paths per pixel for --reference (default 256)",
    )
    pv.add_argument("--exposure", type=_number(), default=None, metavar="EV", help="stops (default: automatic)")
    pv.add_argument("--json", action="store_true", help="print what was written as JSON")

    sl = sub.add_parser(
        "slices",
        help="PNG slices of the baked L0, L1 direction and validity of volumes",
        description="Write mosaics of slices through baked volumes: L0 (tone-mapped), the "
        "direction of L1 (RGB = 0.5 + 0.5 dir) and validity (magenta = inside "
        "geometry).",
    )
    sl.add_argument("stage", help="a baked stage")
    sl.add_argument("volumes", nargs="*", metavar="VOLUME_PRIM", help="volume prims (default: every baked one)")
    sl.add_argument(
        "-o",
        "--output",
        default=".",
        metavar="DIR_OR_PREFIX",
        help="folder (files named by volume) or file prefix (with several volumes: PREFIX.<volume>.L0.png, ...)",
    )
    sl.add_argument("--axis", choices=["x", "y", "z"], default="y", help="slices perpendicular to (default y)")
    sl.add_argument("--count", type=_integer(1, 4096), default=None, help="number of slices (default: all, at most 16)")
    sl.add_argument("--scale", type=_integer(1, 256), default=None, metavar="PX", help="pixels per voxel")

    pk = sub.add_parser(
        "pack",
        help="re-pack the atlas from the VDB files (colour correction, dering)",
        description="Re-build a baked stage's atlas from its .vdb files without re-baking, applying "
        "each volume's pack-time inputs (lightVolume:exposure, :shadows, :highlights, "
        ":dering), and author the atlas attributes into STAGE's root layer "
        "(atomically).  Prints the atlas size and fill ratio (island texels / atlas "
        "texels).",
        epilog="example: usdlightvol pack shot_lit.usda --json\n\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pk.add_argument("stage", help="the baked layer (the one `bake` wrote)")
    dg = pk.add_mutually_exclusive_group()
    dg.add_argument(
        "--dering",
        dest="dering",
        action="store_true",
        default=None,
        help="dering volumes whose lightVolume:dering is not authored (default: as before)",
    )
    dg.add_argument(
        "--no-dering",
        dest="dering",
        action="store_false",
        help="do not dering volumes whose lightVolume:dering is not authored",
    )
    pk.add_argument("--json", action="store_true", help="print the result as JSON")

    ex = sub.add_parser(
        "export-runtime",
        help="write the runtime data (JSON, no USD needed) for an engine",
        description="Write what a game engine needs to shade with the baked volumes, without USD: "
        "the atlas file and size, per volume (in shader order) the inverse world "
        "matrix, UVW min and scale per texture, colour x intensity, weight, additive "
        "flag, blend width and L1 rotation, and the point-light records.  Its JSON "
        "Schema is usdlightvol/runtime.schema.json; the GLSL / HLSL includes are in "
        "usdlightvol/runtime/shaders.",
        epilog="example: usdlightvol export-runtime shot_lit.usda -o runtime.json\n\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ex.add_argument("stage", help="a baked stage")
    ex.add_argument("-o", "--output", required=True, metavar="OUT.json")
    ex.add_argument(
        "--time",
        type=_number(),
        default=None,
        metavar="T",
        help="time code of the volumes' transforms and inputs (default: default time)",
    )
    ex.add_argument("--json", action="store_true", help="print a summary as JSON")

    inf = sub.add_parser(
        "info",
        help="list volumes, lights, memory and an estimated bake time",
        description="Describe a stage's light volumes (resolution, voxels, memory in the VDB "
        "and in the atlas, bake status and estimated error), its lights and "
        "geometry, and estimate the bake time from a one-second test bake.",
    )
    inf.add_argument("stage")
    inf.add_argument(
        "--samples", type=_integer(1, MAX_SAMPLES_PER_ROUND), default=None, help="samples per voxel for the estimate"
    )
    inf.add_argument("--no-measure", action="store_true", help="no test bake: assume a typical speed")
    inf.add_argument("--json", action="store_true", help="print as JSON")
    return p


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 1 or h < 1 or w * h > 64_000_000:
            raise ValueError
        return w, h
    except ValueError:
        raise BakeError(f"--size must be WxH with positive integers, got {text!r}") from None


def _cmd_preview(args) -> int:
    from usdlightvol.usd.stage import open_stage
    from usdlightvol.usd.writeback import AtomicFiles, output_path, stage_files
    from usdlightvol.views import preview

    stage = open_stage(args.stage)
    final = output_path(args.output, "preview", stage_files(stage))
    r = preview.render_preview(
        stage,
        camera=args.camera,
        size=_size(args.size),
        reference=args.reference,
        reference_samples=args.reference_samples,
    )
    with AtomicFiles() as files:
        if args.reference:
            preview.side_by_side(files.reserve(final), r["image"], r["reference"], r["mask"], args.exposure)
        else:
            preview.write_png(files.reserve(final), r["image"], args.exposure, r["mask"])
    out = {"output": args.output}
    if args.reference:
        out.update({k: float(r[k]) for k in ("rms", "rms_in_volume", "reference_noise", "rms_denoised") if k in r})
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"wrote {args.output}")
        if args.reference:
            print(
                f"RMS difference from the path-traced reference: {100 * out['rms']:.1f}% of its mean "
                f"({100 * out.get('reference_noise', 0):.1f}% of it is the reference's own noise)"
            )
    return 0


def _cmd_slices(args) -> int:
    from usdlightvol.runtime.evaluate import baked_volumes
    from usdlightvol.usd.stage import open_stage
    from usdlightvol.usd.volumes import slug
    from usdlightvol.views import slices

    stage = open_stage(args.stage)
    prims = args.volumes or [str(p.GetPath()) for p in baked_volumes(stage)]
    if not prims:
        raise BakeError(f"{args.stage}: no baked light volumes (run `usdlightvol bake` first)")
    # a prefix with several volumes gets each volume's name after it (one set of files each)
    several = len(prims) > 1 and not os.path.isdir(args.output)
    for prim in prims:
        if not stage.GetPrimAtPath(prim):
            raise BakeError(f"{args.stage}: no prim {prim}")
        out = f"{args.output}.{slug(prim)}" if several else args.output
        for path in slices.write_slices(stage, prim, out, args.axis, args.count, pixels_per_voxel=args.scale):
            print(path)
    return 0


def _cmd_info(args) -> int:
    from usdlightvol.views import report

    info = report.stage_info(args.stage, args.samples, measure=not args.no_measure)
    print(json.dumps(info, indent=2) if args.json else report.format_info(info))
    return 0


def _cmd_pack(args) -> int:
    from usdlightvol.pipeline import repack

    r = repack.pack(args.stage, dering=args.dering)
    if args.json:
        print(json.dumps(r.__dict__, indent=2))
    else:
        print(f"atlas   {r.atlas_file}  {'x'.join(map(str, r.atlas_size))}  fill ratio {100 * r.fill_ratio:.1f}%")
        for v in r.volumes:
            print(f"  {v['path']}  {'x'.join(map(str, v['resolution']))}  dering {v['dering']}")
        print(f"layer   {r.layer}")
    return EXIT_OK


def _cmd_export(args) -> int:
    from usdlightvol.runtime import export as runtime

    if not args.output.lower().endswith(".json"):
        raise BakeError(f"{args.output}: the runtime export must be named .json")
    data = runtime.export(args.stage, args.output, args.time)
    summary = {
        "output": os.path.abspath(args.output),
        "atlas": data["atlas"]["file"],
        "volumes": len(data["volumes"]),
        "pointLights": len(data["pointLights"]),
    }
    print(
        json.dumps(summary, indent=2)
        if args.json
        else f"wrote {summary['output']}: {summary['volumes']} volumes, {summary['pointLights']} point lights, "
        f"atlas {summary['atlas']}"
    )
    return EXIT_OK


def _summary_table(result) -> str:
    from usdlightvol.views.report import text_table

    rows = [
        (
            "volume",
            "resolution",
            "voxels",
            "samples",
            "rays",
            "seconds",
            "invalid",
            "est. error L0/L1",
            "mean L0 (rgb)",
            "why",
        )
    ]
    for v in result.volumes:
        rows.append(
            (
                v.path,
                "x".join(map(str, v.resolution)),
                f"{v.voxels}",
                f"{v.samples:.0f}",
                f"{v.rays:.3g}",
                f"{v.seconds:.2f}" if v.baked else "kept",
                str(v.invalid),
                f"{100 * v.error_L0:.2f}% / {100 * v.error_L1:.2f}%" if v.baked else "-",
                " ".join(f"{c:.4g}" for c in v.mean_L0),
                v.reason,
            )
        )
    lines = text_table(rows)
    lines.append("")
    kept = sum(1 for v in result.volumes if not v.baked)
    lines.append(
        f"volumes {len(result.volumes)} ({len(result.volumes) - kept} baked, {kept} kept)   voxels {result.voxels}   rays {result.rays:.4g}   "
        f"wall {result.seconds:.2f} s   rays/s {result.rays_per_second / 1e6:.2f} M"
    )
    lines.append(f"layer   {result.layer}")
    lines.append(f"atlas   {result.atlas_file}  (fill ratio {100 * result.atlas_fill:.1f}%)")
    return "\n".join(lines)


def _as_json(result) -> str:
    return json.dumps(
        {
            "layer": result.layer,
            "atlas": result.atlas_file,
            "seconds": result.seconds,
            "trace_seconds": result.trace_seconds,
            "rays": result.rays,
            "rays_per_second": result.rays_per_second,
            "voxels": result.voxels,
            "lights": result.lights,
            "triangles": result.triangles,
            "samples": result.samples,
            "atlas_fill": result.atlas_fill,
            "warnings": result.warnings,
            "approximations": result.approximations,
            "cache": None if result.cache is None else dict(result.cache.__dict__),
            "options": {k: v for k, v in result.options.items() if k != "scheduler"},
            "volumes": [v.__dict__ for v in result.volumes],
        },
        indent=2,
    )


def _cmd_bake(args) -> int:
    from usdlightvol import options
    from usdlightvol.pipeline import bake as bake_mod

    bar = None

    def progress(fraction: float, status: str) -> None:
        nonlocal bar
        if args.quiet or fraction <= 0.0:
            return
        if bar is None:  # created on first progress: errors come first
            from tqdm import tqdm

            bar = tqdm(
                total=1000,
                file=sys.stderr,
                dynamic_ncols=True,
                leave=False,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]",
            )
        bar.set_description_str(status, refresh=False)
        bar.n = int(round(1000 * fraction))
        bar.refresh()

    opts = options.from_cli(args)
    try:
        result = bake_mod.bake(args.stage, output=args.output, options=opts, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    print(_as_json(result) if args.json else _summary_table(result))
    return EXIT_OK


def _log_warnings(quiet: bool) -> None:
    """The package's warnings on stderr as 'usdlightvol: warning: ...' (errors alone with -q);
    other libraries' log lines (Dask's) are not dressed as ours: they keep their own handlers."""
    log = logging.getLogger("usdlightvol")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("usdlightvol: warning: %(message)s"))
    handler.setLevel(logging.ERROR if quiet else logging.WARNING)  # -q: the records are still logged
    log.addHandler(handler)
    log.setLevel(logging.WARNING)


def _on_sigterm(signum, frame):
    raise _Terminated()


def _fail(json_mode: bool, code: int, message: str, kind: str = "error") -> int:
    """One line on stderr; with --json also {"error", "exit_code"} on stdout."""
    print(f"usdlightvol: {kind}: {message}" if kind else f"usdlightvol: {message}", file=sys.stderr)
    if json_mode:
        print(json.dumps({"error": message, "kind": kind or "interrupted", "exit_code": code}))
    return code


def main(argv: list[str] | None = None) -> int:
    """The `usdlightvol` command: returns the exit code (see EXIT_CODES); SIGTERM unwinds like Ctrl-C."""
    argv = list(sys.argv[1:] if argv is None else argv)
    json_mode = "--json" in argv
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    log = logging.getLogger("usdlightvol")
    saved = log.level, list(log.handlers)
    try:
        return _main(argv, json_mode)
    except KeyboardInterrupt as e:  # before a command runs (building the parser, its imports)
        return _interrupted(json_mode, e)
    finally:
        log.setLevel(saved[0])  # main() called from Python leaves logging as it was
        log.handlers[:] = saved[1]
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _interrupt_behind(e: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM behind an error, if any: a signal handler that raises while a
    compiled kernel runs surfaces as a SystemError caused by it (numba's dispatcher)."""
    seen: set[int] = set()
    cur: BaseException | None = e
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None


def _check_path_names(args: argparse.Namespace) -> None:
    """Every file argument a name USD and the file system take (usd.stage.check_path_name)."""
    from usdlightvol.usd.stage import check_path_name

    for name, what in (("stage", "stage"), ("output", "output")):
        value = getattr(args, name, None)
        if isinstance(value, str):
            check_path_name(value, what)


def _interrupted(json_mode: bool, e: KeyboardInterrupt) -> int:
    if isinstance(e, _Terminated):
        return _fail(
            json_mode, EXIT_SIGTERM, "terminated (SIGTERM); the input is untouched and no partial files were left", ""
        )
    return _fail(json_mode, EXIT_SIGINT, "interrupted; the input is untouched and no partial files were left", "")


# what each command imports before it runs: loaded while Ctrl-C still exits at once (an import
# interrupted half way, numpy's or numba's, fails as an ImportError or hangs, and nothing is
# written yet); then Python's handler comes back and Ctrl-C unwinds through the command
_COMMAND_MODULES = {
    "bake": "usdlightvol.pipeline.bake",
    "preview": "usdlightvol.views.preview",
    "slices": "usdlightvol.views.slices",
    "info": "usdlightvol.views.report",
    "pack": "usdlightvol.pipeline.repack",
    "export-runtime": "usdlightvol.runtime.export",
}


def _started(command: str) -> None:
    """End the command's start (usdlightvol/__init__.py's SIGINT handler) once its modules are in."""
    start = signal.getsignal(signal.SIGINT)
    if not (_main_thread() and getattr(start, "__module__", None) == "usdlightvol"):
        return  # not the console script starting (cli.main called from Python, tests)
    import importlib

    if command in _COMMAND_MODULES:
        importlib.import_module(_COMMAND_MODULES[command])
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _main(argv: list[str], json_mode: bool) -> int:
    try:
        args = _parser().parse_args(argv)
    except _UsageError as e:
        _fail(json_mode, EXIT_USAGE, f"{e} (see usdlightvol --help)")
        return EXIT_USAGE
    except _Terminated:
        return _fail(json_mode, EXIT_SIGTERM, "terminated (SIGTERM)", "")
    _log_warnings(quiet=getattr(args, "quiet", False))
    try:
        _started(args.command)
        _check_path_names(args)
        if args.command == "bake":
            return _cmd_bake(args)
        if args.command == "preview":
            return _cmd_preview(args)
        if args.command == "slices":
            return _cmd_slices(args)
        if args.command == "info":
            return _cmd_info(args)
        if args.command == "pack":
            return _cmd_pack(args)
        if args.command == "export-runtime":
            return _cmd_export(args)
    except KeyboardInterrupt as e:
        return _interrupted(json_mode, e)
    except BakeBusy as e:
        return _fail(json_mode, EXIT_BUSY, str(e))
    except BakeCancelled as e:
        return _fail(json_mode, EXIT_SIGINT, str(e), "")
    except BakeError as e:
        return _fail(json_mode, EXIT_ERROR, str(e))
    except MemoryError:
        return _fail(json_mode, EXIT_ERROR, "out of memory; lower the resolution or --samples")
    except OSError as e:
        return _fail(json_mode, EXIT_ERROR, f"{e.filename or ''}: {e.strerror}")
    except Exception as e:  # never a traceback for users; USDLIGHTVOL_DEBUG=1 shows it
        stop = _interrupt_behind(e)
        if stop is not None:
            return _interrupted(json_mode, stop)
        if os.environ.get("USDLIGHTVOL_DEBUG"):
            raise
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        return _fail(
            json_mode, EXIT_INTERNAL, f"{type(e).__name__}: {msg} (USDLIGHTVOL_DEBUG=1 for details)", "internal error"
        )
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
