//! Internal filling (paper Sec. 3.7): particles for the hollow inside of solid objects, whose
//! reconstructed Gaussians sit near the surface only.
//!
//! The steps and thresholds follow the official `particle_filling/filling.py`:
//! 1. The opacity field d(x) = Σ_p σ_p exp(−½ (x − x_p)ᵀ A_p⁻¹ (x − x_p)) is sampled at the centres of
//!    a grid of cubic cells. Each Gaussian is evaluated only inside its k-σ ellipsoid (k =
//!    `kernel_radius_sigmas`, 3 by default), clipped to `max_kernel_cells` cells around its own cell,
//!    so a huge or degenerate covariance costs at most (2·max_kernel_cells + 1)³ evaluations. A
//!    near-singular A is inverted with its eigenvalues floored at (10⁻³ dx)².
//! 2. Dense cells: a cell whose density exceeds `density_threshold` and that holds fewer than
//!    `particles_per_cell` Gaussian centres is topped up to `particles_per_cell` particles (the
//!    official `fill_dense_grids`; `f32::INFINITY` turns this pass off).
//! 3. Interior cells: a cell holding no Gaussian centre and not filled by step 2 is filled with
//!    `particles_per_cell` particles when
//!    - condition 1: along each of the 6 axis directions except `exclude_direction`, the ray from
//!      the cell crosses from a cell with density ≤ `search_threshold` (σ_th) to one above it, and
//!    - condition 2: the ray along `ray_cast_direction` makes an odd number of such crossings
//!      (`None` skips this test, as an out-of-range direction does in the official code).
//!
//!    The crossing count starts from the cell's own state. The official code starts every ray in the
//!    "below" state, which only differs for cells that are themselves above σ_th: there it lets
//!    cells inside the top of a shell pass and those in its bottom fail; here neither passes.
//!
//! Differences from the official code, on purpose: kernels are cut at k σ instead of 1 σ and at a
//! few cells (it loops over ⌈√λ_max / dx⌉ cells, unbounded); the field is sampled at cell centres
//! instead of averaging the 8 corners; no `smooth` pass; particle positions are deterministic instead
//! of `ti.random()`; running out of `max_particles` is an error instead of writing past the buffer.
//! Without a `boundary` the grid covers the Gaussians' bounds plus two cells on each side; with one
//! it covers the boundary exactly and, as in the official code, only Gaussians whose centres lie
//! strictly inside it feed the field.
//!
//! Filled particles take opacity and SH from the nearest input Gaussian (a k-d tree, ties to the
//! lower index) and covariance diag(r², r², r²), r = (3V⁰/4π)^(1/3) with V⁰ = dx³ / particles_per_cell.
//! Parallel with rayon; the output does not depend on the number of threads.

use glam::{DMat3, DVec3, Vec3};
use rayon::prelude::*;

use super::{Aabb, Covariance};
use crate::math::svd::svd3_f64;

/// One of the six axis directions, numbered as in the official code: 0 +x, 1 −x, 2 +y, 3 −y, 4 +z, 5 −z.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AxisDirection {
    PosX,
    NegX,
    PosY,
    NegY,
    PosZ,
    NegZ,
}

impl AxisDirection {
    pub const ALL: [Self; 6] =
        [Self::PosX, Self::NegX, Self::PosY, Self::NegY, Self::PosZ, Self::NegZ];

