//! The CPU reference rasteriser (tile-based EWA splatting, 3DGS conventions).
//!
//! It follows the 3DGS CUDA forward pass (`preprocessCUDA` and `renderCUDA`) step by step, with the
//! Jacobian clamp of gsplat for off-centre principal points. Three stages:
//!
//! 1. per Gaussian, in parallel: cull, project, EWA 2D covariance, conic, radius, tile rectangle and
//!    colour from SH, into a compact array of splats (input order kept);
//! 2. binning: every splat is listed in each 16×16 tile of its rectangle (count, prefix sum,
//!    scatter), and each tile's list is sorted by (depth, index);
//! 3. per tile, in parallel: front-to-back alpha blending of its own pixels.
//!
//! Every pixel sees the same operations in the same order whatever the thread count, so the output
//! is bitwise deterministic.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::{Camera, Image, sh};
use crate::scene::Covariance;

/// Tile side in pixels (3DGS `BLOCK_X`, `BLOCK_Y`).
pub const TILE_SIZE: u32 = 16;
pub(crate) const TILE_PIXELS: usize = (TILE_SIZE * TILE_SIZE) as usize;

/// Smallest α that is blended (3DGS `renderCUDA`).
pub(crate) const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Largest α, so a single Gaussian never makes a pixel fully opaque (3DGS).
pub(crate) const ALPHA_MAX: f32 = 0.99;
/// A pixel stops before the Gaussian that would take its transmittance below this (3DGS).
pub(crate) const T_MIN: f32 = 0.0001;
/// Low-pass dilation added to the 2D covariance's diagonal (3DGS `computeCov2D`).
pub(crate) const DILATION: f32 = 0.3;

/// What the rasteriser needs per Gaussian. All slices have one entry per Gaussian.
///
/// The lengths must agree (see [`SplatInput::check`]): `positions`, `covariances`, `opacities` and
/// `view_rotations` hold `n` entries and `sh` holds `n · (sh_degree + 1)² · 3`. [`rasterize`]
/// checks this in debug builds; in release builds it renders the first `n` Gaussians, `n` the
/// shortest count the slices agree on, and never reads out of bounds.
#[derive(Debug, Clone, Copy)]
pub struct SplatInput<'a> {
    /// Centres, world frame.
    pub positions: &'a [Vec3],
    /// World covariances (after any deformation, paper Eq. 8).
    pub covariances: &'a [Covariance],
    /// Activated opacities in [0, 1].
    pub opacities: &'a [f32],
    /// SH degree of `sh`.
    pub sh_degree: u32,
    /// SH coefficients, layout of [`crate::scene::GaussianScene::sh`].
    pub sh: &'a [f32],
    /// Optional per-Gaussian rotation R; the SH are evaluated at d' = Rᵀ d, d the unit view direction
    /// from the camera centre to the Gaussian (paper Eq. 9).
    pub view_rotations: Option<&'a [Mat3]>,
}

impl SplatInput<'_> {
    /// SH values per Gaussian, `(sh_degree + 1)² · 3`, saturating for absurd degrees.
    fn sh_stride(&self) -> usize {
        let k = (self.sh_degree as usize).saturating_add(1);
        k.saturating_mul(k).saturating_mul(3)
    }

    /// The number of Gaussians every slice holds an entry for.
    pub fn len(&self) -> usize {
        let mut n = self.positions.len().min(self.covariances.len()).min(self.opacities.len());
        n = n.min(self.sh.len() / self.sh_stride());
        if let Some(r) = self.view_rotations {
            n = n.min(r.len());
        }
        n
    }

    /// True when there is nothing to render.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that the slice lengths agree and that the SH degree is at most 3.
    pub fn check(&self) -> Result<(), String> {
        let n = self.positions.len();
        if self.sh_degree > crate::scene::MAX_SH_DEGREE {
            return Err(format!("SH degree {} is above 3", self.sh_degree));
        }
        let bad = |what: &str, got: usize, want: usize| {
            Err(format!("{what} has {got} entries, expected {want} (one per position)"))
        };
        if self.covariances.len() != n {
            return bad("covariances", self.covariances.len(), n);
        }
        if self.opacities.len() != n {
            return bad("opacities", self.opacities.len(), n);
        }
        if Some(self.sh.len()) != n.checked_mul(self.sh_stride()) {
            return bad("sh", self.sh.len(), n * self.sh_stride());
        }
        if let Some(r) = self.view_rotations
            && r.len() != n
        {
            return bad("view_rotations", r.len(), n);
        }
        Ok(())
    }
}

/// A scene as it was trained, ready to splat: the activated covariances and opacities that
/// [`SplatInput`] borrows, computed once. `SceneSplats::new(&scene).input()`.
#[derive(Debug, Clone)]
pub struct SceneSplats<'a> {
    scene: &'a crate::scene::GaussianScene,
    covariances: Vec<Covariance>,
    opacities: Vec<f32>,
}

impl<'a> SceneSplats<'a> {
    pub fn new(scene: &'a crate::scene::GaussianScene) -> Self {
        Self { scene, covariances: scene.covariances(), opacities: scene.opacities() }
    }

    /// The rasteriser's input: the scene's Gaussians, undeformed.
    pub fn input(&self) -> SplatInput<'_> {
        SplatInput {
            positions: &self.scene.positions,
            covariances: &self.covariances,
            opacities: &self.opacities,
            sh_degree: self.scene.sh_degree,
            sh: &self.scene.sh,
            view_rotations: None,
        }
    }
}

/// Rasteriser settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Colour behind everything, blended with the final transmittance.
    pub background: Vec3,
    /// Gaussians with view-space depth ≤ this are culled (3DGS: 0.2).
    pub near_plane: f32,
    /// Evaluate SH only up to this degree (None: the input's degree).
    pub max_sh_degree: Option<u32>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { background: Vec3::ZERO, near_plane: 0.2, max_sh_degree: None }
    }
}

/// Counts from one render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RenderStats {
    /// Gaussians in the input (the shortest consistent count, see [`SplatInput`]).
    pub gaussians: usize,
    /// Gaussians that survived culling and touch at least one tile.
    pub visible: usize,
    /// Gaussians culled because a position, covariance or opacity was not finite, or because their
    /// colour was not (colour is only evaluated for Gaussians that are otherwise visible).
    pub non_finite: usize,
    /// Tile–Gaussian pairs, the length of all tile lists together.
    pub tile_gaussian_pairs: usize,
}

/// Renders the Gaussians seen by `camera` as 3DGS does: RGBA with colour C + T·background and
/// alpha 1 − T, T the transmittance left after front-to-back blending.
pub fn rasterize(input: &SplatInput, camera: &Camera, options: &RenderOptions) -> Image {
    rasterize_with_stats(input, camera, options).0
}

/// Renders the Gaussians seen by `camera` and reports what it did.
pub fn rasterize_with_stats(
    input: &SplatInput,
    camera: &Camera,
    options: &RenderOptions,
) -> (Image, RenderStats) {
    debug_assert_eq!(input.check(), Ok(()), "inconsistent SplatInput");
    let grid = TileGrid::new(camera.width, camera.height);
    let (splats, non_finite) = preprocess(input, camera, options, &grid);
    let bins = bin(&splats, &grid);
    let stats = RenderStats {
        gaussians: input.len(),
        visible: splats.len(),
        non_finite,
        tile_gaussian_pairs: bins.keys.len(),
    };
    (render_tiles(&splats.gaussians, bins, &grid, camera, options.background), stats)
}

