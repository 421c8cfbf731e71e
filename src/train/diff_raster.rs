//! The differentiable rasteriser for training: the forward pass of [`crate::render::rasterize`]
//! computed from [`GaussianParams`], keeping what the backward pass needs, and the backward pass of
//! the 3DGS CUDA code (`renderCUDA`, `preprocessCUDA`, `computeCov2DCUDA`, `computeCov3D` and
//! `computeColorFromSH` backward).
//!
//! Forward: the reference rasteriser's own stages (`project`, `bin`, `blend_tile` in
//! [`crate::render::rasterize`]) on the covariances R S Sᵀ Rᵀ of the parameters, with a tile sink
//! that keeps, besides the sorted tile lists, the final transmittance of every pixel and the number
//! of list entries up to the last one it blended.
//!
//! Backward: each tile walks its list back to front (every pixel sees its Gaussians in reverse
//! blending order, recovering T by division as 3DGS does) and writes the gradients of the 2D
//! quantities (mean, conic, opacity, colour) per tile-list entry. Each Gaussian then sums its
//! entries in tile order, so the result is the same for any thread count, and goes back through
//! the projection, the covariance and the SH to its parameters.
//!
//! Unlike 3DGS, the gradient is exact where the 0.99 clamp on α or the Jacobian clamp is active
//! (both are flat there in one variable). [`Cutoffs::Smooth`] turns off every hard cut of the
//! forward pass, which makes the image a smooth function of the parameters for finite-difference
//! checks.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::params::GaussianParams;
// Projection, binning, blending and the 3DGS limits are the reference rasteriser's own, so the
// two cannot drift apart.
pub use crate::render::rasterize::TILE_SIZE;
use crate::render::rasterize::{
    Alpha, Bins, Gaussian3d, HardLimits, Limits, NoLimits, Projector, ScreenFilter, Splat,
    TILE_PIXELS, TileGrid, TileSink, alpha, bin, blend_tiles, compensation, entry_key, reach_box,
    splat_index, untile,
};
use crate::render::{Camera, sh};
use crate::scene::{Covariance, sigmoid};

/// Floats per tile-list entry in the backward pass: mean x, y; conic a, b, c; opacity; rgb.
const PAIR_GRADS: usize = 9;

/// Which cuts of the forward pass apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Cutoffs {
    /// The 3DGS limits: α ≥ 1/255, α ≤ 0.99, stop at T < 1e-4, 3σ tile rectangles. Matches
    /// [`crate::render::rasterize`].
    #[default]
    Hard,
    /// No α limits, no early stop, and every Gaussian covers the whole image: a smooth image, for
    /// gradient checks by finite differences.
    Smooth,
}

/// Settings of one training render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RasterOptions {
    /// Colour behind everything.
    pub background: Vec3,
    /// Gaussians with view-space depth ≤ this are culled (3DGS: 0.2).
    pub near_plane: f32,
    /// SH degree evaluated (the trainer raises it step by step); at most the parameters' degree.
    pub sh_degree: u32,
    pub cutoffs: Cutoffs,
    /// The screen-space filter, as [`crate::render::RenderOptions::filter`].
    pub filter: ScreenFilter,
}

impl Default for RasterOptions {
    fn default() -> Self {
        Self {
            background: Vec3::ZERO,
            near_plane: 0.2,
            sh_degree: 3,
            cutoffs: Cutoffs::Hard,
            filter: ScreenFilter::default(),
        }
    }
}

/// The result of a forward pass and what its backward pass needs.
pub struct Forward {
    pub width: u32,
    pub height: u32,
    /// `width · height · 3` colours composited on the background, row-major.
    pub rgb: Vec<f32>,
    /// Per Gaussian, the screen radius in pixels (3σ, 3DGS `radii`); 0 when not visible.
    pub radii: Vec<f32>,
    camera: Camera,
    options: RasterOptions,
    splats: Vec<Splat>,
    /// Gaussian index of each splat (increasing).
    ids: Vec<u32>,
    depths: Vec<f32>,
    rects: Vec<[u32; 4]>,
    /// The sorted tile lists the forward pass blended.
    bins: Bins,
    /// Per pixel, tile-major (`tile · 256 + local`): transmittance after blending.
    final_t: Vec<f32>,
    /// Per pixel, tile-major: list entries up to and including the last one blended.
    n_contrib: Vec<u32>,
}

impl Forward {
    /// Gaussians that were projected and touch at least one tile.
    pub fn visible_count(&self) -> usize {
        self.splats.len()
    }
}

/// Gradients of a loss with respect to every parameter, and the densification statistic.
pub struct Backward {
    /// Same shapes as the parameters.
    pub grads: GaussianParams,
    /// Per Gaussian, |dL/d(2D mean)| in normalised device coordinates (pixel gradient · W/2,
    /// H/2), the quantity 3DGS densifies on; 0 for Gaussians not visible.
    pub view_space_grad_norm: Vec<f32>,
}

/// What the forward pass keeps of one tile for the backward pass, besides its colours.
struct TrainingTile<'a> {
    /// The tile's `TILE_PIXELS · 3` colours, composited on the background.
    rgb: &'a mut [f32],
    final_t: &'a mut [f32],
    n_contrib: &'a mut [u32],
    background: [f32; 3],
}