    /// The official number 0..=5; anything else (the official configs use −1) means none.
    pub fn from_official(i: i64) -> Option<Self> {
        usize::try_from(i).ok().and_then(|i| Self::ALL.get(i).copied())
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// How fine the filling grid is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GridResolution {
    /// Cells along the longest side of the region (the boundary, or the padded bounds).
    CellsPerAxis(u32),
    /// Edge length of a cell.
    CellSize(f32),
}

#[derive(Debug, Clone, PartialEq)]
pub struct FillOptions {
    pub grid_resolution: GridResolution,
    /// The region to fill, in the same space as the positions; `None`: the Gaussians' bounds.
    pub boundary: Option<Aabb>,
    /// Step 2's level: denser cells get topped up (official default 5.0).
    pub density_threshold: f32,
    /// σ_th of the ray tests (official default 3.0).
    pub search_threshold: f32,
    /// The direction condition 1 ignores, usually an open side (official default −z).
    pub exclude_direction: Option<AxisDirection>,
    /// The parity ray of condition 2 (official default +z).
    pub ray_cast_direction: Option<AxisDirection>,
    /// Particles per filled cell (official `max_partciels_per_cell`, default 1).
    pub particles_per_cell: u32,
    /// More particles than this is an error.
    pub max_particles: usize,
    /// Whether the caller renders the filled particles; filling itself ignores it.
    pub visible: bool,
    /// Kernel support in standard deviations.
    pub kernel_radius_sigmas: f32,
    /// Kernel support cap, in cells from the Gaussian's cell along each axis.
    pub max_kernel_cells: u32,
}

impl Default for FillOptions {
    fn default() -> Self {
        Self {
            grid_resolution: GridResolution::CellsPerAxis(64),
            boundary: None,
            density_threshold: 5.0,
            search_threshold: 3.0,
            exclude_direction: Some(AxisDirection::NegZ),
            ray_cast_direction: Some(AxisDirection::PosZ),
            particles_per_cell: 1,
            max_particles: 2_000_000,
            visible: false,
            kernel_radius_sigmas: 3.0,
            max_kernel_cells: 4,
        }
    }
}

/// The filling grid: cell (i, j, k) spans origin + [i, i+1) dx × … .
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FillGrid {
    pub origin: Vec3,
    pub cell_size: f32,
    pub dims: [usize; 3],
}

impl FillGrid {
    pub fn cells(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    fn cell_center(&self, i: usize, j: usize, k: usize) -> Vec3 {
        self.origin + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * self.cell_size
    }

    fn cell_of(&self, p: Vec3) -> Option<[usize; 3]> {
        let c = ((p - self.origin) / self.cell_size).floor();
        let mut out = [0usize; 3];
        for a in 0..3 {
            if !(c[a] >= 0.0 && (c[a] as usize) < self.dims[a]) {
                return None;
            }
            out[a] = c[a] as usize;
        }
        Some(out)
    }
}

/// New particles, dense-cell ones first, then interior ones, each group in cell order.
#[derive(Debug, Clone, PartialEq)]
pub struct Filled {
    pub positions: Vec<Vec3>,
    /// Index of the nearest input Gaussian, for opacity and SH.
    pub nearest: Vec<usize>,
    /// r of the covariance diag(r², r², r²).
    pub radius: f32,
    /// V⁰ = dx³ / particles_per_cell.
    pub volume: f32,
    /// The first `dense` particles came from step 2, the remaining `interior` from step 3.
    pub dense: usize,
    pub interior: usize,
    pub grid: FillGrid,
    /// Kernel evaluations made for the opacity field (bounded by the kernel caps).
    pub kernel_evaluations: u64,
}

impl Filled {
    /// The covariance every filled particle gets.
    pub fn covariance(&self) -> Covariance {
        Covariance::isotropic(self.radius)
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FillError {
    #[error("nothing to fill: no Gaussians were given")]
    Empty,
    #[error(
        "positions, covariances and opacities differ in length ({positions}, {covariances}, \
         {opacities})"
    )]
    LengthMismatch { positions: usize, covariances: usize, opacities: usize },
    #[error("Gaussian {index} has a non-finite {what}")]
    NonFinite { index: usize, what: &'static str },
    #[error("the Gaussians have zero extent; give a fill boundary")]
    Degenerate,
    #[error("no Gaussian centre lies inside the fill boundary {0}")]
    EmptyRegion(String),
    #[error(
        "the filling grid would have {cells} cells ({nx}×{ny}×{nz}), more than {max}; lower the \
         fill grid_resolution"
    )]
    GridTooLarge { cells: usize, nx: usize, ny: usize, nz: usize, max: usize },
    #[error(
        "filling needs {needed} particles, more than max_particles = {max}; lower grid_resolution \
         or particles_per_cell, give a tighter boundary, or raise max_particles"
    )]
    TooManyParticles { needed: usize, max: usize },
    #[error("invalid fill option: {0}")]
    Invalid(String),
}

/// The most cells a filling grid may have (2²⁷: 512 MiB of f32 field).
pub const MAX_CELLS: usize = 1 << 27;

/// Cells of padding around the bounds when no boundary is given, so the surface lies inside.
const PAD_CELLS: usize = 2;

/// Fills the inside of the object the Gaussians describe; see the module documentation.
pub fn fill(
    positions: &[Vec3],
    covariances: &[Covariance],
    opacities: &[f32],
    options: &FillOptions,
) -> Result<Filled, FillError> {
    check_inputs(positions, covariances, opacities)?;
    check_options(options)?;
    let grid = grid_for(positions, options)?;
    let inside = |p: Vec3| match &options.boundary {
        Some(b) => p.cmpgt(b.min).all() && p.cmplt(b.max).all(),
        None => true,
    };
    let members: Vec<usize> = (0..positions.len()).filter(|&i| inside(positions[i])).collect();
    if members.is_empty() {
        let b = options.boundary.map(|b| super::prepare::format_aabb(&b)).unwrap_or_default();
        return Err(FillError::EmptyRegion(b));
    }

    // Gaussian centres per cell.
    let mut counts = vec![0u32; grid.cells()];
    for &i in &members {
        if let Some([x, y, z]) = grid.cell_of(positions[i]) {
            let c = &mut counts[x + grid.dims[0] * (y + grid.dims[1] * z)];
            *c = c.saturating_add(1);
        }
    }

    let (density, kernel_evaluations) =
        opacity_field(&grid, positions, covariances, opacities, &members, options);
    let flags = ray_flags(&grid, &density, options.search_threshold);

    let ppc = options.particles_per_cell;
    let required: u16 = AxisDirection::ALL
        .iter()
        .filter(|&&d| Some(d) != options.exclude_direction)
        .fold(0, |m, d| m | (1 << d.index()));
    let parity: Option<u16> = options.ray_cast_direction.map(|d| 1 << (8 + d.index()));
    let slab = grid.dims[0] * grid.dims[1];
    // Per slab: dense cells with the Gaussians they already hold, then interior cells.
    type Picked = (Vec<(usize, u32)>, Vec<usize>);
    let picked: Vec<Picked> = (0..grid.dims[2])
        .into_par_iter()
        .map(|z| {
            let (mut dense, mut interior) = (Vec::new(), Vec::new());
            for c in z * slab..(z + 1) * slab {
                let is_dense = density[c] > options.density_threshold && counts[c] < ppc;
                if is_dense {
                    dense.push((c, counts[c]));
                } else if counts[c] == 0
                    && flags[c] & required == required
                    && parity.is_none_or(|b| flags[c] & b != 0)
                {
                    interior.push(c);
                }
            }
            (dense, interior)
        })
        .collect();
    let dense_cells: Vec<(usize, u32)> = picked.iter().flat_map(|p| p.0.iter().copied()).collect();
    let interior_cells: Vec<usize> = picked.iter().flat_map(|p| p.1.iter().copied()).collect();
    let dense_n: usize = dense_cells.iter().map(|&(_, have)| (ppc - have) as usize).sum();
    let interior_n = interior_cells.len() * ppc as usize;
    let needed = dense_n + interior_n;
    if needed > options.max_particles {
        return Err(FillError::TooManyParticles { needed, max: options.max_particles });
    }

    let cell_xyz = |c: usize| (c % grid.dims[0], (c / grid.dims[0]) % grid.dims[1], c / slab);
    let place = |c: usize, j: u32| {
        let (x, y, z) = cell_xyz(c);
        let o = slot_offset(ppc, c as u64, j);
        grid.origin + (Vec3::new(x as f32, y as f32, z as f32) + o) * grid.cell_size
    };
    let mut new_positions = Vec::with_capacity(needed);
    for &(c, have) in &dense_cells {
        new_positions.extend((have..ppc).map(|j| place(c, j)));
    }
    for &c in &interior_cells {
        new_positions.extend((0..ppc).map(|j| place(c, j)));
    }

    let tree = KdTree::build(positions);
    let tree = &tree;
    // Chunks of neighbouring cells: each answer is the next query's first bound.
    let nearest: Vec<usize> = new_positions
        .par_chunks(1024)
        .flat_map_iter(|chunk| {
            let mut hint = None;
            chunk.iter().map(move |&p| {
                let n = tree.nearest(p, hint);
                hint = Some(n);
                n
            })
        })
        .collect();
    let volume = grid.cell_size.powi(3) / ppc as f32;
    let radius = (3.0 * volume / (4.0 * std::f32::consts::PI)).cbrt();
    Ok(Filled {
        positions: new_positions,
        nearest,
        radius,
        volume,
        dense: dense_n,
        interior: interior_n,
        grid,
        kernel_evaluations,
    })
}

