"""Bake the bundled samples and write the README's pictures into docs/.

    .venv/bin/python bench/make_pictures.py                  # 512 samples, 320x240, 128 spp reference
    .venv/bin/python bench/make_pictures.py --samples 128 --reference-samples 32   # quick look

Writes docs/cornell_preview.png (the bake as a runtime shades it), docs/cornell_compare.png
(baked | path traced | false-colour difference), docs/courtyard_preview.png and slice mosaics
docs/<sample>_slices.{L0,L1dir,validity}.png; prints the measured differences.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import usdlightvol
from usdlightvol.views import (
    preview,
    slices,
)

ROOT = Path(__file__).resolve().parents[1]

SAMPLES = {
    "cornell": ROOT / "samples" / "cornell" / "cornell.usda",
    "courtyard": ROOT / "samples" / "courtyard" / "courtyard.usda",
}
VOLUMES = {"cornell": "/Cornell/LightVolume", "courtyard": "/Courtyard/LightVolume"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=512, help="bake samples per voxel (default 512)")
    p.add_argument("--reference-samples", type=int, default=128, help="path-traced samples per pixel (default 128)")
    p.add_argument("--size", default="320x240", help="image size WxH (default 320x240)")
    p.add_argument("--out", default=str(ROOT / "docs"), help="output folder (default docs/)")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="usdlightvol-pictures-"))
    try:
        for name, src in SAMPLES.items():
            t0 = time.perf_counter()
            baked = tmp / f"{name}.baked.usda"
            result = usdlightvol.bake(str(src), output=str(baked), samples=args.samples)
            print(f"{name}: baked {result.voxels} voxels at {args.samples} samples in {result.seconds:.1f} s")
            reference = name == "cornell"
            r = preview.render_preview(
                str(baked), size=(w, h), reference=reference, reference_samples=args.reference_samples
            )
            cam = r["camera"]
            print(f"{name}: camera at {cam.position.round(2).tolist()} looking {cam.forward.round(3).tolist()}")
            ev = preview.write_png(
                out / f"{name}_preview.png",
                r["image"],
                exposure=preview.auto_exposure(r["reference"], r["mask"]) if reference else None,
                mask=r["mask"],
            )
            if reference:
                preview.side_by_side(out / f"{name}_compare.png", r["image"], r["reference"], r["mask"], exposure=ev)
                print(
                    f"{name}: preview vs path traced ({args.reference_samples} spp): relative RMS {r['rms']:.3f} "
                    f"(reference noise {r['reference_noise']:.3f}, bake error alone ~{r['rms_denoised']:.3f})"
                )
            vol = VOLUMES[name]
            count, ppv = (8, 6) if name == "cornell" else (6, 3)
            pngs = slices.write_slices(
                str(baked), vol, out / f"{name}_slices", axis="y", count=count, pixels_per_voxel=ppv
            )
            print(f"{name}: wrote {', '.join(Path(q).name for q in pngs)} in {time.perf_counter() - t0:.1f} s total")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