/// The 16×16 tile grid covering the image (3DGS `tile_grid`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct TileGrid {
    pub(crate) width: u32,
    pub(crate) height: u32,
    /// Tiles across and down, rounded up.
    pub(crate) nx: u32,
    pub(crate) ny: u32,
}

impl TileGrid {
    pub(crate) fn new(width: u32, height: u32) -> Self {
        Self { width, height, nx: width.div_ceil(TILE_SIZE), ny: height.div_ceil(TILE_SIZE) }
    }

    pub(crate) fn len(&self) -> usize {
        self.nx as usize * self.ny as usize
    }

    /// 3DGS `getRect`: the tiles of the square of half side `radius` around (x, y), with the
    /// same float arithmetic and truncation.
    pub(crate) fn rect(&self, x: f32, y: f32, radius: f32) -> [u32; 4] {
        let tile = TILE_SIZE as f32;
        let lo = |p: f32, n: u32| (((p - radius) / tile) as i32).max(0).min(n as i32) as u32;
        let hi = |p: f32, n: u32| {
            (((p + radius + tile - 1.0) / tile) as i32).max(0).min(n as i32) as u32
        };
        let (x0, y0) = (lo(x, self.nx), lo(y, self.ny));
        // Never below the lower bound, even where huge centres absorb the radius.
        [x0, y0, hi(x, self.nx).max(x0), hi(y, self.ny).max(y0)]
    }
}

/// A projected Gaussian, everything the blending loop reads.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Splat {
    /// 3DGS `point_image`: the projected centre minus half a pixel, so pixel (px, py) is at offset
    /// (x − px, y − py) from it (`ndc2Pix`).
    x: f32,
    y: f32,
    /// Inverse of the dilated 2D covariance, [a b; b c].
    conic_a: f32,
    conic_b: f32,
    conic_c: f32,
    opacity: f32,
    rgb: [f32; 3],
    /// exp is only evaluated where power ≥ this; below it α < 1/255 for sure.
    power_min: f32,
    /// Half extents in pixels of a box outside which α < 1/255 for sure (infinite: whole tile).
    reach_x: f32,
    reach_y: f32,
}

/// Splats with what binning needs, in input order.
struct Projected {
    gaussians: Vec<Splat>,
    depths: Vec<f32>,
    /// Tile rectangles [x0, y0, x1, y1), exclusive upper bounds (3DGS `getRect`).
    rects: Vec<[u32; 4]>,
}

impl Projected {
    fn len(&self) -> usize {
        self.gaussians.len()
    }
}

/// One Gaussian's result of stage 1.
struct Projection {
    splat: Splat,
    depth: f32,
    rect: [u32; 4],
}

/// Why a Gaussian was dropped.
enum Cull {
    /// Outside the view or negligible: a normal outcome.
    Invisible,
    /// A NaN or infinity in its data.
    NonFinite,
}

/// A camera's constants of the EWA projection, shared with the training rasteriser.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ViewProjection {
    pub(crate) rotation: Mat3,
    pub(crate) translation: Vec3,
    pub(crate) position: Vec3,
    pub(crate) fx: f32,
    pub(crate) fy: f32,
    pub(crate) cx: f32,
    pub(crate) cy: f32,
    /// Bounds of t.x/t.z and t.y/t.z for the Jacobian (gsplat `persp_proj`).
    pub(crate) lim_x_neg: f32,
    pub(crate) lim_x_pos: f32,
    pub(crate) lim_y_neg: f32,
    pub(crate) lim_y_pos: f32,
}

impl ViewProjection {
    pub(crate) fn new(camera: &Camera) -> Self {
        let (w, h) = (camera.width as f32, camera.height as f32);
        let tan_fovx = 0.5 * w / camera.fx;
        let tan_fovy = 0.5 * h / camera.fy;
        Self {
            rotation: camera.rotation,
            translation: camera.translation,
            position: camera.position(),
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            lim_x_neg: camera.cx / camera.fx + 0.3 * tan_fovx,
            lim_x_pos: (w - camera.cx) / camera.fx + 0.3 * tan_fovx,
            lim_y_neg: camera.cy / camera.fy + 0.3 * tan_fovy,
            lim_y_pos: (h - camera.cy) / camera.fy + 0.3 * tan_fovy,
        }
    }
}

/// Per-camera constants of the projection.
struct Projector {
    view: ViewProjection,
    near_plane: f32,
    sh_degree: u32,
    grid: TileGrid,
}

impl Projector {
    fn new(camera: &Camera, options: &RenderOptions, input: &SplatInput, grid: &TileGrid) -> Self {
        let sh_degree = input.sh_degree.min(options.max_sh_degree.unwrap_or(u32::MAX)).min(3);
        Self {
            view: ViewProjection::new(camera),
            near_plane: options.near_plane,
            sh_degree,
            grid: *grid,
        }
    }