impl TileSink for TrainingTile<'_> {
    #[inline(always)]
    fn blended(&mut self, pixel: usize, entry: usize) {
        self.n_contrib[pixel] = entry as u32 + 1;
    }

    fn finish(self, color: &[[f32; 3]; TILE_PIXELS], trans: &[f32; TILE_PIXELS]) {
        for (i, px) in self.rgb.chunks_exact_mut(3).enumerate() {
            for c in 0..3 {
                px[c] = color[i][c] + trans[i] * self.background[c];
            }
        }
        self.final_t.copy_from_slice(trans);
    }
}

/// The projector of a training view: the parameters' SH degree caps the one the options ask for.
fn projector(
    camera: &Camera,
    options: &RasterOptions,
    sh_degree: u32,
    grid: &TileGrid,
) -> Projector {
    let degree = options.sh_degree.min(sh_degree);
    Projector::new(camera, options.near_plane, degree, options.filter, grid)
}

/// Renders the Gaussians seen by `camera` and keeps what [`backward`] needs.
pub fn forward(params: &GaussianParams, camera: &Camera, options: &RasterOptions) -> Forward {
    match options.cutoffs {
        Cutoffs::Hard => forward_with::<HardLimits>(params, camera, options),
        Cutoffs::Smooth => forward_with::<NoLimits>(params, camera, options),
    }
}

/// The reference rasteriser's three stages on the parameters, with the training sink.
fn forward_with<L: Limits>(
    params: &GaussianParams,
    camera: &Camera,
    options: &RasterOptions,
) -> Forward {
    let grid = TileGrid::new(camera.width, camera.height);
    let proj = projector(camera, options, params.sh_degree, &grid);
    let mut radii = vec![0.0f32; params.len()];
    let mut ids = Vec::new();
    let gaussian = |i: usize| Gaussian3d {
        position: params.positions[i],
        // Σ = R S Sᵀ Rᵀ through the six stored numbers, as the reference's input is.
        covariance: Covariance::from_scale_rotation(params.scale(i), params.rotation(i)),
        opacity: sigmoid(params.opacity_logits[i]),
        sh: params.sh_of(i),
        view_rotation: None,
    };
    let projected = proj.project_all::<L>(params.len(), gaussian, |i, p| {
        ids.push(i as u32);
        radii[i] = p.radius;
    });
    let bins = bin(&projected.rects, &projected.depths, &grid);

    let mut tile_rgb = vec![0.0f32; grid.len() * TILE_PIXELS * 3];
    let mut final_t = vec![1.0f32; grid.len() * TILE_PIXELS];
    let mut n_contrib = vec![0u32; grid.len() * TILE_PIXELS];
    let background = options.background.to_array();
    let sinks = tile_rgb
        .par_chunks_mut(TILE_PIXELS * 3)
        .zip(final_t.par_chunks_mut(TILE_PIXELS))
        .zip(n_contrib.par_chunks_mut(TILE_PIXELS))
        .map(|((rgb, final_t), n_contrib)| TrainingTile { rgb, final_t, n_contrib, background });
    blend_tiles::<L, _>(&projected.splats, &bins, &grid, sinks);
    let mut rgb = vec![0.0f32; camera.width as usize * camera.height as usize * 3];
    untile::<3>(&tile_rgb, &grid, &mut rgb);

    Forward {
        width: camera.width,
        height: camera.height,
        rgb,
        radii,
        camera: *camera,
        options: *options,
        splats: projected.splats,
        ids,
        depths: projected.depths,
        rects: projected.rects,
        bins,
        final_t,
        n_contrib,
    }
}

/// Gradients of a loss with respect to every parameter, given `d_rgb` = dL/d(pixel colour)
/// (`width · height · 3`, the layout of [`Forward::rgb`]); `params` must be those `fwd` rendered.
///
/// # Panics
/// When `d_rgb` does not hold `width · height · 3` values.
pub fn backward(params: &GaussianParams, fwd: &Forward, d_rgb: &[f32]) -> Backward {
    assert_eq!(d_rgb.len(), fwd.rgb.len(), "dL/d(pixel) must have the image's size");
    match fwd.options.cutoffs {
        Cutoffs::Hard => backward_with::<HardLimits>(params, fwd, d_rgb),
        Cutoffs::Smooth => backward_with::<NoLimits>(params, fwd, d_rgb),
    }
}

