#!/usr/bin/env python3
"""Cross-sections of a simulated job's particles: where the interior fill put its particles.

Needs numpy, matplotlib and the `mcap` package (`pip install numpy matplotlib mcap`).

    python tools/fill_cross_section.py JOB_DIR OUT.png [--axis x --at 0.5] [--slab x:0.5 --slab z=0.45 ...]
                            [--frame 0] [--mesh MESH.ply] [--dense N]

JOB_DIR is the job's output folder (the one holding `sim/`). Each slab is one layer of the fill
grid (one cell thick, so it holds exactly one layer of filled particles when particles_per_cell is
1), picked by an axis and a position: `x:0.5` is a fraction of the simulated Gaussians' extent
along world x, `x=0.21` a world coordinate. Without slabs: x, y and z through the middle.

Particles are read from `sim/state-FRAME.mcap` when it exists (every particle, in simulation
space, filled ones included even when `scene.fill.visible` is false), else from the
`/physsplat/points` cloud of the segment holding FRAME (filled particles are there only when they
are visible). Particle ids below the number of simulated Gaussians are Gaussians; the rest were
filled, the dense-cell top-ups first, then the interior ones, each group in fill-cell order: the
split is where the cell order restarts (or give it with --dense N).

With --mesh (a triangle PLY in the scene's world frame, e.g. the dataset's mesh_rest.ply) the
mesh's cut is drawn, every filled particle is classified inside/outside the mesh by its
generalised winding number, and each slab reports how many of the fill cells whose centres lie
inside the mesh hold a particle.
"""

import argparse
import glob
import os
import re
import struct
import sys
import tomllib

import numpy as np
from mcap.reader import make_reader

TYPES = {1: "<u1", 2: "<u4", 3: "<u8", 4: "<f4", 5: "<f8", 6: "<f2"}
AXES = "xyz"


def read_arrays(payload):
    """{name: array of shape (elements, components)} of a `physsplat arrays v1` payload."""
    if payload[:8] != b"PHYSSPLT":
        raise ValueError("not a physsplat payload")
    version, _header_len, total = struct.unpack_from("<IIQ", payload, 8)
    if version != 1 or total != len(payload):
        raise ValueError("unsupported or damaged payload")
    at = 24
    (kind_len,) = struct.unpack_from("<H", payload, at)
    at += 2 + kind_len
    (count,) = struct.unpack_from("<I", payload, at)
    at += 4
    arrays = {}
    for _ in range(count):
        (name_len,) = struct.unpack_from("<H", payload, at)
        name = payload[at + 2 : at + 2 + name_len].decode()
        at += 2 + name_len
        dtype, _, comps, elems, offset = struct.unpack_from("<BBIQQ", payload, at)
        at += 22
        a = np.frombuffer(payload, TYPES[dtype], comps * elems, offset)
        arrays[name] = a.reshape(elems, comps)
    return arrays


def one_message(path, topic, sequence=None):
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(topics=[topic]):
            if sequence is None or message.sequence == sequence:
                return message.data
    return None


def job_spec(path):
    with open(path, "rb") as f:
        for a in make_reader(f).iter_attachments():
            if a.name == "job.toml":
                return tomllib.loads(a.data.decode())
    raise SystemExit(f"{path}: no job.toml attachment")


def read_points(payload):
    """World positions of a foxglove.PointCloud message (this writer's 16-byte stride layout)."""
    # Minimal protobuf walk: field 6 (point_stride) and 7 (data).
    at, stride, data = 0, None, None

    def varint(buf, i):
        shift = value = 0
        while True:
            b = buf[i]
            i += 1
            value |= (b & 0x7F) << shift
            if b < 0x80:
                return value, i
            shift += 7

    while at < len(payload):
        key, at = varint(payload, at)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, at = varint(payload, at)
            if field == 6:
                stride = value
        elif wire == 2:
            n, at = varint(payload, at)
            if field == 7:
                data = payload[at : at + n]
            at += n
        elif wire == 5:
            if field == 6:
                stride = struct.unpack_from("<I", payload, at)[0]
            at += 4
        elif wire == 1:
            at += 8
        else:
            raise ValueError(f"unexpected protobuf wire type {wire}")
    if stride is None or data is None:
        raise ValueError("point cloud without stride or data")
    n = len(data) // stride
    rec = np.frombuffer(data, np.uint8).reshape(n, stride)
    return rec[:, :12].copy().view("<f4").reshape(n, 3).astype(np.float64)