    /// 3DGS `preprocessCUDA` for one Gaussian. Every test is written so that NaN fails it.
    fn project(
        &self,
        p: Vec3,
        cov: &Covariance,
        opacity: f32,
        sh: &[f32],
        view_rotation: Option<&Mat3>,
    ) -> Result<Projection, Cull> {
        let t = self.view.rotation * p + self.view.translation;
        if !(t.is_finite() && opacity.is_finite() && cov.is_finite()) {
            return Err(Cull::NonFinite);
        }
        // Near culling (3DGS `in_frustum`); a NaN near plane culls everything.
        let in_front = t.z > self.near_plane;
        // α ≤ opacity everywhere, so a Gaussian below the blending threshold never shows.
        let can_show = opacity >= ALPHA_MIN;
        if !(in_front && can_show) {
            return Err(Cull::Invisible);
        }

        // EWA splatting (Zwicker et al. 2002, 3DGS Eq. 5): Σ' = J W Σ Wᵀ Jᵀ, with the mean's
        // x/z, y/z clamped before forming J so off-screen Gaussians do not blow up.
        let txtz = (t.x / t.z).max(-self.view.lim_x_neg).min(self.view.lim_x_pos);
        let tytz = (t.y / t.z).max(-self.view.lim_y_neg).min(self.view.lim_y_pos);
        let (tx, ty) = (txtz * t.z, tytz * t.z);
        let tz2 = t.z * t.z;
        // Rows of the 2×3 matrix J·W (the third row of J is zero).
        let j0 = Vec3::new(self.view.fx / t.z, 0.0, -(self.view.fx * tx) / tz2);
        let j1 = Vec3::new(0.0, self.view.fy / t.z, -(self.view.fy * ty) / tz2);
        let wt = self.view.rotation.transpose();
        let (m0, m1) = (wt * j0, wt * j1);
        let s = cov.to_mat3();
        let (s0, s1) = (s * m0, s * m1);
        let cov_xx = m0.dot(s0) + DILATION;
        let cov_xy = m0.dot(s1);
        let cov_yy = m1.dot(s1) + DILATION;

        // Conic and radius (3DGS `preprocessCUDA`).
        let det = cov_xx * cov_yy - cov_xy * cov_xy;
        if det.is_nan() {
            return Err(Cull::NonFinite);
        }
        if det <= 0.0 {
            return Err(Cull::Invisible);
        }
        let det_inv = 1.0 / det;
        let (conic_a, conic_b, conic_c) = (cov_yy * det_inv, -cov_xy * det_inv, cov_xx * det_inv);
        let mid = 0.5 * (cov_xx + cov_yy);
        let lambda1 = mid + (mid * mid - det).max(0.1).sqrt();
        let lambda2 = mid - (mid * mid - det).max(0.1).sqrt();
        let radius = (3.0 * lambda1.max(lambda2).sqrt()).ceil();
        if !(radius.is_finite()
            && conic_a.is_finite()
            && conic_b.is_finite()
            && conic_c.is_finite())
        {
            return Err(Cull::NonFinite);
        }

        // Projected centre u = fx·x/z + cx, minus half a pixel as 3DGS `ndc2Pix` does.
        let x = self.view.fx * t.x / t.z + self.view.cx - 0.5;
        let y = self.view.fy * t.y / t.z + self.view.cy - 0.5;
        let rect = self.grid.rect(x, y, radius);
        if rect[0] == rect[2] || rect[1] == rect[3] {
            return Err(Cull::Invisible);
        }

        // Colour at the (optionally rotated) view direction (3DGS `computeColorFromSH`, paper Eq. 9).
        let mut dir = (p - self.view.position).normalize();
        if let Some(r) = view_rotation {
            dir = r.transpose() * dir;
        }
        let raw = sh::eval_sh(self.sh_degree, sh, dir);
        if !raw.is_finite() {
            return Err(Cull::NonFinite);
        }
        let rgb = (raw + 0.5).max(Vec3::ZERO);

        let power_min = (ALPHA_MIN / opacity).ln() - 0.01;
        let (reach_x, reach_y) = reach(conic_a, conic_b, conic_c, opacity);
        let splat = Splat {
            x,
            y,
            conic_a,
            conic_b,
            conic_c,
            opacity,
            rgb: rgb.to_array(),
            power_min,
            reach_x,
            reach_y,
        };
        Ok(Projection { splat, depth: t.z, rect })
    }
}

/// Half extents of a box that holds every pixel where the blending loop could compute α ≥ 1/255.
///
/// The ellipse power ≥ 1.05·(ln(1/(255·o)) − 1) bounds it: its box is exact in f64 from the f32
/// conic, and for a conic with condition number ≤ 1e4 the f32 evaluation of the power is within
/// 1% of the exact value (each term has relative error ≤ 4·2⁻²⁴, and the terms sum to at most
/// 4·cond·|power|), which that margin covers. Worse-conditioned conics get the whole tile.
pub(crate) fn reach(a: f32, b: f32, c: f32, opacity: f32) -> (f32, f32) {
    let (a, b, c) = (a as f64, b as f64, c as f64);
    let det = a * c - b * b;
    let mid = 0.5 * (a + c);
    let disc = (mid * mid - det).max(0.0).sqrt();
    let (l_max, l_min) = (mid + disc, mid - disc);
    if !(det > 0.0 && l_min > 0.0 && l_max <= 1e4 * l_min) {
        return (f32::INFINITY, f32::INFINITY);
    }
    let power = 1.05 * ((ALPHA_MIN as f64 / opacity as f64).ln() - 1.0);
    // dᵀ Q d ≤ s has |dx| ≤ √(s·c/det) and |dy| ≤ √(s·a/det).
    let s = -2.0 * power;
    (((s * c / det).sqrt() + 1.0) as f32, ((s * a / det).sqrt() + 1.0) as f32)
}

/// Stage 1: project every Gaussian, in parallel, keeping input order. Also counts non-finite ones.
fn preprocess(
    input: &SplatInput,
    camera: &Camera,
    options: &RenderOptions,
    grid: &TileGrid,
) -> (Projected, usize) {
    let n = input.len().min(u32::MAX as usize);
    let proj = Projector::new(camera, options, input, grid);
    let stride = input.sh_stride();
    let results: Vec<Result<Projection, Cull>> = (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            proj.project(
                input.positions[i],
                &input.covariances[i],
                input.opacities[i],
                &input.sh[i * stride..(i + 1) * stride],
                input.view_rotations.map(|r| &r[i]),
            )
        })
        .collect();
    let mut out = Projected { gaussians: Vec::new(), depths: Vec::new(), rects: Vec::new() };
    let mut non_finite = 0;
    for r in results {
        match r {
            Ok(p) => {
                out.gaussians.push(p.splat);
                out.depths.push(p.depth);
                out.rects.push(p.rect);
            }
            Err(Cull::NonFinite) => non_finite += 1,
            Err(Cull::Invisible) => {}
        }
    }
    (out, non_finite)
}

/// Tile lists: `keys[offsets[t]..offsets[t + 1]]` are tile t's splats.
pub(crate) struct Bins {
    pub(crate) offsets: Vec<usize>,
    /// (depth key << 32) | splat index; sorted per tile when rendered.
    pub(crate) keys: Vec<u64>,
}

/// A u32 whose unsigned order is the total order of the float (negative depths included).
pub(crate) fn depth_key(depth: f32) -> u32 {
    let bits = depth.to_bits();
    if bits & 0x8000_0000 != 0 { !bits } else { bits | 0x8000_0000 }
}

/// Stage 2: list every splat in each tile of its rectangle, by counting and a prefix sum.
fn bin(splats: &Projected, grid: &TileGrid) -> Bins {
    bin_rects(&splats.rects, &splats.depths, grid)
}

/// Splat `i` (tile rectangle `rects[i]`, depth `depths[i]`) listed in each tile of its rectangle.
pub(crate) fn bin_rects(rects: &[[u32; 4]], depths: &[f32], grid: &TileGrid) -> Bins {
    let nx = grid.nx as usize;
    let mut counts = vec![0usize; grid.len()];
    for r in rects {
        for ty in r[1] as usize..r[3] as usize {
            for c in &mut counts[ty * nx + r[0] as usize..ty * nx + r[2] as usize] {
                *c += 1;
            }
        }
    }
    let mut offsets = Vec::with_capacity(counts.len() + 1);
    let mut total = 0usize;
    offsets.push(0);
    for c in &mut counts {
        let start = total;
        total += *c;
        offsets.push(total);
        // From here on `counts` holds each tile's write cursor.
        *c = start;
    }
    let mut keys = vec![0u64; total];
    for (i, (r, &depth)) in rects.iter().zip(depths).enumerate() {
        let key = (depth_key(depth) as u64) << 32 | i as u64;
        for ty in r[1] as usize..r[3] as usize {
            for cursor in &mut counts[ty * nx + r[0] as usize..ty * nx + r[2] as usize] {
                keys[*cursor] = key;
                *cursor += 1;
            }
        }
    }
    Bins { offsets, keys }
}

/// Splits `keys` into each tile's list.
pub(crate) fn tile_lists<'a>(mut keys: &'a mut [u64], offsets: &[usize]) -> Vec<&'a mut [u64]> {
    let mut lists = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (list, rest) = std::mem::take(&mut keys).split_at_mut(w[1] - w[0]);
        lists.push(list);
        keys = rest;
    }
    lists
}