fn backward_with<L: Limits>(params: &GaussianParams, fwd: &Forward, d_rgb: &[f32]) -> Backward {
    let grid = TileGrid::new(fwd.width, fwd.height);
    let nx = grid.nx as usize;
    let bg = fwd.options.background.to_array();
    let offsets = &fwd.bins.offsets;
    let mut pair_grads = vec![0.0f32; fwd.bins.keys.len() * PAIR_GRADS];
    // Per tile: its slice of the pair gradients.
    let mut chunks: Vec<&mut [f32]> = Vec::with_capacity(grid.len());
    {
        let mut rest = pair_grads.as_mut_slice();
        for w in offsets.windows(2) {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut((w[1] - w[0]) * PAIR_GRADS);
            chunks.push(head);
            rest = tail;
        }
    }
    chunks.into_par_iter().enumerate().for_each(|(t, out)| {
        let px = t * TILE_PIXELS..(t + 1) * TILE_PIXELS;
        let tile = TileState { final_t: &fwd.final_t[px.clone()], n_contrib: &fwd.n_contrib[px] };
        backward_tile::<L>(&fwd.splats, fwd.bins.list(t), &grid, t, bg, &tile, d_rgb, out);
    });

    // Each splat sums its entries over its rectangle's tiles in row-major order.
    let half_w = 0.5 * fwd.width as f32;
    let half_h = 0.5 * fwd.height as f32;
    let proj = projector(&fwd.camera, &fwd.options, params.sh_degree, &grid);
    let per_splat: Vec<(GaussianGrad, f32)> = (0..fwd.splats.len())
        .into_par_iter()
        .with_min_len(256)
        .map(|s| {
            let r = fwd.rects[s];
            let key = entry_key(fwd.depths[s], s);
            let mut g2 = [0.0f32; PAIR_GRADS];
            for ty in r[1] as usize..r[3] as usize {
                for tx in r[0] as usize..r[2] as usize {
                    let t = ty * nx + tx;
                    if let Ok(pos) = fwd.bins.list(t).binary_search(&key) {
                        let o = (offsets[t] + pos) * PAIR_GRADS;
                        for (a, b) in g2.iter_mut().zip(&pair_grads[o..o + PAIR_GRADS]) {
                            *a += b;
                        }
                    }
                }
            }
            let norm = ((g2[0] * half_w).powi(2) + (g2[1] * half_h).powi(2)).sqrt();
            (gaussian_backward(&proj, params, fwd.ids[s] as usize, &g2), norm)
        })
        .collect();

    let mut grads = GaussianParams::zeros(params.len(), params.sh_degree);
    let mut view_space_grad_norm = vec![0.0f32; params.len()];
    let k = params.sh_stride();
    let active = proj.sh_degree;
    let coeffs = crate::scene::sh_coeffs_for_degree(active);
    for (&id, (g, norm)) in fwd.ids.iter().zip(per_splat) {
        let i = id as usize;
        grads.positions[i] = g.position;
        grads.log_scales[i] = g.log_scale;
        grads.rotations[i] = g.rotation;
        grads.opacity_logits[i] = g.opacity_logit;
        grads.sh[i * k..i * k + coeffs * 3].copy_from_slice(&g.sh[..coeffs * 3]);
        view_space_grad_norm[i] = norm;
    }
    Backward { grads, view_space_grad_norm }
}

struct TileState<'a> {
    final_t: &'a [f32],
    n_contrib: &'a [u32],
}

/// 3DGS `renderCUDA` backward for tile t: every pixel walks its blended splats back to front.
#[allow(clippy::too_many_arguments)]
fn backward_tile<L: Limits>(
    splats: &[Splat],
    list: &[u64],
    grid: &TileGrid,
    t: usize,
    bg: [f32; 3],
    tile: &TileState,
    d_rgb: &[f32],
    out: &mut [f32],
) {
    let (x0, y0, x1, y1) = grid.tile_pixels(t);
    let side = TILE_SIZE as usize;
    let width = grid.width as usize;

    let mut trans = [0.0f32; TILE_PIXELS];
    let mut accum = [[0.0f32; 3]; TILE_PIXELS];
    let mut last_alpha = [0.0f32; TILE_PIXELS];
    let mut last_color = [[0.0f32; 3]; TILE_PIXELS];
    let mut dpix = [[0.0f32; 3]; TILE_PIXELS];
    let mut bg_dot = [0.0f32; TILE_PIXELS];
    let mut last = 0u32;
    for ly in 0..(y1 - y0) as usize {
        for lx in 0..(x1 - x0) as usize {
            let i = ly * side + lx;
            let o = ((y0 as usize + ly) * width + x0 as usize + lx) * 3;
            dpix[i] = [d_rgb[o], d_rgb[o + 1], d_rgb[o + 2]];
            bg_dot[i] = bg[0] * dpix[i][0] + bg[1] * dpix[i][1] + bg[2] * dpix[i][2];
            trans[i] = tile.final_t[i];
            last = last.max(tile.n_contrib[i]);
        }
    }

    for j in (0..last as usize).rev() {
        let g = &splats[splat_index(list[j])];
        let (bx0, bx1, by0, by1) = reach_box(g, x0, y0, x1, y1);
        let mut acc = [0.0f32; PAIR_GRADS];
        for ly in by0..by1 {
            let dy = g.y - (y0 + ly) as f32;
            let row = ly as usize * side;
            for lx in bx0..bx1 {
                let i = row + lx as usize;
                if j as u32 >= tile.n_contrib[i] {
                    continue;
                }
                let dx = g.x - (x0 + lx) as f32;
                let Some(Alpha { alpha, gauss, clamped }) = alpha::<L>(g, dx, dy) else {
                    continue;
                };
                // T before this splat.
                let t = trans[i] / (1.0 - alpha);
                trans[i] = t;
                let weight = alpha * t;
                let d = dpix[i];
                let mut d_alpha = 0.0f32;
                for c in 0..3 {
                    accum[i][c] =
                        last_alpha[i] * last_color[i][c] + (1.0 - last_alpha[i]) * accum[i][c];
                    last_color[i][c] = g.rgb[c];
                    d_alpha += (g.rgb[c] - accum[i][c]) * d[c];
                    acc[6 + c] += weight * d[c];
                }
                d_alpha *= t;
                last_alpha[i] = alpha;
                d_alpha += -tile.final_t[i] / (1.0 - alpha) * bg_dot[i];
                if clamped {
                    continue;
                }
                acc[5] += gauss * d_alpha;
                // dL/dpower = dL/dα · opacity · G.
                let d_power = d_alpha * g.opacity * gauss;
                acc[0] += -d_power * (g.conic_a * dx + g.conic_b * dy);
                acc[1] += -d_power * (g.conic_c * dy + g.conic_b * dx);
                acc[2] += -0.5 * d_power * dx * dx;
                acc[3] += -d_power * dx * dy;
                acc[4] += -0.5 * d_power * dy * dy;
            }
        }
        out[j * PAIR_GRADS..(j + 1) * PAIR_GRADS].copy_from_slice(&acc);
    }
}

