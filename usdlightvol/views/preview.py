"""Preview renders of a baked stage as a game runtime shows it, and a path-traced comparison.

A pixel that sees a diffuse surface of albedo a shows  a * (L0 + dot(L1, n)) + emission,
with L0, L1 from the authored bake (usdlightvol.evaluate: 0 outside every volume).  Visible
rect, disk and sphere lights show their radiance; rays that escape show the dome.  With
`reference=True` the same pixels are path traced (emission + a * E/pi, see
usdlightvol.views.render) so the bake's error can be seen and measured.

Images are linear RGB float arrays (H, W, 3) in nits.  PNGs are tone mapped: exposure in
stops, the ACES filmic fit of Narkowicz (2015), then the sRGB transfer function.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import OpenImageIO as oiio
from pxr import Usd

from usdlightvol import sh
from usdlightvol.errors import BakeError
from usdlightvol.runtime.evaluate import baked_volumes, evaluate, evaluate_sh
from usdlightvol.scene.scene import read_scene
from usdlightvol.sh import LUMA
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.stage import open_stage
from usdlightvol.views.render import (
    Camera,
    auto_camera,
    camera_from_prim,
    in_volumes,
    path_traced_radiance,
    primary_hits,
)

KEY = 0.18  # auto exposure maps the log-average luminance here
DIFF_RANGE = 0.5  # false colour saturates at +-50% of the mean


def _open(stage: Usd.Stage | str | os.PathLike) -> Usd.Stage:
    return stage if isinstance(stage, Usd.Stage) else open_stage(os.fspath(stage))


def render_preview(
    stage: Usd.Stage | str | os.PathLike,
    camera: Camera | str | None = None,
    size: tuple[int, int] = (320, 240),
    reference: bool = False,
    reference_samples: int = 256,
    seed: int = 0,
    time: Usd.TimeCode = Usd.TimeCode.Default(),
    threads: int | None = None,
    dering: bool = False,
) -> dict[str, Any]:
    """Render a baked stage as a runtime shades it.

    camera: a Camera, a UsdGeom.Camera prim path, or None for `render.auto_camera`.
    size: (W, H) pixels (a Camera object brings its own size).
    dering: scale L1 so that L0 + dot(L1, n) >= 0 (sh.dering) before shading, as runtimes that
    dering at pack time show it (default False: the raw values, exactly what evaluate gives).
    Returns {'image': (H, W, 3) linear nits, 'mask': (H, W) bool pixels that see a surface
    (not a light), 'in_volume': (H, W) bool those of them inside a light volume, 'camera'},
    and with reference=True also 'reference' (path traced, reference_samples paths and light
    samples per pixel), 'difference' (image - reference) and 'rms': the RMS of the difference
    over mask pixels and channels divided by the reference's mean there ('rms_in_volume': the
    same over in_volume pixels; surfaces outside every volume are black in the bake).
    'reference_noise' is the part of rms due to the reference's own Monte Carlo noise (its
    estimated standard error, same normalisation) and 'rms_denoised' = sqrt(rms^2 - noise^2),
    the bake's error alone."""
    st = _open(stage)
    if not baked_volumes(st):
        raise BakeError(
            f"{st.GetRootLayer().identifier}: no baked light volumes to preview (run `usdlightvol bake` first)"
        )
    # every light, including PointLightVolumeAPI ones the runtime adds itself (the reference needs them)
    scene = read_scene(st, time, skip_point_light_volumes=False)
    tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
    if camera is None:
        cam = auto_camera(scene, size, tracer)
    elif isinstance(camera, str):
        cam = camera_from_prim(st, camera, size, time)
    else:
        cam = camera
    hits = primary_hits(scene, tracer, cam)
    surf = hits.mask & ~hits.light_mask
    idx = np.nonzero(surf)[0]
    base = np.where(hits.light_mask[:, None], hits.light, hits.background)
    image = base.copy()
    if len(idx):
        if dering:
            L0, L1 = evaluate_sh(st, hits.points[idx])
            e = sh.evaluate(L0, sh.dering(L0, L1), hits.normals[idx])
        else:
            e = evaluate(st, hits.points[idx], hits.normals[idx])
        image[idx] = hits.albedo[idx] * e + hits.emission[idx]
    in_vol = np.zeros(len(surf), bool)
    if len(idx) and scene.volumes:
        in_vol[idx] = in_volumes(scene, hits.points[idx], margin=1e-9)
    out: dict[str, Any] = {
        "image": hits.image(image),
        "mask": hits.image(surf),
        "in_volume": hits.image(in_vol),
        "camera": cam,
    }
    if reference:
        ref = base.copy()
        var = np.zeros_like(ref)
        if len(idx):
            ref[idx], var[idx] = path_traced_radiance(
                scene,
                tracer,
                hits.points[idx],
                hits.normals[idx],
                reference_samples,
                seed,
                triangles=hits.triangles[idx],
                threads=threads,
                return_variance=True,
            )
        out["reference"] = hits.image(ref)
        out["difference"] = out["image"] - out["reference"]
        out["rms"] = relative_rms(out["image"], out["reference"], out["mask"])
        out["rms_in_volume"] = relative_rms(out["image"], out["reference"], out["in_volume"])
        mean = float(ref[surf].mean()) if surf.any() else 0.0
        noise = float(np.sqrt(var[surf].mean()) / mean) if mean > 0 else float("nan")
        out["reference_noise"] = noise
        out["rms_denoised"] = float(np.sqrt(max(out["rms"] ** 2 - noise**2, 0.0)))
        out["reference_samples"] = int(reference_samples)
    return out