/// Stage 3: blend every tile in parallel into a tile-major buffer, then copy it into the image.
fn render_tiles(
    splats: &[Splat],
    mut bins: Bins,
    grid: &TileGrid,
    camera: &Camera,
    background: Vec3,
) -> Image {
    let mut tiles = vec![0.0f32; grid.len() * TILE_PIXELS * 4];
    let lists = tile_lists(&mut bins.keys, &bins.offsets);
    lists.into_par_iter().zip(tiles.par_chunks_mut(TILE_PIXELS * 4)).enumerate().for_each_init(
        Vec::new,
        |local: &mut Vec<Splat>, (t, (list, out))| {
            // 3DGS radix-sorts (tile, depth) stably, so equal depths keep index order; the keys are
            // unique, so an unstable sort gives that same order.
            list.sort_unstable();
            local.clear();
            local.extend(list.iter().map(|&k| splats[(k & 0xffff_ffff) as usize]));
            let tx = (t % grid.nx as usize) as u32;
            let ty = (t / grid.nx as usize) as u32;
            render_tile(local, grid, tx, ty, background, out);
        },
    );

    let mut img = Image::new(camera.width, camera.height);
    let w = camera.width as usize;
    if w == 0 {
        return img;
    }
    img.rgba.par_chunks_mut(w * 4).enumerate().for_each(|(y, row)| {
        let (ty, ly) = (y / TILE_SIZE as usize, y % TILE_SIZE as usize);
        for (tx, dst) in row.chunks_mut(TILE_SIZE as usize * 4).enumerate() {
            let tile = (ty * grid.nx as usize + tx) * TILE_PIXELS * 4;
            let src = tile + ly * TILE_SIZE as usize * 4;
            dst.copy_from_slice(&tiles[src..src + dst.len()]);
        }
    });
    img
}