fn check_inputs(
    positions: &[Vec3],
    covariances: &[Covariance],
    opacities: &[f32],
) -> Result<(), FillError> {
    if positions.len() != covariances.len() || positions.len() != opacities.len() {
        return Err(FillError::LengthMismatch {
            positions: positions.len(),
            covariances: covariances.len(),
            opacities: opacities.len(),
        });
    }
    if positions.is_empty() {
        return Err(FillError::Empty);
    }
    let bad = |what, index| Err(FillError::NonFinite { index, what });
    if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
        return bad("position", i);
    }
    if let Some(i) = covariances.iter().position(|c| !c.is_finite()) {
        return bad("covariance", i);
    }
    if let Some(i) = opacities.iter().position(|o| !o.is_finite()) {
        return bad("opacity", i);
    }
    Ok(())
}

fn check_options(o: &FillOptions) -> Result<(), FillError> {
    let bad = |m: String| Err(FillError::Invalid(m));
    match o.grid_resolution {
        GridResolution::CellsPerAxis(0) => return bad("grid_resolution is 0".into()),
        GridResolution::CellSize(h) if !(h.is_finite() && h > 0.0) => {
            return bad(format!("cell size must be positive, got {h}"));
        }
        _ => {}
    }
    if let Some(b) = &o.boundary
        && !(b.min.is_finite() && b.max.is_finite() && b.max.cmpgt(b.min).all())
    {
        return bad(format!("boundary {} is empty", super::prepare::format_aabb(b)));
    }
    if o.density_threshold.is_nan() {
        return bad("density_threshold is NaN".into());
    }
    if !o.search_threshold.is_finite() {
        return bad(format!("search_threshold must be finite, got {}", o.search_threshold));
    }
    if o.particles_per_cell == 0 {
        return bad("particles_per_cell is 0".into());
    }
    if !(o.kernel_radius_sigmas.is_finite() && o.kernel_radius_sigmas > 0.0) {
        return bad(format!("kernel radius must be positive, got {}", o.kernel_radius_sigmas));
    }
    if o.max_kernel_cells == 0 {
        return bad("max_kernel_cells is 0".into());
    }
    Ok(())
}

fn grid_for(positions: &[Vec3], o: &FillOptions) -> Result<FillGrid, FillError> {
    let (min, size, pad) = match &o.boundary {
        Some(b) => (b.min, b.size(), 0),
        None => {
            let first = positions[0];
            let (lo, hi) =
                positions.iter().fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p)));
            (lo, hi - lo, PAD_CELLS)
        }
    };
    let longest = size.max_element();
    // Also catches NaN, which no comparison passes.
    if longest.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(FillError::Degenerate);
    }
    let dx = match o.grid_resolution {
        GridResolution::CellsPerAxis(n) => {
            // Padding comes out of the requested count, with at least one cell for the object.
            let inner = (n as usize).saturating_sub(2 * pad).max(1);
            longest / inner as f32
        }
        GridResolution::CellSize(h) => h,
    };
    let mut dims = [0usize; 3];
    for a in 0..3 {
        // A hair of slack so an exact multiple does not gain a cell from rounding.
        let n = (size[a] / dx * (1.0 - 1e-6)).ceil().max(1.0);
        if n.is_nan() || n >= MAX_CELLS as f32 {
            return Err(FillError::GridTooLarge {
                cells: usize::MAX,
                nx: 0,
                ny: 0,
                nz: 0,
                max: MAX_CELLS,
            });
        }
        dims[a] = n as usize + 2 * pad;
    }
    let cells = dims.iter().try_fold(1usize, |m, &d| m.checked_mul(d)).unwrap_or(usize::MAX);
    if cells > MAX_CELLS {
        return Err(FillError::GridTooLarge {
            cells,
            nx: dims[0],
            ny: dims[1],
            nz: dims[2],
            max: MAX_CELLS,
        });
    }
    Ok(FillGrid { origin: min - pad as f32 * dx, cell_size: dx, dims })
}

