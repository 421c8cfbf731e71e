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

With `--scene SCENE.ply` (the trained scene, REPORT_DIR/scenes/<object>/scene.ply), it also
prints, per deformation and row, the silhouette bias binned by det F, the lattice's volume change
averaged (in log) over the deformed Gaussian centres that project within 2 pixels: whether the
render's edges grow where the lattice compresses the object and shrink where it stretches it.
The lattice is read as an axis-aligned grid with linear interpolation (the shipped datasets).

Usage: tools/lattice_error_regions.py DATASET RENDERS [--object NAME] [--rows ours,...]
                                      [--scene SCENE.ply]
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


def read_centres(path):
    """Centres of a binary little-endian 3DGS PLY (x, y, z first, every property a float)."""
    with open(path, "rb") as f:
        header = b""
        while not header.endswith(b"end_header\n"):
            line = f.readline()
            if not line:
                sys.exit(f"{path}: no end_header")
            header += line
        lines = header.split(b"\n")
        props = [l for l in lines if l.startswith(b"property")]
        n = int(next(l for l in lines if l.startswith(b"element vertex")).split()[-1])
        data = np.frombuffer(f.read(n * 4 * len(props)), dtype="<f4").reshape(n, len(props))
    return data[:, :3].astype(np.float64)


def lattice_map(path):
    """x -> x' of a linear lattice on an axis-aligned grid, indices clamped outside."""
    with open(path) as f:
        lat = json.load(f)
    nu, nv, nw = lat["points_uvw"]
    rest = np.array(lat["rest_points_world"]).reshape(nw, nv, nu, 3)
    disp = np.array(lat["deformed_points_world"]).reshape(nw, nv, nu, 3) - rest
    axes = [rest[0, 0, :, 0], rest[0, :, 0, 1], rest[:, 0, 0, 2]]

    def phi(x):
        parts = []
        for k, (a, m) in enumerate(zip(axes, (nu, nv, nw))):
            t = np.clip((x[:, k] - a[0]) / (a[1] - a[0]), 0, m - 1)
            i = np.minimum(np.floor(t).astype(int), m - 2)
            parts.append((i, t - i))
        (iu, fu), (iv, fv), (iw, fw) = parts
        out = x.copy()
        for dw in (0, 1):
            for dv in (0, 1):
                for du in (0, 1):
                    w = (fu if du else 1 - fu) * (fv if dv else 1 - fv) * (fw if dw else 1 - fw)
                    out += w[:, None] * disp[iw + dw, iv + dv, iu + du]
        return out

    return phi


DET_BINS = [0.0, 0.7, 0.85, 0.95, 1.05, 1.2, 1.5, 10.0]


def bias_by_volume_change(dataset, folder, op, names, centres):
    phi = lattice_map(os.path.join(dataset, f"lattice_{op}.json"))
    h = 1e-5
    f = np.stack(
        [(phi(centres + h * e) - phi(centres - h * e)) / (2 * h) for e in np.eye(3)], -1
    )
    log_det = np.log(np.clip(np.linalg.det(f), 1e-6, None))
    moved = phi(centres)
    with open(os.path.join(dataset, f"transforms_test_{op}.json")) as fh:
        split = json.load(fh)
    frames = {os.path.basename(fr["file_path"]): fr for fr in split["frames"]}
    sums = np.zeros(len(DET_BINS) - 1)
    counts = np.zeros_like(sums)
    for name in names:
        path = os.path.join(folder, f"{name}.png")
        if not os.path.exists(path) or name not in frames:
            continue
        truth, alpha = load_truth(os.path.join(dataset, f"test_{op}", f"{name}.png"))
        render = load_rgb(path)
        h_px, w_px = alpha.shape
        focal = 0.5 * w_px / np.tan(0.5 * split["camera_angle_x"])
        w2c = np.linalg.inv(np.array(frames[name]["transform_matrix"]))
        cam = moved @ w2c[:3, :3].T + w2c[:3, 3]
        depth = -cam[:, 2]
        ok = depth > 1e-3
        u = np.round(focal * cam[:, 0] / np.where(ok, depth, 1) + w_px / 2 - 0.5).astype(int)
        v = np.round(-focal * cam[:, 1] / np.where(ok, depth, 1) + h_px / 2 - 0.5).astype(int)
        ok &= (u >= 0) & (u < w_px) & (v >= 0) & (v < h_px)
        acc = np.zeros((h_px, w_px))
        cnt = np.zeros((h_px, w_px))
        np.add.at(acc, (v[ok], u[ok]), log_det[ok])
        np.add.at(cnt, (v[ok], u[ok]), 1)
        a_sum, c_sum = np.zeros_like(acc), np.zeros_like(cnt)
        for dy in range(-2, 3):
            for dx in range(-2, 3):
                a_sum += np.roll(np.roll(acc, dy, 0), dx, 1)
                c_sum += np.roll(np.roll(cnt, dy, 0), dx, 1)
        m = (alpha > 0.0) & (alpha < 1.0) & (c_sum > 0)
        det = np.exp(a_sum[m] / c_sum[m])
        diff = (render.mean(-1) - truth.mean(-1))[m]
        k = np.clip(np.digitize(det, DET_BINS) - 1, 0, len(sums) - 1)
        np.add.at(sums, k, diff)
        np.add.at(counts, k, 1)
    cells = [
        f"[{DET_BINS[k]:.2f},{DET_BINS[k + 1]:.2f}) {sums[k] / counts[k]:+.4f} ({int(counts[k])})"
        for k in range(len(sums))
        if counts[k]
    ]
    return "  ".join(cells)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset")
    p.add_argument("renders")
    p.add_argument("--object", help="object name (default: the dataset folder's name)")
    p.add_argument("--rows", default="ours", help="rows to analyse on the deformations")
    p.add_argument("--scene", help="the trained scene PLY: also bin the silhouette bias by det F")
    a = p.parse_args()
    centres = read_centres(a.scene) if a.scene else None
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
            if centres is not None and op != "rest":
                table = bias_by_volume_change(a.dataset, folder, op, names, centres)
                print(f"       silhouette bias by det F [bin) mean (pixels): {table}")


if __name__ == "__main__":
    main()
