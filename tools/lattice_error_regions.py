#!/usr/bin/env python3
"""Where a lattice benchmark's error lies: silhouettes, texture edges, flat interior, background.

Reads the renders that `physsplat bench lattice ... --save-images RENDERS` writes
(RENDERS/<object>/<op>/<row>/<view>.png) and the dataset's ground truth (straight-alpha RGBA
PNGs, composited on black as the benchmark composites them), and prints per operator and row:

- the mean PSNR over the views (as the benchmark computes it, from the 8-bit renders);
- the MSE (x 1e5, over all pixels and channels) split by region: `silhouette` (ground-truth
  alpha strictly between 0.01 and 0.99, grown by one pixel), `texture edges` (opaque pixels
  where the ground truth's luminance gradient exceeds 0.05, grown by one pixel), `flat`
  (the other opaque pixels) and `background`;
- `bias`: the mean signed luminance error (render - truth) on the fractional-alpha pixels,
  positive when the render's silhouette reaches further out than the ground truth's;
- `shift`: the rms local misregistration in pixels, a least-squares optical-flow fit of the
  render to the truth in 25x25 blocks with enough gradient.

Usage: tools/lattice_error_regions.py DATASET RENDERS [--object NAME] [--rows ours,...]
Needs numpy and Pillow.
"""

import argparse
import json
import os
import sys

import numpy as np
from PIL import Image

BLOCK = 25


def load_rgb(path):
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float64) / 255.0


def load_truth(path):
    rgba = np.asarray(Image.open(path).convert("RGBA"), dtype=np.float64) / 255.0
    return rgba[..., :3] * rgba[..., 3:], rgba[..., 3]


def grow(mask, r=1):
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def local_shifts(render, truth):
    """Least-squares shifts d with render(x) ~ truth(x - d), per block with enough gradient."""
    gy, gx = np.gradient(truth)
    h, w = truth.shape
    shifts = []
    for y in range(0, h, BLOCK):
        for x in range(0, w, BLOCK):
            sl = (slice(y, y + BLOCK), slice(x, x + BLOCK))
            a = np.stack([-gx[sl].ravel(), -gy[sl].ravel()], 1)
            m = a.T @ a
            if np.linalg.eigvalsh(m)[0] < 0.5:
                continue
            shifts.append(np.linalg.solve(m, a.T @ (render[sl] - truth[sl]).ravel()))
    return shifts


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset")
    p.add_argument("renders")
    p.add_argument("--object", help="object name (default: the dataset folder's name)")
    p.add_argument("--rows", default="ours", help="rows to analyse on the deformations")
    a = p.parse_args()
    obj = a.object or os.path.basename(os.path.normpath(a.dataset))
    base = os.path.join(a.renders, obj)
    if not os.path.isdir(base):
        sys.exit(f"{base} does not exist: run bench lattice with --save-images {a.renders}")
    ops = sorted(os.listdir(base), key=lambda op: (op != "rest", op))
    regions = ["silhouette", "texture edges", "flat", "background"]
    for op in ops:
        transforms = os.path.join(a.dataset, f"transforms_test_{op}.json")
        with open(transforms) as f:
            frames = json.load(f)["frames"]
        names = [os.path.basename(fr["file_path"]) for fr in frames]
        rows = ["ours"] if op == "rest" else a.rows.split(",")
        for row in rows:
            folder = os.path.join(base, op, row)
            if not os.path.isdir(folder):
                continue
            sums = dict.fromkeys(regions, 0.0)
            pixels, psnrs, shifts = 0, [], []
            bias_sum, bias_n = 0.0, 0
            for name in names:
                path = os.path.join(folder, f"{name}.png")
                if not os.path.exists(path):
                    continue
                render = load_rgb(path)
                truth, alpha = load_truth(os.path.join(a.dataset, f"test_{op}", f"{name}.png"))
                err = ((render - truth) ** 2).sum(-1)
                silhouette = grow((alpha > 0.01) & (alpha < 0.99))
                opaque = (alpha >= 0.99) & ~silhouette
                gy, gx = np.gradient(truth.mean(-1))
                edges = grow(np.hypot(gx, gy) > 0.05) & opaque
                masks = {
                    "silhouette": silhouette,
                    "texture edges": edges,
                    "flat": opaque & ~edges,
                    "background": (alpha <= 0.01) & ~silhouette,
                }
                for k, m in masks.items():
                    sums[k] += err[m].sum()
                pixels += err.size
                psnrs.append(10 * np.log10(3 / max(err.mean(), 1e-20)))
                frac = (alpha > 0.0) & (alpha < 1.0)
                diff = render.mean(-1) - truth.mean(-1)
                bias_sum += diff[frac].sum()
                bias_n += frac.sum()
                shifts += local_shifts(render.mean(-1), truth.mean(-1))
            if pixels == 0:
                continue
            mse = {k: v / pixels / 3 * 1e5 for k, v in sums.items()}
            shift = np.sqrt(np.mean(np.sum(np.square(shifts), 1))) if shifts else float("nan")
            parts = "  ".join(f"{k} {v:.2f}" for k, v in mse.items())
            print(
                f"{op:6s} {row:17s} PSNR {np.mean(psnrs):6.2f}  MSE x1e5 {sum(mse.values()):6.2f}"
                f" = {parts}  bias {bias_sum / max(bias_n, 1):+.4f}  shift {shift:.3f} px"
            )


if __name__ == "__main__":
    main()