/// A Gaussian ready to splat: its inverse covariance and the block of cells it reaches.
struct Kernel {
    center: Vec3,
    /// A⁻¹ (regularised), symmetric: xx, xy, xz, yy, yz, zz.
    inv: [f32; 6],
    opacity: f32,
    lo: [usize; 3],
    hi: [usize; 3],
}

fn kernel_of(
    grid: &FillGrid,
    center: Vec3,
    cov: &Covariance,
    opacity: f32,
    o: &FillOptions,
) -> Option<Kernel> {
    if opacity <= 0.0 {
        return None;
    }
    let dx = grid.cell_size as f64;
    let floor = (1e-3 * dx) * (1e-3 * dx);
    let (_, sigma, v) = svd3_f64(&cov.to_mat3().as_dmat3());
    // For a symmetric A the right singular vectors are eigenvectors; |σ| are |eigenvalues|.
    let lambda = DVec3::new(sigma.x.abs(), sigma.y.abs(), sigma.z.abs()).max(DVec3::splat(floor));
    if !lambda.is_finite() {
        return None;
    }
    let inv = v * DMat3::from_diagonal(lambda.recip()) * v.transpose();
    let reg = v * DMat3::from_diagonal(lambda) * v.transpose();
    let k = o.kernel_radius_sigmas as f64;
    let cap = o.max_kernel_cells as i64;
    let (mut lo, mut hi) = ([0usize; 3], [0usize; 3]);
    for a in 0..3 {
        // The k-σ ellipsoid's bounding box has half-width k √A_aa.
        let half = k * reg.col(a)[a].sqrt();
        let rel = (center[a] - grid.origin[a]) as f64 / dx;
        let own = rel.floor() as i64;
        let first = ((rel - half / dx - 0.5).ceil() as i64).max(own - cap).max(0);
        let last =
            ((rel + half / dx - 0.5).floor() as i64).min(own + cap).min(grid.dims[a] as i64 - 1);
        if first > last {
            return None;
        }
        lo[a] = first as usize;
        hi[a] = last as usize;
    }
    let m = inv.as_mat3();
    Some(Kernel {
        center,
        inv: [m.x_axis.x, m.y_axis.x, m.z_axis.x, m.y_axis.y, m.z_axis.y, m.z_axis.z],
        opacity,
        lo,
        hi,
    })
}

/// d at every cell centre, and the number of kernel evaluations. Each z-slab is summed by one task
/// over its Gaussians in index order, so the sums do not depend on the thread count.
fn opacity_field(
    grid: &FillGrid,
    positions: &[Vec3],
    covariances: &[Covariance],
    opacities: &[f32],
    members: &[usize],
    o: &FillOptions,
) -> (Vec<f32>, u64) {
    let kernels: Vec<Kernel> = members
        .par_iter()
        .filter_map(|&i| kernel_of(grid, positions[i], &covariances[i], opacities[i], o))
        .collect();
    // Kernels by z-slab (a counting sort keeps index order within a slab).
    let nz = grid.dims[2];
    let mut starts = vec![0usize; nz + 1];
    for k in &kernels {
        for z in k.lo[2]..=k.hi[2] {
            starts[z + 1] += 1;
        }
    }
    for z in 0..nz {
        starts[z + 1] += starts[z];
    }
    let mut by_slab = vec![0u32; starts[nz]];
    let mut next = starts.clone();
    for (ki, k) in kernels.iter().enumerate() {
        for z in k.lo[2]..=k.hi[2] {
            by_slab[next[z]] = ki as u32;
            next[z] += 1;
        }
    }

    let (nx, ny) = (grid.dims[0], grid.dims[1]);
    let k2 = o.kernel_radius_sigmas * o.kernel_radius_sigmas;
    let mut density = vec![0.0f32; grid.cells()];
    let evaluations: u64 = density
        .par_chunks_mut(nx * ny)
        .enumerate()
        .map(|(z, slab)| {
            let mut evals = 0u64;
            for &ki in &by_slab[starts[z]..starts[z + 1]] {
                let k = &kernels[ki as usize];
                let [xx, xy, xz, yy, yz, zz] = k.inv;
                for y in k.lo[1]..=k.hi[1] {
                    for x in k.lo[0]..=k.hi[0] {
                        let d = grid.cell_center(x, y, z) - k.center;
                        let q = xx * d.x * d.x
                            + yy * d.y * d.y
                            + zz * d.z * d.z
                            + 2.0 * (xy * d.x * d.y + xz * d.x * d.z + yz * d.y * d.z);
                        if q <= k2 {
                            slab[x + nx * y] += k.opacity * (-0.5 * q).exp();
                        }
                    }
                }
                evals += ((k.hi[0] - k.lo[0] + 1) * (k.hi[1] - k.lo[1] + 1)) as u64;
            }
            evals
        })
        .sum();
    (density, evaluations)
}