/// One Gaussian's parameter gradients.
struct GaussianGrad {
    position: Vec3,
    log_scale: Vec3,
    rotation: [f32; 4],
    opacity_logit: f32,
    sh: [f32; 48],
}

/// Back through `computeColorFromSH`, `preprocessCUDA`, `computeCov2DCUDA` and `computeCov3D`:
/// `g2` holds dL/d(mean x, y, conic a, b, c, opacity, r, g, b) of the splat.
fn gaussian_backward(
    proj: &Projector,
    params: &GaussianParams,
    i: usize,
    g2: &[f32; PAIR_GRADS],
) -> GaussianGrad {
    let p = params.positions[i];
    let scale = params.scale(i);
    let q = params.rotations[i];
    let rotation = params.rotation(i);
    let opacity = sigmoid(params.opacity_logits[i]);
    let mut out = GaussianGrad {
        position: Vec3::ZERO,
        log_scale: Vec3::ZERO,
        rotation: [0.0; 4],
        opacity_logit: g2[5] * opacity * (1.0 - opacity),
        sh: [0.0; 48],
    };

    // Colour: rgb = max(SH(d) + 0.5, 0), d = normalize(p − camera centre).
    let v = p - proj.view.position;
    let len = v.length();
    let dir = v / len;
    let coeffs = params.sh_of(i);
    let raw = sh::eval_sh(proj.sh_degree, coeffs, dir) + 0.5;
    let d_rgb = Vec3::new(
        if raw.x < 0.0 { 0.0 } else { g2[6] },
        if raw.y < 0.0 { 0.0 } else { g2[7] },
        if raw.z < 0.0 { 0.0 } else { g2[8] },
    );
    let (basis, basis_grad) = sh_basis_with_grad(proj.sh_degree, dir);
    let count = crate::scene::sh_coeffs_for_degree(proj.sh_degree);
    let mut d_dir = Vec3::ZERO;
    for k in 0..count {
        let c = Vec3::new(coeffs[k * 3], coeffs[k * 3 + 1], coeffs[k * 3 + 2]);
        let dk = d_rgb * basis[k];
        out.sh[k * 3] = dk.x;
        out.sh[k * 3 + 1] = dk.y;
        out.sh[k * 3 + 2] = dk.z;
        d_dir += basis_grad[k] * c.dot(d_rgb);
    }
    out.position += (d_dir - dir * dir.dot(d_dir)) / len;

    // The forward pass's projection, recomputed with the same arithmetic.
    let rs = rotation * Mat3::from_diagonal(scale);
    let sigma = Covariance::from_mat3(&(rs * rs.transpose())).to_mat3();
    let t = proj.view.view_space(p);
    let dilation = proj.filter.dilation;
    let pr = proj.view.ewa(t, &sigma, dilation);
    let (fx, fy) = (proj.view.fx, proj.view.fy);
    let tz2 = t.z * t.z;
    let tz3 = tz2 * t.z;
    // 2D mean: x = fx·t.x/t.z + cx − ½.
    let mut d_t = Vec3::new(
        g2[0] * fx / t.z,
        g2[1] * fy / t.z,
        -g2[0] * fx * t.x / tz2 - g2[1] * fy * t.y / tz2,
    );

    // Conic = inverse of the dilated 2D covariance.
    let (a, b, c) = (pr.cov_xx, pr.cov_xy, pr.cov_yy);
    let det = a * c - b * b;
    let det2_inv = 1.0 / (det * det);
    let (ga, gb, gc) = (g2[2], g2[3], g2[4]);
    let mut d_cxx = det2_inv * (-c * c * ga + b * c * gb - b * b * gc);
    let mut d_cyy = det2_inv * (-b * b * ga + a * b * gb - a * a * gc);
    let mut d_cxy = det2_inv * (2.0 * b * c * ga - (det + 2.0 * b * b) * gb + 2.0 * a * b * gc);
    if proj.filter.antialiased {
        // The splat's opacity is o·k, k = √(det_raw / det) (`compensation`): dL/do = g·k, and
        // through k, dk = ½ k (d det_raw / det_raw − d det / det) with det_raw of the undilated
        // entries (a − D, b, c − D).
        let k = compensation(a, b, c, dilation);
        out.opacity_logit *= k;
        let raw = (a - dilation) * (c - dilation) - b * b;
        if k > 0.0 {
            let g = g2[5] * opacity * 0.5 * k;
            d_cxx += g * ((c - dilation) / raw - c / det);
            d_cyy += g * ((a - dilation) / raw - a / det);
            d_cxy += g * (-2.0 * b / raw + 2.0 * b / det);
        }
    }

    // cov2d = [m0; m1] Σ [m0; m1]ᵀ.
    let (m0, m1) = (pr.m0, pr.m1);
    let (s0, s1) = (sigma * m0, sigma * m1);
    let d_m0 = 2.0 * d_cxx * s0 + d_cxy * s1;
    let d_m1 = 2.0 * d_cyy * s1 + d_cxy * s0;
    // m = Wᵀ j.
    let d_j0 = proj.view.rotation * d_m0;
    let d_j1 = proj.view.rotation * d_m1;
    d_t.z += -d_j0.x * fx / tz2 - d_j1.y * fy / tz2;
    if pr.clamped_x {
        // j0.z = −fx·L/t.z with L fixed.
        d_t.z += d_j0.z * fx * pr.tx / tz3;
    } else {
        d_t.x += -d_j0.z * fx / tz2;
        d_t.z += d_j0.z * 2.0 * fx * pr.tx / tz3;
    }
    if pr.clamped_y {
        d_t.z += d_j1.z * fy * pr.ty / tz3;
    } else {
        d_t.y += -d_j1.z * fy / tz2;
        d_t.z += d_j1.z * 2.0 * fy * pr.ty / tz3;
    }
    out.position += proj.view.rotation.transpose() * d_t;

    // dL/dΣ (symmetric), then Σ = M Mᵀ with M = R·diag(s): dL/dM = 2·dL/dΣ·M.
    let outer = |u: Vec3, w: Vec3| Mat3::from_cols(u * w.x, u * w.y, u * w.z);
    let d_sigma = outer(m0, m0) * d_cxx
        + outer(m1, m1) * d_cyy
        + (outer(m0, m1) + outer(m1, m0)) * (0.5 * d_cxy);
    let d_m = d_sigma * rs * 2.0;
    // Columns of M are s_j · (column j of R).
    let cols = [rotation.x_axis, rotation.y_axis, rotation.z_axis];
    let d_cols = [d_m.x_axis, d_m.y_axis, d_m.z_axis];
    let mut d_r = [Vec3::ZERO; 3];
    for jj in 0..3 {
        out.log_scale[jj] = d_cols[jj].dot(cols[jj]) * scale[jj];
        d_r[jj] = d_cols[jj] * scale[jj];
    }
    out.rotation = quaternion_backward(q, d_r);
    out
}