def relative_rms(image: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> float:
    """RMS of image - reference over mask pixels (all channels) / mean of reference there."""
    m = np.asarray(mask, bool)
    if not m.any():
        return float("nan")
    ref = reference[m]
    mean = float(ref.mean())
    return float(np.sqrt(np.mean((image[m] - ref) ** 2)) / mean) if mean > 0 else float("inf")


# --------------------------------------------------------------------------------------------
# Tone mapping and PNG output


def auto_exposure(linear_rgb: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Exposure (stops) mapping the log-average luminance of the (masked) pixels to KEY."""
    y = np.asarray(linear_rgb, np.float64)[..., :3] @ LUMA
    if mask is not None:
        y = y[np.asarray(mask, bool)]
    y = y[np.isfinite(y) & (y > 0)]
    if not len(y):
        return 0.0
    return float(np.log2(KEY / np.exp(np.mean(np.log(y)))))


def filmic(linear_rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB (nits) x 2^exposure through the ACES fit -> linear values in [0, 1]."""
    x = np.maximum(np.nan_to_num(np.asarray(linear_rgb, np.float64), nan=0.0, posinf=1e30), 0.0) * 2.0**exposure
    return np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


def tonemap(linear_rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB (nits) -> display sRGB in [0, 1]: x 2^exposure, ACES fit, sRGB encode."""
    return srgb_encode(filmic(linear_rgb, exposure))


def srgb_encode(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def write_image8(path: str | os.PathLike, display_rgb: np.ndarray) -> None:
    """Write display-referred RGB in [0, 1] (H, W, 3) as an 8-bit image (format from the name)."""
    path = os.fspath(path)
    a = np.ascontiguousarray(np.round(np.clip(display_rgb, 0, 1) * 255).astype(np.uint8))
    h, w, c = a.shape
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, oiio.ImageSpec(w, h, c, oiio.UINT8)):
        raise BakeError(f"{path}: cannot write image: {oiio.geterror()}")
    try:
        if not out.write_image(a):
            raise BakeError(f"{path}: cannot write image: {out.geterror()}")
    finally:
        out.close()


def write_png(
    path: str | os.PathLike, linear_rgb: np.ndarray, exposure: float | None = None, mask: np.ndarray | None = None
) -> float:
    """Tone map a linear (H, W, 3) image and write it as an 8-bit sRGB PNG.
    exposure: stops (None: auto_exposure over mask).  Returns the exposure used."""
    ev = auto_exposure(linear_rgb, mask) if exposure is None else float(exposure)
    write_image8(path, tonemap(linear_rgb, ev))
    return ev


def false_colour(difference: np.ndarray, scale: float) -> np.ndarray:
    """Signed luminance difference / scale -> display RGB: blue (negative, the bake too dark),
    white (0), red (positive, too bright), saturating at +-DIFF_RANGE."""
    t = np.clip((np.asarray(difference)[..., :3] @ LUMA) / (scale * DIFF_RANGE), -1.0, 1.0)[..., None]
    white, red, blue = np.ones(3), np.array([0.85, 0.1, 0.1]), np.array([0.1, 0.25, 0.9])
    return np.where(t >= 0, white + t * (red - white), white - t * (blue - white))


def _label(img: np.ndarray, text: str) -> np.ndarray:
    """Draw text (white with a dark outline) into the top-left corner of a display image."""
    h, w, _ = img.shape
    buf = oiio.ImageBuf(np.ascontiguousarray(img.astype(np.float32)))
    size = max(9, min(16, h // 12))
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        oiio.ImageBufAlgo.render_text(buf, 4 + dx, 4 + size + dy, text, size, "", (0.0, 0.0, 0.0))
    oiio.ImageBufAlgo.render_text(buf, 4, 4 + size, text, size, "", (1.0, 1.0, 1.0))
    return np.asarray(buf.get_pixels(oiio.FLOAT)).reshape(h, w, -1)[..., :3]


def side_by_side(
    path: str | os.PathLike,
    image: np.ndarray,
    reference: np.ndarray,
    mask: np.ndarray | None = None,
    exposure: float | None = None,
    labels: bool = True,
) -> float:
    """Write baked | path traced | false-colour difference into one PNG (one exposure for both
    renders: auto from the reference over mask).  The difference panel shows the luminance
    error relative to the reference's mean luminance over mask, blue -50% .. white 0 .. red
    +50% (pixels outside mask are grey).  Returns the exposure used (stops)."""
    m = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    ev = auto_exposure(reference, m) if exposure is None else float(exposure)
    mean = float((reference[m] @ LUMA).mean()) if m.any() else 1.0
    diff = false_colour(image - reference, max(mean, 1e-30))
    diff[~m] = 0.35
    panels = [tonemap(image, ev), tonemap(reference, ev), diff]
    if labels:
        rms = relative_rms(image, reference, m)
        names = ["baked (runtime)", "path traced", f"difference, rms {100 * rms:.1f}%"]
        panels = [_label(p, n) for p, n in zip(panels, names)]
    h = image.shape[0]
    gap = np.full((h, 2, 3), 0.1)
    write_image8(path, np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1))
    return ev