/// Per cell: bit d (0..6) when the ray along direction d crosses σ_th upwards at least once, bit
/// 8 + d when it does so an odd number of times.
fn ray_flags(grid: &FillGrid, density: &[f32], threshold: f32) -> Vec<u16> {
    let [nx, ny, nz] = grid.dims;
    let slab = nx * ny;
    let above = |c: usize| density[c] > threshold;
    let mut flags = vec![0u16; grid.cells()];

    // x lines are contiguous rows.
    flags.par_chunks_mut(nx).enumerate().for_each(|(row, out)| {
        let base = row * nx;
        line_flags(nx, |i| above(base + i), 0, |i, b| out[i] |= b);
    });
    // y lines lie inside one z-slab.
    flags.par_chunks_mut(slab).enumerate().for_each(|(z, out)| {
        for x in 0..nx {
            let base = z * slab + x;
            line_flags(ny, |j| above(base + j * nx), 1, |j, b| out[x + j * nx] |= b);
        }
    });
    // z lines cross slabs: compute them column by column, then merge slab by slab.
    let mut zbits = vec![0u16; grid.cells()];
    zbits.par_chunks_mut(nz).enumerate().for_each(|(col, out)| {
        line_flags(nz, |k| above(col + k * slab), 2, |k, b| out[k] |= b);
    });
    flags.par_chunks_mut(slab).enumerate().for_each(|(z, out)| {
        for (col, f) in out.iter_mut().enumerate() {
            *f |= zbits[col * nz + z];
        }
    });
    flags
}

/// Crossing flags along one line of `n` cells on `axis`, written through `write(i, bits)`.
fn line_flags(
    n: usize,
    above: impl Fn(usize) -> bool,
    axis: usize,
    mut write: impl FnMut(usize, u16),
) {
    let s: Vec<bool> = (0..n).map(&above).collect();
    let bits = |count: u32, dir: usize| -> u16 {
        let mut b = 0;
        if count > 0 {
            b |= 1 << dir;
        }
        if count % 2 == 1 {
            b |= 1 << (8 + dir);
        }
        b
    };
    // Towards +axis: rising edges among (s_i, s_{i+1}), (s_{i+1}, s_{i+2}), …
    let mut count = 0u32;
    for i in (0..n).rev() {
        if i + 1 < n && !s[i] && s[i + 1] {
            count += 1;
        }
        write(i, bits(count, 2 * axis));
    }
    // Towards −axis.
    let mut count = 0u32;
    for i in 0..n {
        if i > 0 && !s[i] && s[i - 1] {
            count += 1;
        }
        write(i, bits(count, 2 * axis + 1));
    }
}

/// Where particle `j` of a filled cell sits, in cell units: a regular sub-lattice when the count is a
/// cube (1, 8, 27, …), otherwise a jitter seeded by the cell and slot.
fn slot_offset(ppc: u32, cell: u64, j: u32) -> Vec3 {
    let m = (ppc as f64).cbrt().round() as u32;
    if m * m * m == ppc {
        let (a, b, c) = (j % m, (j / m) % m, j / (m * m));
        return (Vec3::new(a as f32, b as f32, c as f32) + 0.5) / m as f32;
    }
    let h = splitmix64(cell.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64));
    let unit = |bits: u64| ((bits & 0x1F_FFFF) as f32 + 0.5) / (1u64 << 21) as f32;
    Vec3::new(unit(h), unit(h >> 21), unit(h >> 42))
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Points per k-d tree leaf.
const LEAF: usize = 16;

/// A k-d tree over points, stored as a permutation: the median of each range is its node, split
/// along the range's widest axis. Every range keeps the tight bounding box of its points, which
/// prunes far better than split planes when the query is far from all points (the middle of a
/// hollow object, where every surface point is at about the same distance).
struct KdTree<'a> {
    points: &'a [Vec3],
    order: Vec<u32>,
    /// Bounding box of each range, at [`range_key`].
    boxes: Vec<(Vec3, Vec3)>,
}

/// The slot of range [lo, hi): its median for a node, its first position for a leaf. Distinct for
/// all ranges of one tree, since a node's median lies in neither of its children.
fn range_key(lo: usize, hi: usize) -> usize {
    if hi - lo <= LEAF { lo } else { lo + (hi - lo) / 2 }
}

impl<'a> KdTree<'a> {
    fn build(points: &'a [Vec3]) -> Self {
        let n = points.len();
        let mut tree = Self {
            points,
            order: (0..n as u32).collect(),
            boxes: vec![(Vec3::ZERO, Vec3::ZERO); n],
        };
        tree.split(0, n);
        tree
    }

    fn split(&mut self, lo: usize, hi: usize) {
        if lo >= hi {
            return;
        }
        let points = self.points;
        let first = points[self.order[lo] as usize];
        let (bmin, bmax) = self.order[lo..hi].iter().fold((first, first), |(a, b), &i| {
            let p = points[i as usize];
            (a.min(p), b.max(p))
        });
        self.boxes[range_key(lo, hi)] = (bmin, bmax);
        if hi - lo <= LEAF {
            return;
        }
        let ext = bmax - bmin;
        let a = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = lo + (hi - lo) / 2;
        // Ties broken by index make the permutation, and so every answer, deterministic.
        self.order[lo..hi].select_nth_unstable_by(mid - lo, |&i, &j| {
            points[i as usize][a].total_cmp(&points[j as usize][a]).then(i.cmp(&j))
        });
        self.split(lo, mid);
        self.split(mid + 1, hi);
    }