/// dL/dq for a raw quaternion `[w, x, y, z]`, given dL/dR by columns, R = rotation of q/|q|.
fn quaternion_backward(q: [f32; 4], d_r: [Vec3; 3]) -> [f32; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !(n > 0.0 && n.is_finite()) {
        return [0.0; 4];
    }
    let [w, x, y, z] = q.map(|v| v / n);
    // R = [1−2(y²+z²), 2(xy−wz), 2(xz+wy); 2(xy+wz), 1−2(x²+z²), 2(yz−wx); 2(xz−wy), 2(yz+wx),
    // 1−2(x²+y²)]; d_r[j][i] is dL/dR_ij.
    let g = |i: usize, j: usize| d_r[j][i];
    let dw = 2.0 * (z * (g(1, 0) - g(0, 1)) + y * (g(0, 2) - g(2, 0)) + x * (g(2, 1) - g(1, 2)));
    let dx = 2.0
        * (y * (g(1, 0) + g(0, 1)) + z * (g(2, 0) + g(0, 2)) + w * (g(2, 1) - g(1, 2))
            - 2.0 * x * (g(1, 1) + g(2, 2)));
    let dy = 2.0
        * (x * (g(1, 0) + g(0, 1)) + w * (g(0, 2) - g(2, 0)) + z * (g(2, 1) + g(1, 2))
            - 2.0 * y * (g(0, 0) + g(2, 2)));
    let dz = 2.0
        * (w * (g(1, 0) - g(0, 1)) + x * (g(2, 0) + g(0, 2)) + y * (g(2, 1) + g(1, 2))
            - 2.0 * z * (g(0, 0) + g(1, 1)));
    let d = [dw, dx, dy, dz];
    let dot = w * dw + x * dx + y * dy + z * dz;
    let qn = [w, x, y, z];
    [0, 1, 2, 3].map(|k| (d[k] - qn[k] * dot) / n)
}