/// 3DGS `renderCUDA` for one tile, Gaussian-major: each splat updates the pixels it can reach,
/// which gives every pixel the same front-to-back sequence as a per-pixel loop.
fn render_tile(
    list: &[Splat],
    grid: &TileGrid,
    tx: u32,
    ty: u32,
    background: Vec3,
    out: &mut [f32],
) {
    let x0 = tx * TILE_SIZE;
    let y0 = ty * TILE_SIZE;
    let x1 = (x0 + TILE_SIZE).min(grid.width);
    let y1 = (y0 + TILE_SIZE).min(grid.height);
    let side = TILE_SIZE as usize;

    let mut trans = [1.0f32; TILE_PIXELS];
    let mut color = [[0.0f32; 3]; TILE_PIXELS];
    let mut done = [false; TILE_PIXELS];
    let mut active = ((x1 - x0) * (y1 - y0)) as usize;

    for g in list {
        if active == 0 {
            break;
        }
        // Pixels of this tile inside the splat's reach box, as offsets from the tile corner.
        let bx0 = (g.x - g.reach_x).floor().max(x0 as f32) as u32 - x0;
        let bx1 = ((g.x + g.reach_x).ceil() + 1.0).min(x1 as f32).max(x0 as f32) as u32 - x0;
        let by0 = (g.y - g.reach_y).floor().max(y0 as f32) as u32 - y0;
        let by1 = ((g.y + g.reach_y).ceil() + 1.0).min(y1 as f32).max(y0 as f32) as u32 - y0;
        for ly in by0..by1 {
            let dy = g.y - (y0 + ly) as f32;
            let row = ly as usize * side;
            for lx in bx0..bx1 {
                let i = row + lx as usize;
                if done[i] {
                    continue;
                }
                let dx = g.x - (x0 + lx) as f32;
                let power =
                    -0.5 * (g.conic_a * dx * dx + g.conic_c * dy * dy) - g.conic_b * dx * dy;
                // power > 0 is skipped by 3DGS; power < power_min gives α < 1/255 anyway. Written
                // so that a NaN power is skipped too.
                if !(power <= 0.0 && power >= g.power_min) {
                    continue;
                }
                let alpha = (g.opacity * power.exp()).min(ALPHA_MAX);
                if alpha < ALPHA_MIN {
                    continue;
                }
                let t = trans[i];
                let test_t = t * (1.0 - alpha);
                if test_t < T_MIN {
                    done[i] = true;
                    active -= 1;
                    continue;
                }
                for (c, &rgb) in color[i].iter_mut().zip(&g.rgb) {
                    *c += rgb * alpha * t;
                }
                trans[i] = test_t;
            }
        }
    }

    let bg = background.to_array();
    for (i, px) in out.chunks_exact_mut(4).enumerate() {
        let t = trans[i];
        for c in 0..3 {
            px[c] = color[i][c] + t * bg[c];
        }
        px[3] = 1.0 - t;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// C0 of the reference, for writing colours as DC coefficients by hand.
    const C0: f64 = 0.28209479177387814;

    /// A small scene built by hand, in the layout `SplatInput` borrows.
    #[derive(Default, Clone)]
    struct Scene {
        positions: Vec<Vec3>,
        covariances: Vec<Covariance>,
        opacities: Vec<f32>,
        sh_degree: u32,
        sh: Vec<f32>,
        view_rotations: Option<Vec<Mat3>>,
    }

    impl Scene {
        fn with_degree(sh_degree: u32) -> Self {
            Self { sh_degree, ..Self::default() }
        }

        /// Adds a Gaussian whose DC term alone gives `rgb`; higher coefficients are zero.
        fn push(&mut self, p: Vec3, variance: f32, opacity: f32, rgb: [f64; 3]) -> &mut Self {
            let k = ((self.sh_degree + 1) * (self.sh_degree + 1)) as usize;
            let mut sh = vec![0.0f32; k * 3];
            for c in 0..3 {
                sh[c] = ((rgb[c] - 0.5) / C0) as f32;
            }
            self.push_sh(
                p,
                Covariance::new(variance, 0.0, 0.0, variance, 0.0, variance),
                opacity,
                &sh,
            )
        }

        fn push_sh(&mut self, p: Vec3, cov: Covariance, opacity: f32, sh: &[f32]) -> &mut Self {
            self.positions.push(p);
            self.covariances.push(cov);
            self.opacities.push(opacity);
            self.sh.extend_from_slice(sh);
            self
        }

        fn input(&self) -> SplatInput<'_> {
            SplatInput {
                positions: &self.positions,
                covariances: &self.covariances,
                opacities: &self.opacities,
                sh_degree: self.sh_degree,
                sh: &self.sh,
                view_rotations: self.view_rotations.as_deref(),
            }
        }

        /// The same Gaussians in reverse index order.
        fn reversed(&self) -> Self {
            let k = self.sh.len() / self.positions.len().max(1);
            let mut out = self.clone();
            out.positions.reverse();
            out.covariances.reverse();
            out.opacities.reverse();
            if let Some(r) = &mut out.view_rotations {
                r.reverse();
            }
            out.sh = self.sh.chunks(k).rev().flatten().copied().collect();
            out
        }
    }

    /// A camera at the origin looking along +z (identity extrinsics).
    fn camera(width: u32, height: u32, f: f32, cx: f32, cy: f32) -> Camera {
        Camera {
            rotation: Mat3::IDENTITY,
            translation: Vec3::ZERO,
            fx: f,
            fy: f,
            cx,
            cy,
            width,
            height,
        }
    }

    fn with_background(bg: [f32; 3]) -> RenderOptions {
        RenderOptions { background: Vec3::from_array(bg), ..RenderOptions::default() }
    }

    fn assert_close(got: f32, want: f64, tol: f64, what: &str) {
        assert!((got as f64 - want).abs() <= tol, "{what}: got {got}, want {want}");
    }

    /// Checks a pixel against α·c + (1 − α)·bg and alpha α.
    fn assert_single(img: &Image, px: (u32, u32), alpha: f64, rgb: [f64; 3], bg: [f32; 3]) {
        let p = img.pixel(px.0, px.1);
        for c in 0..3 {
            let want = alpha * rgb[c] + (1.0 - alpha) * bg[c] as f64;
            assert_close(p[c], want, 1e-5, &format!("pixel {px:?} channel {c}"));
        }
        assert_close(p[3], alpha, 1e-6, &format!("pixel {px:?} alpha"));
    }

    fn bits(img: &Image) -> Vec<u32> {
        img.rgba.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn isotropic_gaussian_peak_and_falloff() {
        // Centre projects to u = 32.5, v = 24.5: the centre of pixel (32, 24).
        let cam = camera(64, 48, 50.0, 32.5, 24.5);
        let (sigma, z, o) = (0.2f64, 5.0f64, 0.8f64);
        let rgb = [0.9, 0.5, 0.2];
        let bg = [0.1, 0.2, 0.3];
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, z as f32), (sigma * sigma) as f32, o as f32, rgb);
        let img = rasterize(&s.input(), &cam, &with_background(bg));
        // On the optical axis J = diag(f/z, f/z), so σ'² = (f·σ/z)² + 0.3.
        let var = (50.0 * sigma / z).powi(2) + 0.3;
        for (dx, dy) in [(0i32, 0i32), (1, 0), (-2, 0), (0, 2), (3, 4), (-1, -1), (4, -2)] {
            let alpha = o * (-0.5 * (dx * dx + dy * dy) as f64 / var).exp();
            assert!(alpha >= 1.0 / 255.0);
            assert_single(&img, ((32 + dx) as u32, (24 + dy) as u32), alpha, rgb, bg);
        }
        // The peak is opacity · colour over (1 − opacity) · background.
        assert_single(&img, (32, 24), o, rgb, bg);
        // Far away: the background, untouched.
        assert_eq!(img.pixel(0, 0), [0.1, 0.2, 0.3, 0.0]);
    }

    #[test]
    fn two_gaussians_blend_front_to_back() {
        let cam = camera(32, 32, 40.0, 16.5, 16.5);
        let bg = [0.2, 0.2, 0.2];
        let (o1, o2) = (0.6f64, 0.7f64);
        let (c1, c2) = ([0.9, 0.1, 0.1], [0.1, 0.1, 0.9]);
        let mut s = Scene::with_degree(0);
        // Index 0 is the back one: the order must come from depth, not from the arrays.
        s.push(Vec3::new(0.0, 0.0, 8.0), 0.04, o2 as f32, c2);
        s.push(Vec3::new(0.0, 0.0, 4.0), 0.01, o1 as f32, c1);
        let img = rasterize(&s.input(), &cam, &with_background(bg));
        let p = img.pixel(16, 16);
        for c in 0..3 {
            let want = o1 * c1[c] + o2 * (1.0 - o1) * c2[c] + (1.0 - o1) * (1.0 - o2) * 0.2;
            assert_close(p[c], want, 1e-6, "front-to-back colour");
        }
        assert_close(p[3], 1.0 - (1.0 - o1) * (1.0 - o2), 1e-6, "alpha = 1 − T");

        // Swapping the index order changes nothing, bit for bit.
        let swapped = rasterize(&s.reversed().input(), &cam, &with_background(bg));
        assert_eq!(bits(&img), bits(&swapped));

        // Moving the blue one to the front changes the weights accordingly.
        s.positions.swap(0, 1);
        let img = rasterize(&s.input(), &cam, &with_background(bg));
        let p = img.pixel(16, 16);
        for c in 0..3 {
            let want = o2 * c2[c] + o1 * (1.0 - o2) * c1[c] + (1.0 - o1) * (1.0 - o2) * 0.2;
            assert_close(p[c], want, 1e-6, "swapped depths");
        }
    }

    #[test]
    fn equal_depths_are_ordered_by_index() {
        let cam = camera(32, 32, 40.0, 16.5, 16.5);
        let (oa, ob) = (0.5f64, 0.8f64);
        let (ca, cb) = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, 5.0), 0.01, oa as f32, ca);
        s.push(Vec3::new(0.0, 0.0, 5.0), 0.02, ob as f32, cb);
        let p = rasterize(&s.input(), &cam, &RenderOptions::default()).pixel(16, 16);
        assert_close(p[0], oa, 1e-6, "index 0 in front");
        assert_close(p[1], ob * (1.0 - oa), 1e-6, "index 1 behind");
        let p = rasterize(&s.reversed().input(), &cam, &RenderOptions::default()).pixel(16, 16);
        assert_close(p[1], ob, 1e-6, "index 0 in front after the swap");
        assert_close(p[0], oa * (1.0 - ob), 1e-6, "index 1 behind after the swap");
    }

    #[test]
    fn alpha_below_one_255th_is_skipped() {
        // f/z = 1, so σ'² = 3.7 + 0.3 = 4 pixels²; pixel 21 is 5 px right of the centre pixel 16.
        let cam = camera(32, 32, 20.0, 16.5, 16.5);
        let var = 4.0f64;
        let edge = (1.0 / 255.0) / (-0.5 * 25.0 / var).exp();
        for (factor, visible) in [(1.0 - 1e-3, false), (1.0 + 1e-3, true)] {
            let o = edge * factor;
            let mut s = Scene::with_degree(0);
            s.push(Vec3::new(0.0, 0.0, 20.0), 3.7, o as f32, [1.0, 1.0, 1.0]);
            let img = rasterize(&s.input(), &cam, &RenderOptions::default());
            let alpha = o * (-0.5 * 25.0 / var).exp();
            if visible {
                assert_single(&img, (21, 16), alpha, [1.0; 3], [0.0; 3]);
            } else {
                assert_eq!(img.pixel(21, 16), [0.0; 4], "α = {alpha} < 1/255 must be skipped");
            }
            // The centre gets α = opacity either way.
            assert_single(&img, (16, 16), o, [1.0; 3], [0.0; 3]);
        }
        // The same threshold at a Gaussian's centre: α = opacity.
        for (o, visible) in [(0.999 / 255.0, false), (1.001 / 255.0, true)] {
            let mut s = Scene::with_degree(0);
            s.push(Vec3::new(0.0, 0.0, 20.0), 3.7, o as f32, [1.0, 1.0, 1.0]);
            let p = rasterize(&s.input(), &cam, &RenderOptions::default()).pixel(16, 16);
            assert_eq!(p[3] > 0.0, visible, "opacity {o}");
        }
    }

    #[test]
    fn alpha_is_clamped_to_0_99() {
        let cam = camera(32, 32, 40.0, 16.5, 16.5);
        let bg = [0.0, 0.0, 1.0];
        for o in [1.0f32, 3.0] {
            let mut s = Scene::with_degree(0);
            s.push(Vec3::new(0.0, 0.0, 4.0), 0.01, o, [1.0, 0.5, 0.0]);
            let img = rasterize(&s.input(), &cam, &with_background(bg));
            assert_single(&img, (16, 16), 0.99, [1.0, 0.5, 0.0], bg);
        }
    }

    #[test]
    fn pixels_stop_once_transmittance_would_fall_below_1e_4() {
        // Eight Gaussians of opacity 0.8 on the axis: T after k blends is 0.2^k; the sixth would
        // leave 0.2^6 = 6.4e-5 < 1e-4, so only the first five count.
        let cam = camera(32, 32, 40.0, 16.5, 16.5);
        let bg = [0.0, 0.0, 1.0];
        let mut s = Scene::with_degree(0);
        for k in 0..8 {
            let rgb = if k < 5 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
            s.push(Vec3::new(0.0, 0.0, 2.0 + k as f32), 0.01, 0.8, rgb);
        }
        let p = rasterize(&s.input(), &cam, &with_background(bg)).pixel(16, 16);
        let red: f64 = (0..5).map(|k| 0.8 * 0.2f64.powi(k)).sum();
        let t = 0.2f64.powi(5);
        assert_close(p[0], red, 1e-6, "the first five blend");
        assert_eq!(p[1], 0.0, "the sixth and later never blend");
        assert_close(p[2], t, 1e-7, "background weighted by the last T");
        assert_close(p[3], 1.0 - t, 1e-7, "alpha");
    }

    #[test]
    fn pixel_centres_follow_3dgs() {
        // u = 10.5, v = 7.5 is the centre of pixel (10, 7): the image is symmetric around it.
        let cam = camera(24, 16, 40.0, 10.5, 7.5);
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, 4.0), 0.01, 0.7, [1.0, 1.0, 1.0]);
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        assert_single(&img, (10, 7), 0.7, [1.0; 3], [0.0; 3]);
        for k in 1..4 {
            assert_eq!(img.pixel(10 + k, 7), img.pixel(10 - k, 7));
            assert_eq!(img.pixel(10, 7 + k), img.pixel(10, 7 - k));
            assert!(img.pixel(10 + k, 7)[3] < img.pixel(10, 7)[3]);
        }
        // u = 10.0 lies between pixels 9 and 10, each half a pixel away.
        let cam = camera(24, 16, 40.0, 10.0, 7.5);
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        for k in 0..3 {
            assert_eq!(img.pixel(10 + k, 7), img.pixel(9 - k, 7));
        }
        // σ'² = (40·0.1/4)² + 0.3 = 1.3.
        let alpha = 0.7 * (-0.5 * 0.25 / 1.3f64).exp();
        assert_single(&img, (9, 7), alpha, [1.0; 3], [0.0; 3]);
        assert_single(&img, (10, 7), alpha, [1.0; 3], [0.0; 3]);
    }

    /// Degree-1 SH with the x coefficient (−C1·x) on red and the z coefficient (+C1·z) on green.
    fn degree1_scene(p: Vec3) -> Scene {
        let mut sh = vec![0.0f32; 12];
        // C0·dc = 0.3 on every channel, so the base colour is 0.8.
        for c in sh.iter_mut().take(3) {
            *c = (0.3 / C0) as f32;
        }
        sh[3 * 3] = 1.0;
        sh[2 * 3 + 1] = 1.0;
        let mut s = Scene::with_degree(1);
        s.push_sh(p, Covariance::new(0.01, 0.0, 0.0, 0.01, 0.0, 0.01), 0.5, &sh);
        s
    }

    #[test]
    fn sh_colour_uses_the_direction_from_the_camera() {
        let c1 = 0.4886025119029199f64;
        // Camera at the origin, Gaussian at (1, 0, 4): d = (1, 0, 4)/√17, projected to pixel 30.
        let cam = camera(40, 32, 40.0, 20.5, 16.5);
        let s = degree1_scene(Vec3::new(1.0, 0.0, 4.0));
        let n = 17f64.sqrt();
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        let want = [0.8 - c1 / n, 0.8 + c1 * 4.0 / n, 0.8];
        assert_single(&img, (30, 16), 0.5, want, [0.0; 3]);
        // Capped at degree 0 only the DC term is left.
        let opts = RenderOptions { max_sh_degree: Some(0), ..RenderOptions::default() };
        let img = rasterize(&s.input(), &cam, &opts);
        assert_single(&img, (30, 16), 0.5, [0.8; 3], [0.0; 3]);
    }

    #[test]
    fn view_rotation_rotates_the_sh_direction() {
        let c1 = 0.4886025119029199f64;
        let cam = camera(32, 32, 40.0, 16.5, 16.5);
        let mut s = degree1_scene(Vec3::new(0.0, 0.0, 4.0));
        // d = +z: no x component, full z component.
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        assert_single(&img, (16, 16), 0.5, [0.8, 0.8 + c1, 0.8], [0.0; 3]);
        // R = rotation about y by −90° maps x to z, so d' = Rᵀ·(0, 0, 1) = (1, 0, 0): −C1 on red.
        s.view_rotations = Some(vec![Mat3::from_rotation_y(-std::f32::consts::FRAC_PI_2)]);
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        assert_single(&img, (16, 16), 0.5, [0.8 - c1, 0.8, 0.8], [0.0; 3]);
        // +90° gives d' = (−1, 0, 0): +C1 on red.
        s.view_rotations = Some(vec![Mat3::from_rotation_y(std::f32::consts::FRAC_PI_2)]);
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        assert_single(&img, (16, 16), 0.5, [0.8 + c1, 0.8, 0.8], [0.0; 3]);
    }

    #[test]
    fn near_plane_culls() {
        let cam = camera(32, 32, 40.0, 16.5, 16.5);
        let shown = |z: f32, near: f32| {
            let mut s = Scene::with_degree(0);
            s.push(Vec3::new(0.0, 0.0, z), 0.0001, 0.9, [1.0; 3]);
            let opts = RenderOptions { near_plane: near, ..RenderOptions::default() };
            let (img, stats) = rasterize_with_stats(&s.input(), &cam, &opts);
            assert_eq!(stats.visible > 0, img.rgba.iter().any(|&v| v > 0.0));
            stats.visible
        };
        assert_eq!(RenderOptions::default().near_plane, 0.2);
        assert_eq!(shown(0.19, 0.2), 0);
        assert_eq!(shown(0.2, 0.2), 0, "depth equal to the near plane is culled");
        assert_eq!(shown(0.21, 0.2), 1);
        assert_eq!(shown(0.19, 0.01), 1);
        assert_eq!(shown(-1.0, 0.01), 0);
    }

    #[test]
    fn background_and_alpha_of_empty_images() {
        let bg = [0.25, 0.5, 0.75];
        let s = Scene::with_degree(0);
        let img = rasterize(&s.input(), &camera(20, 10, 10.0, 10.0, 5.0), &with_background(bg));
        assert_eq!((img.width, img.height, img.rgba.len()), (20, 10, 800));
        assert!(img.rgba.chunks(4).all(|p| p == [0.25, 0.5, 0.75, 0.0]));
        for (w, h) in [(0, 10), (10, 0), (0, 0), (1, 1), (17, 33)] {
            let img = rasterize(&s.input(), &camera(w, h, 10.0, 0.5, 0.5), &with_background(bg));
            assert_eq!(img.rgba.len(), (w * h * 4) as usize);
        }
    }

    #[test]
    fn only_tiles_inside_the_3_sigma_square_are_touched() {
        // σ'² = 99.7 + 0.3 = 100; λ_max = 100 + √0.1 gives radius ceil(3·√λ) = 31. The centre sits
        // at pixel 64, so the rectangle starts at tile (64 − 31)/16 → 2, i.e. pixel 32.
        let cam = camera(96, 16, 20.0, 64.5, 8.5);
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, 20.0), 99.7, 0.99, [1.0; 3]);
        let (img, stats) = rasterize_with_stats(&s.input(), &cam, &RenderOptions::default());
        let radius = (3.0 * (100.0 + 0.1f64.sqrt()).sqrt()).ceil();
        assert_eq!(radius, 31.0);
        let alpha = |d: f64| 0.99 * (-0.5 * d * d / 100.0).exp();
        // Pixel 31 would get α ≥ 1/255 but its tile is outside the rectangle.
        assert!(alpha(33.0) >= 1.0 / 255.0);
        assert_eq!(img.pixel(31, 8), [0.0; 4]);
        assert_single(&img, (32, 8), alpha(32.0), [1.0; 3], [0.0; 3]);
        assert_single(&img, (95, 8), alpha(31.0), [1.0; 3], [0.0; 3]);
        // Tiles 2..6 across, one row.
        assert_eq!(
            stats,
            RenderStats { gaussians: 1, visible: 1, non_finite: 0, tile_gaussian_pairs: 4 }
        );
    }

    #[test]
    fn jacobian_uses_the_clamped_mean() {
        // 64×64, f = 32: tan_fovx = 1. Gaussians at x/z = ±2, outside the clamp range, whose
        // tails reach into the image; σ'² along x comes from the clamped x/z.
        let (f, z, o) = (32.0f64, 4.0f64, 0.9f64);
        for (cx, ratio, var) in [(32.0f64, 2.0f64, 0.9f64), (48.0, -2.0, 0.9), (48.0, 2.0, 2.5)] {
            let cam = camera(64, 64, f as f32, cx as f32, 32.0);
            let mut s = Scene::with_degree(0);
            s.push(Vec3::new((ratio * z) as f32, 0.0, z as f32), var as f32, o as f32, [1.0; 3]);
            let img = rasterize(&s.input(), &cam, &RenderOptions::default());
            // gsplat limits: (W − cx)/f + 0.3·tan_fovx on the right, cx/f + 0.3·tan_fovx on the left.
            let lim_pos = (64.0 - cx) / f + 0.3;
            let lim_neg = cx / f + 0.3;
            let clamped = ratio.max(-lim_neg).min(lim_pos);
            assert!(clamped != ratio);
            // J = [f/z, 0, −f·x/z²; 0, f/z, 0] with x/z clamped; Σ = var·I.
            let var_x = var * (f / z).powi(2) * (1.0 + clamped * clamped) + 0.3;
            let var_y = var * (f / z).powi(2) + 0.3;
            // The unclamped mean gives the centre: u − 0.5 = f·x/z + cx − 0.5.
            let (gx, gy) = (f * ratio + cx - 0.5, 31.5);
            let px = if ratio > 0.0 { [63u32, 60] } else { [0, 3] };
            let mut seen = 0;
            for x in px {
                for y in [31u32, 34] {
                    let (dx, dy) = (gx - x as f64, gy - y as f64);
                    let alpha = o * (-0.5 * (dx * dx / var_x + dy * dy / var_y)).exp();
                    if alpha >= 1.1 / 255.0 {
                        assert_single(&img, (x, y), alpha, [1.0; 3], [0.0; 3]);
                        seen += 1;
                    }
                }
            }
            assert!(seen >= 2, "case cx {cx} ratio {ratio} checks too few pixels");
        }
    }

    /// A splitmix64 generator for reproducible random scenes.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> f32 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
        }
        fn range(&mut self, lo: f32, hi: f32) -> f32 {
            lo + (hi - lo) * self.next()
        }
        fn rotation(&mut self) -> Mat3 {
            let q = glam::Quat::from_xyzw(
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            );
            Mat3::from_quat(q.normalize())
        }
    }

    /// Gaussians of many sizes, needles and large blobs included, SH degree 3 and view rotations.
    fn random_scene(n: usize, seed: u64) -> Scene {
        let mut rng = Rng(seed);
        let mut s = Scene::with_degree(3);
        let mut rotations = Vec::new();
        for i in 0..n {
            let p = Vec3::new(rng.range(-1.5, 1.5), rng.range(-1.2, 1.2), rng.range(-1.5, 1.5));
            let scale = match i % 10 {
                0 => Vec3::new(rng.range(0.2, 3.0), 0.002, 0.003),
                1 => Vec3::splat(rng.range(0.2, 0.6)),
                _ => Vec3::new(
                    rng.range(0.005, 0.08),
                    rng.range(0.005, 0.08),
                    rng.range(0.005, 0.08),
                ),
            };
            let cov = Covariance::from_scale_rotation(scale, rng.rotation());
            let sh: Vec<f32> = (0..48)
                .map(|k| if k < 3 { rng.range(-1.5, 1.5) } else { rng.range(-0.4, 0.4) })
                .collect();
            s.push_sh(p, cov, rng.next(), &sh);
            rotations.push(rng.rotation());
        }
        s.view_rotations = Some(rotations);
        s
    }

    fn random_camera() -> Camera {
        Camera::look_at(Vec3::new(0.4, -0.3, -4.0), Vec3::ZERO, Vec3::Y, 55.0, 150, 100)
    }

    #[test]
    fn output_is_bitwise_independent_of_thread_count() {
        let s = random_scene(3000, 7);
        let cam = random_camera();
        let opts = with_background([0.1, 0.2, 0.3]);
        let render = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| rasterize_with_stats(&s.input(), &cam, &opts))
        };
        let (one, stats) = render(1);
        assert!(stats.visible > 1000 && stats.tile_gaussian_pairs > stats.visible, "{stats:?}");
        for threads in [2, 3] {
            let (img, st) = render(threads);
            assert_eq!(bits(&one), bits(&img), "{threads} threads");
            assert_eq!(stats, st);
        }
    }

    /// 3DGS `renderCUDA` written per pixel over every splat, without tiles lists or reach boxes.
    fn naive_render(splats: &Projected, grid: &TileGrid, bg: Vec3) -> (Image, usize) {
        let mut order: Vec<usize> = (0..splats.len()).collect();
        order.sort_by(|&i, &j| splats.depths[i].total_cmp(&splats.depths[j]).then(i.cmp(&j)));
        let mut img = Image::new(grid.width, grid.height);
        let mut stopped = 0;
        for py in 0..grid.height {
            for px in 0..grid.width {
                let (tx, ty) = (px / TILE_SIZE, py / TILE_SIZE);
                let (mut t, mut c) = (1.0f32, [0.0f32; 3]);
                for &i in &order {
                    let r = splats.rects[i];
                    if !(r[0] <= tx && tx < r[2] && r[1] <= ty && ty < r[3]) {
                        continue;
                    }
                    let g = &splats.gaussians[i];
                    let (dx, dy) = (g.x - px as f32, g.y - py as f32);
                    let power =
                        -0.5 * (g.conic_a * dx * dx + g.conic_c * dy * dy) - g.conic_b * dx * dy;
                    if power > 0.0 {
                        continue;
                    }
                    let alpha = (g.opacity * power.exp()).min(0.99);
                    if alpha < 1.0 / 255.0 {
                        continue;
                    }
                    let test_t = t * (1.0 - alpha);
                    if test_t < 0.0001 {
                        stopped += 1;
                        break;
                    }
                    for (c, rgb) in c.iter_mut().zip(g.rgb) {
                        *c += rgb * alpha * t;
                    }
                    t = test_t;
                }
                let o = (py as usize * grid.width as usize + px as usize) * 4;
                for (k, c) in c.iter().enumerate() {
                    img.rgba[o + k] = c + t * bg[k];
                }
                img.rgba[o + 3] = 1.0 - t;
            }
        }
        (img, stopped)
    }

    #[test]
    fn tiled_renderer_equals_the_per_pixel_loop() {
        let s = random_scene(2000, 11);
        let cam = random_camera();
        let opts = with_background([0.3, 0.0, 0.6]);
        let grid = TileGrid::new(cam.width, cam.height);
        let (splats, _) = preprocess(&s.input(), &cam, &opts, &grid);
        // Make sure the reach boxes are exercised both ways.
        assert!(splats.gaussians.iter().any(|g| g.reach_x.is_infinite()));
        assert!(splats.gaussians.iter().any(|g| g.reach_x < 8.0));
        let (want, stopped) = naive_render(&splats, &grid, opts.background);
        let got = rasterize(&s.input(), &cam, &opts);
        assert_eq!(bits(&want), bits(&got));
        // Some pixels saturate, so the early stop is exercised too.
        assert!(stopped > 100, "{stopped}");
    }

    #[test]
    fn non_finite_gaussians_are_culled() {
        let cam = camera(48, 32, 40.0, 24.5, 16.5);
        let bg = [0.1, 0.1, 0.1];
        let mut good = Scene::with_degree(1);
        let sh_good = [0.5f32, 0.2, -0.1, 0.1, 0.0, 0.3, 0.0, 0.1, 0.0, -0.2, 0.0, 0.1];
        let cov = Covariance::new(0.02, 0.005, 0.0, 0.03, 0.0, 0.02);
        let at = |x: f32| Vec3::new(x, 0.1, 4.0);
        for x in [-1.0f32, 0.0, 1.0] {
            good.push_sh(at(x), cov, 0.8, &sh_good);
        }
        good.view_rotations = Some(vec![Mat3::IDENTITY; 3]);

        let mut bad = good.clone();
        let mut rot = good.view_rotations.clone().unwrap();
        let mut add = |s: &mut Scene, p: Vec3, c: Covariance, o: f32, sh: &[f32], r: Mat3| {
            s.push_sh(p, c, o, sh);
            rot.push(r);
        };
        let (nan, inf) = (f32::NAN, f32::INFINITY);
        let mut sh_nan = sh_good;
        sh_nan[4] = nan;
        let mut sh_inf = sh_good;
        sh_inf[0] = inf;
        let id = Mat3::IDENTITY;
        add(&mut bad, Vec3::new(nan, 0.0, 4.0), cov, 0.8, &sh_good, id);
        add(&mut bad, Vec3::new(0.0, 0.0, inf), cov, 0.8, &sh_good, id);
        add(&mut bad, Vec3::new(0.0, 0.0, nan), cov, 0.8, &sh_good, id);
        add(&mut bad, at(0.2), Covariance::new(nan, 0.0, 0.0, 0.02, 0.0, 0.02), 0.8, &sh_good, id);
        add(&mut bad, at(0.2), Covariance::new(0.02, inf, 0.0, 0.02, 0.0, 0.02), 0.8, &sh_good, id);
        add(&mut bad, at(0.2), cov, nan, &sh_good, id);
        add(&mut bad, at(0.2), cov, inf, &sh_good, id);
        add(&mut bad, at(0.2), cov, 0.8, &sh_nan, id);
        add(&mut bad, at(0.2), cov, 0.8, &sh_inf, id);
        add(&mut bad, at(0.2), cov, 0.8, &sh_good, Mat3::from_diagonal(Vec3::new(nan, 1.0, 1.0)));
        bad.view_rotations = Some(rot);
        // Interleave the bad ones between the good ones.
        let bad = bad.reversed();

        let opts = with_background(bg);
        let want = rasterize(&good.input(), &cam, &opts);
        let (got, stats) = rasterize_with_stats(&bad.input(), &cam, &opts);
        assert_eq!(bits(&want), bits(&got));
        assert_eq!(stats.non_finite, 10);
        assert_eq!(stats.visible, 3);
        assert!(got.rgba.iter().all(|v| v.is_finite()));

        // Extreme but finite values render without panicking and stay finite.
        let mut wild = good.clone();
        let big = 1e30f32;
        wild.push_sh(Vec3::new(big, -big, big), cov, 0.8, &sh_good);
        wild.push_sh(Vec3::new(0.0, 0.0, big), cov, 0.8, &sh_good);
        wild.push_sh(at(0.0), Covariance::isotropic(1e18), 0.9, &sh_good);
        wild.push_sh(at(0.0), Covariance::new(1e30, 1e30, 0.0, 1e30, 0.0, 1e-30), 0.9, &sh_good);
        wild.push_sh(at(0.0), Covariance::isotropic(-5.0), 0.9, &sh_good);
        wild.push_sh(at(0.0), cov, 1e30, &[1e30; 12]);
        wild.view_rotations = Some(vec![Mat3::IDENTITY; wild.positions.len()]);
        let img = rasterize(&wild.input(), &cam, &opts);
        assert!(img.rgba.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn check_reports_mismatched_lengths() {
        let mut s = Scene::with_degree(1);
        s.push(Vec3::Z, 0.01, 0.5, [0.5; 3]).push(Vec3::Z, 0.01, 0.5, [0.5; 3]);
        assert_eq!(s.input().check(), Ok(()));
        assert_eq!(s.input().len(), 2);
        let mut short = s.clone();
        short.opacities.pop();
        assert!(short.input().check().unwrap_err().contains("opacities"));
        assert_eq!(short.input().len(), 1);
        let mut short = s.clone();
        short.sh.truncate(20);
        assert!(short.input().check().unwrap_err().contains("sh"));
        assert_eq!(short.input().len(), 1);
        let mut short = s.clone();
        short.covariances.pop();
        assert!(short.input().check().is_err());
        let mut short = s.clone();
        short.view_rotations = Some(vec![Mat3::IDENTITY]);
        assert!(short.input().check().unwrap_err().contains("view_rotations"));
        assert_eq!(short.input().len(), 1);
        let mut deg = s.clone();
        deg.sh_degree = 4;
        assert!(deg.input().check().is_err());
        deg.sh_degree = u32::MAX;
        assert!(deg.input().check().is_err());
        assert_eq!(deg.input().len(), 0);
    }
}