def load_job(job_dir, frame):
    sim = os.path.join(job_dir, "sim")
    if not os.path.isdir(sim):
        raise SystemExit(f"{job_dir}: no sim/ folder (run `physsplat simulate` first)")
    gpath = os.path.join(sim, "gaussians.mcap")
    m = read_arrays(one_message(gpath, "/physsplat/map"))
    spec = job_spec(gpath)
    Q = m["rotation"].reshape(3, 3).T.astype(np.float64)  # column-major
    s = float(m["scale"][0, 0])
    t = m["translation"].reshape(3).astype(np.float64)
    n_static = len(m["static"])
    n_gauss = int(m["scene_gaussians"][0, 0] - m["dropped"][0, 0]) - n_static
    n_particles = int(m["particles"][0, 0])
    n_rendered = len(m["sources"])

    state = os.path.join(sim, f"state-{frame:05d}.mcap")
    if os.path.exists(state):
        a = read_arrays(one_message(state, "/physsplat/state"))
        x_sim = np.empty((n_particles, 3))
        x_sim[a["id"][:, 0].astype(np.int64)] = a["x"]
        source = f"state-{frame:05d}.mcap"
    else:
        seg = None
        for p in sorted(glob.glob(os.path.join(sim, "seg-*.mcap"))):
            lo, hi = map(int, re.findall(r"seg-(\d+)-(\d+)\.mcap", os.path.basename(p))[0])
            if lo <= frame <= hi:
                seg = p  # the one starting last wins
        if seg is None:
            raise SystemExit(f"{sim}: no segment holds frame {frame}")
        world = read_points(one_message(seg, "/physsplat/points", frame))[n_static:]
        if n_rendered < n_particles:
            print(
                f"warning: the point cloud lacks the {n_particles - n_rendered} filled particles "
                "(scene.fill.visible = false) and no state file holds this frame",
                file=sys.stderr,
            )
        x_sim = s * world @ Q.T + t
        source = os.path.basename(seg)
    world = (x_sim - t) @ Q / s
    return dict(
        spec=spec, Q=Q, s=s, t=t, n_gauss=n_gauss, x_sim=x_sim, world=world, source=source,
        n_static=n_static,
    )


def fill_grid(job):
    """The fill grid (origin, dx, dims) in simulation space, as `fill.rs` builds it."""
    f = job["spec"]["scene"].get("fill", {})
    n = int(f.get("grid_resolution", 64))
    g = job["x_sim"][: job["n_gauss"]]
    if f.get("boundary"):
        b = np.array(f["boundary"], np.float64)
        lo, hi = b[0::2], b[1::2]
        g = g[np.all((g > lo) & (g < hi), axis=1)]
        size, pad = hi - lo, 0
    else:
        lo, hi = g.min(0), g.max(0)
        size, pad = hi - lo, 2
    dx = size.max() / max(n - 2 * pad, 1)
    dims = np.ceil(size / dx * (1 - 1e-6)).astype(int) + 2 * pad
    origin = lo - pad * dx
    return origin, dx, dims


def split_dense(cells_lin, given):
    if given is not None:
        return given
    drops = np.nonzero(np.diff(cells_lin) < 0)[0]
    return int(drops[0] + 1) if len(drops) else None


def read_mesh(path):
    with open(path, "rb") as f:
        props, nv, nf, fmt, cur = [], 0, 0, None, None
        while True:
            line = f.readline().decode().strip()
            if line.startswith("format"):
                fmt = line.split()[1]
            elif line.startswith("element"):
                _, cur, k = line.split()
                if cur == "vertex":
                    nv = int(k)
                elif cur == "face":
                    nf = int(k)
            elif line.startswith("property") and cur == "vertex":
                props.append(line.split()[1:])
            elif line == "end_header":
                break
        if fmt != "binary_little_endian":
            raise SystemExit(f"{path}: only binary little-endian PLY meshes are read")
        size = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1",
                "int": "<i4", "uint": "<u4", "short": "<i2", "ushort": "<u2"}
        vt = np.dtype([(p[1], size[p[0]]) for p in props])
        v = np.frombuffer(f.read(nv * vt.itemsize), vt)
        verts = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)
        rest = f.read()
    faces, at = [], 0
    for _ in range(nf):
        k = rest[at]
        idx = np.frombuffer(rest, "<i4", k, at + 1)
        at += 1 + 4 * k
        for j in range(1, k - 1):  # fan-triangulate
            faces.append((idx[0], idx[j], idx[j + 1]))
    return verts, np.array(faces, np.int64)