/// The 16 real SH basis values of the 3DGS code at a unit direction and their gradients.
fn sh_basis_with_grad(degree: u32, d: Vec3) -> ([f32; 16], [Vec3; 16]) {
    use sh::{C0, C1, C2, C3};
    let (x, y, z) = (d.x, d.y, d.z);
    let mut b = [0.0f32; 16];
    let mut g = [Vec3::ZERO; 16];
    b[0] = C0;
    if degree == 0 {
        return (b, g);
    }
    b[1] = -C1 * y;
    b[2] = C1 * z;
    b[3] = -C1 * x;
    g[1] = Vec3::new(0.0, -C1, 0.0);
    g[2] = Vec3::new(0.0, 0.0, C1);
    g[3] = Vec3::new(-C1, 0.0, 0.0);
    if degree == 1 {
        return (b, g);
    }
    let (xx, yy, zz) = (x * x, y * y, z * z);
    b[4] = C2[0] * x * y;
    b[5] = C2[1] * y * z;
    b[6] = C2[2] * (2.0 * zz - xx - yy);
    b[7] = C2[3] * x * z;
    b[8] = C2[4] * (xx - yy);
    g[4] = C2[0] * Vec3::new(y, x, 0.0);
    g[5] = C2[1] * Vec3::new(0.0, z, y);
    g[6] = C2[2] * Vec3::new(-2.0 * x, -2.0 * y, 4.0 * z);
    g[7] = C2[3] * Vec3::new(z, 0.0, x);
    g[8] = C2[4] * Vec3::new(2.0 * x, -2.0 * y, 0.0);
    if degree == 2 {
        return (b, g);
    }
    b[9] = C3[0] * y * (3.0 * xx - yy);
    b[10] = C3[1] * x * y * z;
    b[11] = C3[2] * y * (4.0 * zz - xx - yy);
    b[12] = C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
    b[13] = C3[4] * x * (4.0 * zz - xx - yy);
    b[14] = C3[5] * z * (xx - yy);
    b[15] = C3[6] * x * (xx - 3.0 * yy);
    g[9] = C3[0] * Vec3::new(6.0 * x * y, 3.0 * xx - 3.0 * yy, 0.0);
    g[10] = C3[1] * Vec3::new(y * z, x * z, x * y);
    g[11] = C3[2] * Vec3::new(-2.0 * x * y, 4.0 * zz - xx - 3.0 * yy, 8.0 * y * z);
    g[12] = C3[3] * Vec3::new(-6.0 * x * z, -6.0 * y * z, 6.0 * zz - 3.0 * xx - 3.0 * yy);
    g[13] = C3[4] * Vec3::new(4.0 * zz - 3.0 * xx - yy, -2.0 * x * y, 8.0 * x * z);
    g[14] = C3[5] * Vec3::new(2.0 * x * z, -2.0 * y * z, xx - yy);
    g[15] = C3[6] * Vec3::new(3.0 * xx - 3.0 * yy, -6.0 * x * y, 0.0);
    (b, g)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{RenderOptions, SceneSplats, rasterize};
    use crate::scene::procedural::{Builtin, SplitMix64, generate};

    fn reference_render(params: &GaussianParams, cam: &Camera, opts: &RasterOptions) -> Vec<f32> {
        let scene = params.to_scene();
        let splats = SceneSplats::new(&scene);
        let input = splats.input();
        let ro = RenderOptions {
            background: opts.background,
            near_plane: opts.near_plane,
            max_sh_degree: Some(opts.sh_degree),
            filter: opts.filter,
        };
        let img = rasterize(&input, cam, &ro);
        img.rgba.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
    }

    fn orbit_camera(angle: f32, elevation: f32, w: u32, h: u32) -> Camera {
        let eye = 3.2 * Vec3::new(angle.cos() * elevation.cos(), elevation.sin(), angle.sin());
        Camera::look_at(eye, Vec3::new(0.05, -0.02, 0.0), Vec3::Y, 45.0, w, h)
    }

    #[test]
    fn forward_matches_the_reference_rasteriser() {
        let mut params = GaussianParams::from_scene(&generate(Builtin::Torus, 3000, 3, 5));
        // Some larger and some fainter Gaussians so every cut of the forward pass is exercised.
        for i in (0..params.len()).step_by(7) {
            params.log_scales[i] += Vec3::splat(1.5);
            params.opacity_logits[i] = -4.0;
        }
        let mut worst = 0.0f32;
        for (k, &(angle, elev)) in
            [(0.3, 0.4), (2.0, -0.7), (4.1, 1.2), (5.5, 0.0)].iter().enumerate()
        {
            let cam = orbit_camera(angle, elev, 77 + 20 * k as u32, 64 + 9 * k as u32);
            for degree in [0, 1, 3] {
                let opts = RasterOptions {
                    background: Vec3::new(0.2, 0.5, 0.9),
                    sh_degree: degree,
                    ..RasterOptions::default()
                };
                let fwd = forward(&params, &cam, &opts);
                let want = reference_render(&params, &cam, &opts);
                assert_eq!(fwd.rgb.len(), want.len());
                for (a, b) in fwd.rgb.iter().zip(&want) {
                    worst = worst.max((a - b).abs());
                }
                assert!(fwd.visible_count() > 1000);
            }
        }
        eprintln!("forward vs reference rasteriser: max abs difference {worst:e}");
        assert!(worst <= 1e-5, "max abs difference {worst}");
    }

    /// A few Gaussians in front of a small camera, every SH degree-3 coefficient random, one
    /// Gaussian off-screen with the Jacobian clamp active.
    fn small_case(seed: u64) -> (GaussianParams, Camera, RasterOptions, Vec<f32>) {
        let mut rng = SplitMix64::new(seed);
        let cam = Camera::look_at(Vec3::new(0.3, -0.2, -3.0), Vec3::ZERO, Vec3::Y, 50.0, 24, 20);
        let n = 5;
        let mut p = GaussianParams::zeros(n, 3);
        for i in 0..n {
            p.positions[i] =
                Vec3::new(rng.range(-0.5, 0.5), rng.range(-0.4, 0.4), rng.range(-0.5, 0.5));
            p.log_scales[i] =
                Vec3::new(rng.range(-2.3, -1.2), rng.range(-2.3, -1.2), rng.range(-2.3, -1.2));
            p.rotations[i] = [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ];
            p.opacity_logits[i] = rng.range(-0.5, 1.5);
            let k = p.sh_stride();
            for v in &mut p.sh[i * k..(i + 1) * k] {
                *v = rng.range(-0.3, 0.3);
            }
            // A positive DC term keeps the colours away from the max(·, 0) kink.
            for c in 0..3 {
                p.sh[i * k + c] = rng.range(0.3, 1.2);
            }
        }
        // Far to the right of the frustum (x/z ≈ 1.6 · the clamp limit), large enough to show.
        let right = cam.rotation.transpose() * Vec3::X;
        let ahead = cam.rotation.transpose() * Vec3::Z;
        p.positions[n - 1] = cam.position() + ahead * 3.0 + right * 3.0 * 0.9 * 1.6;
        p.log_scales[n - 1] = Vec3::new(-0.3, -0.5, -0.4);
        let opts = RasterOptions {
            background: Vec3::new(0.3, 0.1, 0.6),
            sh_degree: 3,
            cutoffs: Cutoffs::Smooth,
            ..RasterOptions::default()
        };
        let weights = (0..24 * 20 * 3).map(|_| rng.range(-1.0, 1.0)).collect();
        (p, cam, opts, weights)
    }

    fn weighted_loss(p: &GaussianParams, cam: &Camera, opts: &RasterOptions, w: &[f32]) -> f64 {
        let fwd = forward(p, cam, opts);
        fwd.rgb.iter().zip(w).map(|(&a, &b)| a as f64 * b as f64).sum()
    }

    /// Largest |analytic − numeric| / (abs_tol + rel_tol · |numeric|) over a group.
    fn worst_error(analytic: &[f64], numeric: &[f64]) -> f64 {
        let scale = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        analytic
            .iter()
            .zip(numeric)
            .map(|(a, n)| (a - n).abs() / (2e-3 * scale + 2e-2 * n.abs()))
            .fold(0.0, f64::max)
    }

    /// Central differences of the weighted loss for the values `get`/`set` address.
    #[allow(clippy::too_many_arguments)]
    fn numeric(
        p: &GaussianParams,
        cam: &Camera,
        opts: &RasterOptions,
        w: &[f32],
        h: f32,
        count: usize,
        set: impl Fn(&mut GaussianParams, usize, f32),
        get: impl Fn(&GaussianParams, usize) -> f32,
    ) -> Vec<f64> {
        (0..count)
            .map(|k| {
                let mut q = p.clone();
                let v = get(p, k);
                set(&mut q, k, v + h);
                let up = weighted_loss(&q, cam, opts, w);
                set(&mut q, k, v - h);
                let down = weighted_loss(&q, cam, opts, w);
                (up - down) / (2.0 * h as f64)
            })
            .collect()
    }

    type Get = Box<dyn Fn(&GaussianParams, usize) -> f32>;
    type Set = Box<dyn Fn(&mut GaussianParams, usize, f32)>;
    /// Name, step, count, setter, getter and analytic gradient of one parameter group.
    type Group = (&'static str, f32, usize, Set, Get, Vec<f64>);

    #[test]
    fn gradients_match_finite_differences() {
        gradients_match_finite_differences_with(ScreenFilter::default());
    }

    #[test]
    fn antialiased_gradients_match_finite_differences() {
        gradients_match_finite_differences_with(ScreenFilter::antialiased());
    }

    #[test]
    fn gradients_with_another_dilation_match_finite_differences() {
        for antialiased in [false, true] {
            gradients_match_finite_differences_with(ScreenFilter { dilation: 0.043, antialiased });
        }
    }

    fn gradients_match_finite_differences_with(filter: ScreenFilter) {
        for seed in [1u64, 2, 3] {
            let (p, cam, opts, w) = small_case(seed);
            let opts = RasterOptions { filter, ..opts };
            let fwd = forward(&p, &cam, &opts);
            assert_eq!(fwd.visible_count(), p.len(), "every Gaussian must be in the check");
            let g = backward(&p, &fwd, &w).grads;
            let n = p.len();
            let k = p.sh_stride();
            let groups: Vec<Group> = vec![
                (
                    "position",
                    2e-3,
                    n * 3,
                    Box::new(|q, i, v| q.positions[i / 3][i % 3] = v),
                    Box::new(|q, i| q.positions[i / 3][i % 3]),
                    (0..n * 3).map(|i| g.positions[i / 3][i % 3] as f64).collect(),
                ),
                (
                    "log scale",
                    2e-3,
                    n * 3,
                    Box::new(|q, i, v| q.log_scales[i / 3][i % 3] = v),
                    Box::new(|q, i| q.log_scales[i / 3][i % 3]),
                    (0..n * 3).map(|i| g.log_scales[i / 3][i % 3] as f64).collect(),
                ),
                (
                    "rotation",
                    2e-3,
                    n * 4,
                    Box::new(|q, i, v| q.rotations[i / 4][i % 4] = v),
                    Box::new(|q, i| q.rotations[i / 4][i % 4]),
                    (0..n * 4).map(|i| g.rotations[i / 4][i % 4] as f64).collect(),
                ),
                (
                    "opacity logit",
                    2e-3,
                    n,
                    Box::new(|q, i, v| q.opacity_logits[i] = v),
                    Box::new(|q, i| q.opacity_logits[i]),
                    g.opacity_logits.iter().map(|&v| v as f64).collect(),
                ),
            ];
            let mut all = groups;
            // SH by degree: coefficients 0, 1..4, 4..9, 9..16 of every Gaussian and channel.
            for (name, lo, hi) in [
                ("SH degree 0", 0, 1),
                ("SH degree 1", 1, 4),
                ("SH degree 2", 4, 9),
                ("SH degree 3", 9, 16),
            ] {
                let idx: Vec<usize> =
                    (0..n).flat_map(|i| (lo * 3..hi * 3).map(move |c| i * k + c)).collect();
                let idx2 = idx.clone();
                let analytic = idx.iter().map(|&j| g.sh[j] as f64).collect();
                all.push((
                    name,
                    1e-2,
                    idx.len(),
                    Box::new(move |q, i, v| q.sh[idx[i]] = v),
                    Box::new(move |q, i| q.sh[idx2[i]]),
                    analytic,
                ));
            }
            for (name, h, count, set, get, analytic) in all {
                let num = numeric(&p, &cam, &opts, &w, h, count, set, get);
                let err = worst_error(&analytic, &num);
                eprintln!("seed {seed} {name}: worst error {err:.3} of the tolerance");
                assert!(err <= 1.0, "seed {seed}, {name}: error {err}\n{analytic:?}\n{num:?}");
                // The tolerance is tight enough to catch a sign error.
                let flipped: Vec<f64> = analytic.iter().map(|v| -v).collect();
                assert!(worst_error(&flipped, &num) > 5.0, "{name}: tolerance too loose");
            }
        }
    }

    #[test]
    fn clamp_case_is_really_clamped() {
        let (p, cam, _, _) = small_case(1);
        let t = cam.to_camera(p.positions[p.len() - 1]);
        let lim = (cam.width as f32 - cam.cx) / cam.fx + 0.3 * 0.5 * cam.width as f32 / cam.fx;
        assert!(t.x / t.z > lim, "{} ≤ {lim}", t.x / t.z);
    }

    #[test]
    fn non_finite_and_degenerate_gaussians_do_not_poison_the_rest() {
        let good = GaussianParams::from_scene(&generate(Builtin::Cube, 200, 2, 3));
        let cam = orbit_camera(0.7, 0.2, 48, 40);
        let opts = RasterOptions { sh_degree: 2, ..RasterOptions::default() };
        let mut bad = good.clone();
        let extra = GaussianParams::from_scene(&generate(Builtin::Cube, 6, 2, 4));
        for i in 0..6 {
            bad.push_from(&extra, i);
        }
        let n = good.len();
        bad.positions[n] = Vec3::NAN;
        bad.log_scales[n + 1] = Vec3::new(f32::INFINITY, 0.0, 0.0);
        bad.opacity_logits[n + 2] = f32::NAN;
        bad.rotations[n + 3] = [0.0; 4]; // zero quaternion: identity rotation, zero gradient
        let k = bad.sh_stride();
        bad.sh[(n + 4) * k] = f32::NAN;
        bad.log_scales[n + 5] = Vec3::splat(-60.0); // vanishing: only the dilation is left
        let fwd = forward(&bad, &cam, &opts);
        assert!(fwd.rgb.iter().all(|v| v.is_finite()));
        let d = vec![0.01f32; fwd.rgb.len()];
        let b = backward(&bad, &fwd, &d);
        for i in 0..n {
            assert!(b.grads.positions[i].is_finite() && b.grads.log_scales[i].is_finite());
            assert!(b.grads.rotations[i].iter().all(|v| v.is_finite()));
        }
        assert_eq!(b.grads.rotations[n + 3], [0.0; 4]);
        for i in [n, n + 1, n + 2, n + 4] {
            assert_eq!(fwd.radii[i], 0.0, "Gaussian {i} must be culled");
            assert_eq!(b.grads.positions[i], Vec3::ZERO);
        }
    }

    #[test]
    fn backward_is_independent_of_thread_count() {
        let params = GaussianParams::from_scene(&generate(Builtin::Ball, 4000, 3, 9));
        let cam = orbit_camera(1.0, 0.3, 90, 70);
        let opts = RasterOptions { background: Vec3::splat(0.4), ..RasterOptions::default() };
        let mut rng = SplitMix64::new(4);
        let d: Vec<f32> = (0..90 * 70 * 3).map(|_| rng.range(-1.0, 1.0)).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let fwd = forward(&params, &cam, &opts);
                let b = backward(&params, &fwd, &d);
                (fwd.rgb, b.grads, b.view_space_grad_norm)
            })
        };
        let one = run(1);
        assert!(one.1.positions.iter().any(|v| v.length() > 0.0));
        for threads in [2, 3] {
            let other = run(threads);
            assert!(one.0 == other.0 && one.1 == other.1 && one.2 == other.2, "{threads}");
        }
    }
}