    /// Index of the nearest point; equal distances go to the lower index. `hint`, any point index,
    /// only speeds the search up (a good first bound); the answer does not depend on it.
    fn nearest(&self, q: Vec3, hint: Option<usize>) -> usize {
        let mut best = (f32::INFINITY, u32::MAX);
        if let Some(h) = hint {
            self.consider(h as u32, q, &mut best);
        }
        self.search(0, self.order.len(), q, &mut best);
        best.1 as usize
    }

    fn gap2(&self, lo: usize, hi: usize, q: Vec3) -> f32 {
        if lo >= hi {
            return f32::INFINITY;
        }
        let (bmin, bmax) = self.boxes[range_key(lo, hi)];
        (bmin - q).max(q - bmax).max(Vec3::ZERO).length_squared()
    }

    fn consider(&self, i: u32, q: Vec3, best: &mut (f32, u32)) {
        let d = (self.points[i as usize] - q).length_squared();
        if d < best.0 || (d == best.0 && i < best.1) {
            *best = (d, i);
        }
    }

    fn search(&self, lo: usize, hi: usize, q: Vec3, best: &mut (f32, u32)) {
        // Strictly farther only, so an equally near point with a lower index is still found.
        if self.gap2(lo, hi, q) > best.0 {
            return;
        }
        if hi - lo <= LEAF {
            for &i in &self.order[lo..hi] {
                self.consider(i, q, best);
            }
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let node = self.order[mid];
        self.consider(node, q, best);
        // The child whose box is nearer first: it tightens the bound soonest.
        if self.gap2(lo, mid, q) <= self.gap2(mid + 1, hi, q) {
            self.search(lo, mid, q, best);
            self.search(mid + 1, hi, q, best);
        } else {
            self.search(mid + 1, hi, q, best);
            self.search(lo, mid, q, best);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Fibonacci sphere of n points.
    fn sphere(n: usize, radius: f32) -> Vec<Vec3> {
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                let r = (1.0 - y * y).sqrt();
                let t = golden * i as f32;
                radius * Vec3::new(r * t.cos(), y, r * t.sin())
            })
            .collect()
    }

    /// The six faces of the cube [−h, h]³ as a lattice of spacing `step`.
    fn cube_surface(h: f32, step: f32) -> Vec<Vec3> {
        let n = (2.0 * h / step).round() as i32;
        let mut pts = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                for k in 0..=n {
                    let on_face = [i, j, k].iter().any(|&c| c == 0 || c == n);
                    if on_face {
                        pts.push(Vec3::new(i as f32, j as f32, k as f32) * step - h);
                    }
                }
            }
        }
        pts
    }

    /// The exact field at `p`, by brute force.
    fn field_at(p: Vec3, pts: &[Vec3], sigma: f32, opacity: f32) -> f32 {
        pts.iter()
            .map(|&x| opacity * (-0.5 * (p - x).length_squared() / (sigma * sigma)).exp())
            .sum()
    }

    /// Where the field, walked outwards from the centre along `dir`, first exceeds `th`.
    fn inner_surface(pts: &[Vec3], sigma: f32, opacity: f32, th: f32, dir: Vec3) -> f32 {
        let mut r = 0.0;
        while field_at(r * dir, pts, sigma, opacity) <= th {
            r += 1e-4;
        }
        r
    }

    #[test]
    fn hollow_sphere_gets_its_interior_and_nothing_outside() {
        let (sigma, opacity, th) = (0.05, 0.9, 1.0);
        let pts = sphere(4000, 1.0);
        let cov = vec![Covariance::isotropic(sigma); pts.len()];
        let op = vec![opacity; pts.len()];
        let o = FillOptions {
            grid_resolution: GridResolution::CellsPerAxis(64),
            search_threshold: th,
            density_threshold: 4.0,
            ..Default::default()
        };
        let f = fill(&pts, &cov, &op, &o).unwrap();
        let dx = f.grid.cell_size;
        assert!((dx - 2.0 / 60.0).abs() < 1e-5, "{dx}");
        // The inner surface of the thresholded shell, averaged over a few directions.
        let dirs = [
            Vec3::X,
            Vec3::Y,
            Vec3::Z,
            Vec3::ONE.normalize(),
            Vec3::new(1.0, -2.0, 0.5).normalize(),
        ];
        let r_in = dirs.iter().map(|&d| inner_surface(&pts, sigma, opacity, th, d)).sum::<f32>()
            / dirs.len() as f32;
        assert!(r_in > 0.85 && r_in < 0.95, "{r_in}");
        let expected = 4.0 / 3.0 * std::f32::consts::PI * r_in.powi(3) / dx.powi(3);
        let got = f.interior as f32;
        assert!((got / expected - 1.0).abs() < 0.1, "interior {got} vs expected {expected}");
        // Interior particles lie inside the shell; none at all lies outside it.
        for p in &f.positions[f.dense..] {
            assert!(p.length() < r_in + 1.5 * dx, "{p}");
        }
        for p in &f.positions {
            assert!(p.length() < 1.0 + 3.0 * sigma, "{p}");
        }
        // The dense pass topped up shell cells only.
        assert!(f.dense > 0);
        for p in &f.positions[..f.dense] {
            assert!((p.length() - 1.0).abs() < 3.0 * sigma, "{p}");
        }
        assert!((f.radius - (3.0 * dx.powi(3) / (4.0 * std::f32::consts::PI)).cbrt()).abs() < 1e-7);
    }

    #[test]
    fn cube_surface_is_filled_solid() {
        let (sigma, step) = (0.04, 0.04);
        let pts = cube_surface(0.5, step);
        let cov = vec![Covariance::isotropic(sigma); pts.len()];
        let op = vec![0.8; pts.len()];
        let o = FillOptions {
            grid_resolution: GridResolution::CellSize(0.05),
            search_threshold: 1.0,
            density_threshold: f32::INFINITY,
            particles_per_cell: 8,
            exclude_direction: None,
            ..Default::default()
        };
        let f = fill(&pts, &cov, &op, &o).unwrap();
        assert_eq!(f.dense, 0);
        assert_eq!(f.interior % 8, 0);
        // Every cell well inside is filled with its 8 sub-lattice particles.
        let inner = 0.5 - 3.0 * sigma - 0.05;
        let dx = f.grid.cell_size;
        let mut per_cell = std::collections::HashMap::new();
        for p in &f.positions {
            assert!(p.abs().max_element() < 0.5, "{p}");
            let c = ((*p - f.grid.origin) / dx).floor().as_ivec3();
            *per_cell.entry(c).or_insert(0) += 1;
        }
        assert!(per_cell.values().all(|&n| n == 8));
        // Cells whose centres lie inside the thresholded surface, and those well inside it.
        let depth = inner_surface(&pts, sigma, 0.8, 1.0, Vec3::X);
        let (mut want_deep, mut want_all) = (0, 0);
        for i in 0..f.grid.dims[0] {
            for j in 0..f.grid.dims[1] {
                for k in 0..f.grid.dims[2] {
                    let r = f.grid.cell_center(i, j, k).abs().max_element();
                    want_deep += (r < inner) as usize;
                    want_all += (r < depth) as usize;
                }
            }
        }
        let deep = per_cell
            .keys()
            .filter(|c| (f.grid.origin + (c.as_vec3() + 0.5) * dx).abs().max_element() < inner)
            .count();
        assert!(want_deep > 500, "{want_deep}");
        assert_eq!(deep, want_deep, "some deep cells were left empty");
        // Edges and corners, where two or three faces add up, may lose a few cells.
        let got = per_cell.len() as f32;
        assert!((got / want_all as f32 - 1.0).abs() < 0.1, "{got} cells vs {want_all}");
    }

    #[test]
    fn degenerate_covariances_do_bounded_work_and_nan_is_an_error() {
        let pts = sphere(500, 1.0);
        let n = pts.len();
        let mut cov = vec![Covariance::isotropic(0.05); n];
        for (i, c) in cov.iter_mut().enumerate() {
            *c = match i % 4 {
                0 => Covariance::default(),
                1 => Covariance::isotropic(1e6),
                2 => Covariance::new(1e12, 0.0, 0.0, 0.0, 0.0, 0.0),
                _ => Covariance::new(1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
            };
        }
        let op = vec![1.0; n];
        let o = FillOptions { max_particles: usize::MAX, ..Default::default() };
        let f = fill(&pts, &cov, &op, &o).unwrap();
        let cap = (2 * o.max_kernel_cells as u64 + 1).pow(3);
        assert!(f.kernel_evaluations <= n as u64 * cap, "{}", f.kernel_evaluations);
        assert!(f.kernel_evaluations > 0);
        // A huge grid request is refused up front, not allocated.
        let huge =
            FillOptions { grid_resolution: GridResolution::CellSize(1e-6), ..Default::default() };
        assert!(matches!(fill(&pts, &cov, &op, &huge), Err(FillError::GridTooLarge { .. })));

        let mut bad = cov.clone();
        bad[7].0[2] = f32::NAN;
        let err = fill(&pts, &bad, &op, &o).unwrap_err();
        assert_eq!(err, FillError::NonFinite { index: 7, what: "covariance" });
        let mut bad_p = pts.clone();
        bad_p[3].y = f32::NAN;
        assert!(matches!(fill(&bad_p, &cov, &op, &o), Err(FillError::NonFinite { index: 3, .. })));
        let mut bad_o = op.clone();
        bad_o[0] = f32::NAN;
        assert!(matches!(fill(&pts, &cov, &bad_o, &o), Err(FillError::NonFinite { index: 0, .. })));
        assert_eq!(fill(&[], &[], &[], &o), Err(FillError::Empty));
        let flat = vec![Vec3::ONE; 4];
        let c4 = vec![Covariance::isotropic(0.1); 4];
        assert_eq!(fill(&flat, &c4, &[1.0; 4], &o), Err(FillError::Degenerate));
    }

    #[test]
    fn too_many_particles_is_an_error_with_the_count() {
        let pts = sphere(2000, 1.0);
        let cov = vec![Covariance::isotropic(0.06); pts.len()];
        let op = vec![0.9; pts.len()];
        let o = FillOptions { search_threshold: 1.0, ..Default::default() };
        let full = fill(&pts, &cov, &op, &o).unwrap();
        let total = full.positions.len();
        assert!(total > 1000);
        let err = fill(&pts, &cov, &op, &FillOptions { max_particles: total - 1, ..o.clone() });
        assert_eq!(err, Err(FillError::TooManyParticles { needed: total, max: total - 1 }));
        assert!(fill(&pts, &cov, &op, &FillOptions { max_particles: total, ..o }).is_ok());
    }

    #[test]
    fn nearest_gaussian_matches_brute_force() {
        // Scattered points with some exact duplicates, to exercise ties.
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = splitmix64(seed);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut pts: Vec<Vec3> =
            (0..3000).map(|_| Vec3::new(rnd(), rnd(), rnd()) * 2.0 - 1.0).collect();
        for i in 0..50 {
            pts[2000 + i] = pts[i];
        }
        let tree = KdTree::build(&pts);
        let queries: Vec<Vec3> = (0..2000)
            .map(|_| Vec3::new(rnd(), rnd(), rnd()) * 2.4 - 1.2)
            .chain(pts[..60].iter().copied())
            .collect();
        for q in queries {
            let mut best = (f32::INFINITY, usize::MAX);
            for (i, p) in pts.iter().enumerate() {
                let d = (*p - q).length_squared();
                if d < best.0 || (d == best.0 && i < best.1) {
                    best = (d, i);
                }
            }
            assert_eq!(tree.nearest(q, None), best.1, "query {q}");
            // A hint changes nothing but speed.
            assert_eq!(tree.nearest(q, Some(best.1 ^ 1)), best.1, "query {q}");
            assert_eq!(tree.nearest(q, Some(best.1)), best.1, "query {q}");
        }

        // And through fill: every filled particle names its nearest Gaussian.
        let shell = sphere(1500, 1.0);
        let cov = vec![Covariance::isotropic(0.07); shell.len()];
        let f = fill(
            &shell,
            &cov,
            &vec![0.9; shell.len()],
            &FillOptions {
                grid_resolution: GridResolution::CellsPerAxis(24),
                search_threshold: 1.0,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(f.interior > 100);
        for (p, &n) in f.positions.iter().zip(&f.nearest) {
            let d = (shell[n] - *p).length_squared();
            assert!(shell.iter().all(|s| (*s - *p).length_squared() >= d));
        }
    }

    #[test]
    fn same_output_for_one_and_two_threads() {
        let mut pts = sphere(3000, 1.0);
        pts.extend(cube_surface(0.4, 0.05).into_iter().map(|p| p + Vec3::new(0.2, 0.0, 0.1)));
        let cov: Vec<Covariance> = (0..pts.len())
            .map(|i| {
                let r = glam::Mat3::from_rotation_z(i as f32 * 0.37)
                    * glam::Mat3::from_rotation_x(i as f32);
                Covariance::from_scale_rotation(Vec3::new(0.02, 0.05, 0.08), r)
            })
            .collect();
        let op: Vec<f32> =
            (0..pts.len()).map(|i| 0.3 + 0.7 * ((i * 7919) % 100) as f32 / 100.0).collect();
        let o = FillOptions {
            grid_resolution: GridResolution::CellsPerAxis(48),
            search_threshold: 0.5,
            density_threshold: 2.0,
            particles_per_cell: 3,
            ..Default::default()
        };
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fill(&pts, &cov, &op, &o).unwrap())
        };
        let (a, b) = (run(1), run(2));
        assert!(a.positions.len() > 100);
        assert_eq!(a, b);
        let bits = |f: &Filled| {
            f.positions.iter().map(|p| p.to_array().map(f32::to_bits)).collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        // Non-cube counts use the seeded jitter: inside their cells, not all at the centre.
        let dx = a.grid.cell_size;
        let centred = a.positions.iter().filter(|p| {
            let o = (**p - a.grid.origin) / dx;
            (o - o.floor() - 0.5).abs().max_element() < 1e-4
        });
        assert!(centred.count() < a.positions.len() / 10);
    }

    #[test]
    fn boundary_limits_the_fill_and_its_field() {
        let pts = sphere(4000, 1.0);
        let cov = vec![Covariance::isotropic(0.05); pts.len()];
        let op = vec![0.9; pts.len()];
        // The upper half only: rays leaving through the cut have nothing to hit.
        let b = Aabb { min: Vec3::new(-1.2, -1.2, 0.0), max: Vec3::splat(1.2) };
        let o = FillOptions {
            boundary: Some(b),
            grid_resolution: GridResolution::CellsPerAxis(48),
            search_threshold: 1.0,
            density_threshold: f32::INFINITY,
            exclude_direction: Some(AxisDirection::NegZ),
            ..Default::default()
        };
        let f = fill(&pts, &cov, &op, &o).unwrap();
        assert_eq!(f.grid.origin, b.min);
        assert_eq!(f.grid.dims, [48, 48, 24]);
        assert!(f.interior > 1000);
        assert!(f.positions.iter().all(|p| p.z > 0.0 && p.length() < 1.0));
        let away = Aabb { min: Vec3::splat(5.0), max: Vec3::splat(6.0) };
        assert!(matches!(
            fill(&pts, &cov, &op, &FillOptions { boundary: Some(away), ..o }),
            Err(FillError::EmptyRegion(_))
        ));
        assert_eq!(AxisDirection::from_official(-1), None);
        assert_eq!(AxisDirection::from_official(4), Some(AxisDirection::PosZ));
        assert_eq!(AxisDirection::from_official(6), None);
    }
}