def winding(points, verts, faces, chunk=128):
    """Generalised winding number of each point (|w| ≈ 1 inside, 0 outside)."""
    A, B, C = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    out = np.empty(len(points))
    for i in range(0, len(points), chunk):
        p = points[i : i + chunk, None, :]
        a, b, c = A[None] - p, B[None] - p, C[None] - p
        la, lb, lc = (np.linalg.norm(q, axis=2) for q in (a, b, c))
        det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ijk,ijk->ij", a, b) * lc
               + np.einsum("ijk,ijk->ij", b, c) * la + np.einsum("ijk,ijk->ij", c, a) * lb)
        out[i : i + chunk] = np.arctan2(det, den).sum(1) / (2 * np.pi)
    return np.abs(out)


def mesh_cut(verts, faces, axis, value):
    """Segments where the plane world[axis] = value cuts the mesh."""
    d = verts[:, axis] - value
    segs = []
    for tri in faces[(np.sign(d[faces]).min(1) < 0) & (np.sign(d[faces]).max(1) > 0)]:
        pts = []
        for i, j in ((0, 1), (1, 2), (2, 0)):
            di, dj = d[tri[i]], d[tri[j]]
            if (di < 0) != (dj < 0):
                u = di / (di - dj)
                pts.append(verts[tri[i]] + u * (verts[tri[j]] - verts[tri[i]]))
        if len(pts) == 2:
            segs.append(pts)
    return np.array(segs).reshape(-1, 2, 3)


