"""Debug figures of a rigging run (PNG via PIL): what each stage saw, for a person to read.

- ``depth.png``: source and target depth images side by side.
- ``step_NN_<descriptor>.png``: per descriptor step, the filtered images with watershed regions and
  seeds; matched seeds in red, the others in yellow (the paper's figures 2 and 3).
- ``landmarks.png``: the landmark pairs on both depth images, numbered.
- ``warped.png``: the target warped into the source frame over the source (figure 8).
- ``weights_<fp>.png``: a heatmap of each FP's weight on the target (frontal view).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from rigging.depth import render_depth
from rigging.rig import FP_NAMES, Rig


def _gray(img: np.ndarray) -> np.ndarray:
    m = np.isfinite(img)
    out = np.zeros(img.shape)
    if m.any():
        lo, hi = np.nanpercentile(img[m], [1, 99])
        out[m] = np.clip((img[m] - lo) / (hi - lo + 1e-12), 0, 1)
    return (out * 255).astype(np.uint8)


def _regions_rgb(gray: np.ndarray, labels: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(1)
    pal = rng.integers(60, 255, size=(labels.max() + 2, 3))
    pal[0] = 0
    col = pal[labels]
    g = gray[..., None].astype(np.float64)
    out = 0.55 * g + 0.45 * col
    edge = np.zeros(labels.shape, bool)
    edge[:-1] |= labels[:-1] != labels[1:]
    edge[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    out[edge] = 255
    return out.astype(np.uint8)


def _dots(im: Image.Image, pts: np.ndarray, color, r: int = 3, labels=None, offset=(0, 0)) -> None:
    d = ImageDraw.Draw(im)
    for k, (i, j) in enumerate(pts):
        x, y = j + offset[0], i + offset[1]
        d.ellipse([x - r, y - r, x + r, y + r], outline=color, width=2)
        if labels is not None:
            d.text((x + r + 1, y - r - 1), str(labels[k]), fill=color)


def write_debug_figures(directory, ref: Rig, debug: dict, out_rig: Rig) -> list[Path]:
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    rc = debug["ref_cache"]
    sdep, tdep = rc.depth, debug["tdepth"]
    written = []

    def save(im: Image.Image, name: str) -> None:
        p = d / name
        im.save(p)
        written.append(p)

    save(Image.fromarray(np.hstack([_gray(sdep.depth), _gray(tdep.depth)])), "depth.png")
    lm = debug["landmarks"]
    for k, rec in enumerate(lm.steps):
        a = _regions_rgb(_gray(rec.src_image), rec.src_seg.labels)
        b = _regions_rgb(_gray(rec.tar_image), rec.tar_seg.labels)
        im = Image.fromarray(np.hstack([a, b]))
        w = a.shape[1]
        matched_s = np.zeros(len(rec.src_seg.seeds), bool)
        matched_s[rec.src_idx] = True
        matched_t = np.zeros(len(rec.tar_seg.seeds), bool)
        matched_t[rec.tar_idx] = True
        _dots(im, rec.src_seg.seeds[~matched_s], (255, 230, 0))
        _dots(im, rec.tar_seg.seeds[~matched_t], (255, 230, 0), offset=(w, 0))
        _dots(im, rec.src_seg.seeds[matched_s], (255, 0, 0))
        _dots(im, rec.tar_seg.seeds[matched_t], (255, 0, 0), offset=(w, 0))
        ImageDraw.Draw(im).text((4, 4), f"{rec.step.name} r={rec.step.radius} seeds={rec.step.seeds} added={rec.added}",
                                fill=(255, 255, 255))
        save(im, f"step_{k:02d}_{rec.step.name}.png")
    im = Image.fromarray(np.hstack([_gray(sdep.depth), _gray(tdep.depth)])).convert("RGB")
    ids = list(range(len(lm.src_px)))
    _dots(im, lm.src_px, (255, 0, 0), labels=ids)
    _dots(im, lm.tar_px, (255, 0, 0), labels=ids, offset=(sdep.shape[1], 0))
    save(im, "landmarks.png")
    # Figure 8: the warped target (wireframe-ish: its vertices) over the source depth.
    im = Image.fromarray(_gray(sdep.depth)).convert("RGB")
    inside = debug["inside"]
    px = sdep.xy_to_pixels(debug["warped"][inside][:, :2])
    arr = np.asarray(im).copy()
    ii = np.clip(np.rint(px[:, 0]).astype(int), 0, arr.shape[0] - 1)
    jj = np.clip(np.rint(px[:, 1]).astype(int), 0, arr.shape[1] - 1)
    arr[ii, jj] = (0, 160, 255)
    im = Image.fromarray(arr)
    _dots(im, sdep.xy_to_pixels(ref.fp_positions[:, :2]), (255, 0, 0), r=2)
    save(im, "warped.png")
    # Weight heatmaps on the target, frontal view in the common frame.
    v = debug["target_ref_frame"]
    fs = debug["skin_faces"]
    img = render_depth(v, fs, rc.bounds, sdep.shape)
    tri = img.tri_id
    ok = tri >= 0
    dense = out_rig.dense_weights()
    base = _gray(img.depth).astype(np.float64)
    for k, name in enumerate(FP_NAMES):
        wv = dense[:, k + 1]
        wpix = np.zeros(tri.shape)
        wpix[ok] = wv[fs[tri[ok]]].mean(1)
        rgb = np.stack([base * 0.5 + 255 * wpix * 0.5, base * 0.5, base * 0.5 + 255 * (1 - wpix) * 0.2 * ok], -1)
        im = Image.fromarray(np.clip(rgb, 0, 255).astype(np.uint8))
        _dots(im, img.xy_to_pixels(debug["fp_ref_frame"][k:k + 1, :2]), (255, 255, 0), r=3)
        save(im, f"weights_{name}.png")
    return written