def parse_slab(text, world_g):
    m = re.fullmatch(r"([xyz])([:=])(-?[0-9.eE+-]+)", text)
    if not m:
        raise SystemExit(f"bad slab {text!r}: use AXIS:FRACTION (x:0.5) or AXIS=WORLD (x=0.21)")
    a = AXES.index(m[1])
    v = float(m[3])
    if m[2] == ":":
        lo, hi = world_g[:, a].min(), world_g[:, a].max()
        v = lo + v * (hi - lo)
    return a, v


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("job_dir")
    ap.add_argument("out_png")
    ap.add_argument("--axis", choices=list(AXES), help="one slab: its world axis (with --at)")
    ap.add_argument("--at", type=float, default=0.5,
                    help="one slab: fraction of the Gaussians' extent along --axis (default 0.5)")
    ap.add_argument("--slab", action="append", default=[],
                    help="AXIS:FRACTION or AXIS=WORLD, repeatable (default x:0.5 y:0.5 z:0.5)")
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("--mesh", help="triangle PLY of the object in the scene's world frame")
    ap.add_argument("--dense", type=int, help="how many filled particles are dense-cell top-ups")
    ap.add_argument("--sample", type=int, default=20000,
                    help="classify at most this many filled particles against the mesh (a seeded "
                         "random subset; default 20000)")
    ap.add_argument("--title", help="figure title (default: the job's name and fill settings)")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    job = load_job(args.job_dir, args.frame)
    ng = job["n_gauss"]
    x_sim, world = job["x_sim"], job["world"]
    n_fill = len(x_sim) - ng
    origin, dx, dims = fill_grid(job)
    cell = np.floor((x_sim - origin) / dx).astype(np.int64)
    lin = cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2])
    n_dense = split_dense(lin[ng:], args.dense) if n_fill else 0
    kind = np.zeros(len(x_sim), int)  # 0 Gaussian, 1 dense top-up, 2 interior, 3 filled (unsplit)
    if n_dense is None:
        kind[ng:] = 3
    else:
        kind[ng : ng + n_dense] = 1
        kind[ng + n_dense :] = 2

    f = job["spec"]["scene"].get("fill", {})
    settings = (f"fill grid {f.get('grid_resolution', 64)}, search_threshold "
                f"{f.get('search_threshold', 3.0):g}, density_threshold "
                f"{f.get('density_threshold', 5.0):g}, particles_per_cell "
                f"{f.get('particles_per_cell', 1)}")
    split = ("split unknown" if n_dense is None
             else f"{n_dense} dense top-ups + {n_fill - n_dense} interior")
    print(f"{args.job_dir}: frame {args.frame} from {job['source']}; {ng} Gaussians, {n_fill} filled "
          f"({split}); fill cell {dx:.4g} sim = {dx / job['s']:.4g} world")

    mesh = None
    if args.mesh:
        mesh = read_mesh(args.mesh)
        if n_fill:
            pick = np.arange(n_fill)
            if n_fill > args.sample:
                pick = np.sort(np.random.default_rng(0).choice(n_fill, args.sample, replace=False))
            out = winding(world[ng:][pick], *mesh) < 0.5
            dense = pick < n_dense if n_dense is not None else None
            print(f"  filled particles outside the mesh: {out.sum()} of {len(pick)}"
                  + ("" if len(pick) == n_fill else f" checked (a random subset of {n_fill})")
                  + ("" if dense is None else
                     f" (dense {out[dense].sum()}, interior {out[~dense].sum()})"))
            if out.any():
                dist = np.array([np.min(np.linalg.norm(mesh[0] - p, axis=1))
                                 for p in world[ng:][pick][out]])
                print(f"  their distance to the nearest mesh vertex (world): median "
                      f"{np.median(dist):.3g}, max {dist.max():.3g}; fill cell {dx / job['s']:.3g}")

    slabs = [parse_slab(s, world[:ng]) for s in args.slab]
    if args.axis:
        slabs.append(parse_slab(f"{args.axis}:{args.at}", world[:ng]))
    if not slabs:
        slabs = [parse_slab(f"{a}:0.5", world[:ng]) for a in AXES]

    # The simulation axis each world axis maps to (exact for axis-aligned rotations).
    Q = job["Q"]
    fig, axs = plt.subplots(1, len(slabs), figsize=(6.2 * len(slabs), 7.4), squeeze=False)
    for ax, (a, value) in zip(axs[0], slabs):
        sa = int(np.argmax(np.abs(Q[:, a])))
        v_sim = (job["s"] * (Q @ (np.eye(3)[a] * value)) + job["t"])[sa]
        layer = int(np.floor((v_sim - origin[sa]) / dx))
        sel = cell[:, sa] == layer
        centre_sim = origin[sa] + (layer + 0.5) * dx
        centre_w = (centre_sim - job["t"][sa]) / job["s"] / Q[sa, a]
        u, v = [i for i in range(3) if i != a]
        title = [f"{AXES[a]} = {centre_w:.3f} (one fill cell, {dx / job['s']:.3f} thick)"]
        if mesh is not None:
            segs = mesh_cut(*mesh, a, centre_w)
            ax.add_collection(LineCollection(segs[:, :, [u, v]], colors="k", linewidths=0.7,
                                             label="mesh cut", zorder=1))
            # Fill cells of this layer whose centres are inside the mesh, and which hold a particle.
            iu, iv = [int(np.argmax(np.abs(Q[:, i]))) for i in (u, v)]
            gu = origin[iu] + (np.arange(dims[iu]) + 0.5) * dx
            gv = origin[iv] + (np.arange(dims[iv]) + 0.5) * dx
            GU, GV = np.meshgrid(gu, gv, indexing="ij")
            pts = np.zeros((GU.size, 3))
            pts[:, iu], pts[:, iv], pts[:, sa] = GU.ravel(), GV.ravel(), centre_sim
            pw = (pts - job["t"]) @ Q / job["s"]
            inside = winding(pw, *mesh) >= 0.5
            occ = np.zeros((dims[iu], dims[iv]), bool)
            ci = cell[sel]
            occ[np.clip(ci[:, iu], 0, dims[iu] - 1), np.clip(ci[:, iv], 0, dims[iv] - 1)] = True
            occ = occ.ravel()
            empty = inside & ~occ
            ax.scatter(pw[empty, u], pw[empty, v], s=14, marker="s", c="#f4c542", alpha=0.55,
                       lw=0, label=f"empty cell inside mesh ({empty.sum()})", zorder=0)
            title.append(f"cells inside mesh {inside.sum()}, holding a particle "
                         f"{(inside & occ).sum()} ({100 * (inside & occ).sum() / max(inside.sum(), 1):.0f}%)")
        styles = {0: ("Gaussian", "#1f77b4", 3), 1: ("dense top-up", "#2ca02c", 9),
                  2: ("interior fill", "#d62728", 9), 3: ("filled", "#d62728", 9)}
        counts = []
        for k, (label, colour, size) in styles.items():
            m = sel & (kind == k)
            if k and not m.any() and not (kind == k).any():
                continue
            ax.scatter(world[m, u], world[m, v], s=size, c=colour, lw=0, label=f"{label} ({m.sum()})",
                       zorder=2 + k)
            counts.append(f"{label} {m.sum()}")
        title.insert(1, ", ".join(counts))
        ax.set_title("\n".join(title), fontsize=9)
        ax.set_xlabel(f"world {AXES[u]}")
        ax.set_ylabel(f"world {AXES[v]}")
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, markerscale=1.5)
        ax.grid(alpha=0.2)
    name = job["spec"]["job"]["name"]
    fig.suptitle(args.title or f"{name}: {ng} Gaussians, {n_fill} filled ({split})\n{settings}",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(args.out_png, dpi=110)
    print(f"  wrote {args.out_png}")


if __name__ == "__main__":
    main()
