//! The training loop of 3DGS (`train.py`) with the anisotropy regulariser of PhysGaussian
//! (Sec. 3.6, Eq. 12): per iteration one view in a seeded shuffled order, forward, loss
//! (1 − λ)·L1 + λ·(1 − SSIM) + w·L_aniso, backward, Adam step, densification.
//!
//! Pure: the dataset and any initial point cloud come in as values, progress goes out through a
//! callback. The same options and seed give bit-identical parameters for a given thread count
//! (every reduction runs in a fixed order).

use glam::Vec3;

use super::adam::{Adam, LearningRates, StepRates};
use super::dataset::{Background, Dataset};
use super::densify::{self, DensifyOptions, DensifyStats};
use super::diff_raster::{self, Cutoffs, RasterOptions};
use super::metrics;
use super::params::GaussianParams;
use crate::render::{Camera, ScreenFilter};
use crate::scene::procedural::SplitMix64;
use crate::scene::{MAX_SH_DEGREE, logit, sh_coeffs_for_degree};

/// How the Gaussians start.
#[derive(Debug, Clone, PartialEq)]
pub enum Init {
    /// `count` points uniform in the ball every training camera sees whole, grey, opacity 0.1.
    Random { count: usize },
    /// Given points with colours in [0, 1] (e.g. a point cloud PLY), opacity 0.1.
    Points { positions: Vec<Vec3>, colors: Vec<Vec3> },
}

/// Everything a training run depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    pub iterations: u32,
    pub seed: u64,
    /// Must be the background the training views are composited on.
    pub background: Background,
    /// r of L_aniso = mean(max(max S / min S, r) − r).
    pub aniso_ratio: f32,
    /// Weight of L_aniso (0: off).
    pub aniso_weight: f32,
    /// λ of the SSIM term.
    pub lambda_dssim: f32,
    /// Highest SH degree; training starts at 0 and adds one every `sh_interval` iterations.
    pub sh_degree: u32,
    pub sh_interval: u32,
    pub learning_rates: LearningRates,
    pub densify: DensifyOptions,
    pub init: Init,
    /// View-space depth below which Gaussians are culled (3DGS: 0.2).
    pub near_plane: f32,
    /// The screen-space filter to train with (`antialiased`: gsplat's mode); the scene must
    /// then be rendered with it too.
    pub filter: ScreenFilter,
}

/// Iterations of a default run (a few minutes on a 2-core CPU at 200×200).
pub const DEFAULT_ITERATIONS: u32 = 3000;

/// r of the anisotropy regulariser unless given (PhysGaussian suggests 3–4).
pub const DEFAULT_ANISO_RATIO: f32 = 3.0;

/// Random initial points of a default run.
pub const DEFAULT_INIT_POINTS: usize = 20_000;

/// The most Gaussians densification makes by default (keeps a CPU step within tens of ms).
pub const DEFAULT_MAX_GAUSSIANS: usize = 100_000;

/// The length of the 3DGS schedule that [`TrainOptions::for_iterations`] stretches.
const SCHEDULE_ITERATIONS: u32 = 7000;

impl Default for TrainOptions {
    fn default() -> Self {
        Self::for_iterations(DEFAULT_ITERATIONS)
    }
}

impl TrainOptions {
    /// The schedule 3DGS follows over its first 7000 iterations (SH degree every 1000,
    /// densification from 500 every 100, an opacity reset at 3000), stretched to `iterations`;
    /// densification stops at 60% so the last Gaussians settle, and the position learning rate
    /// decays over the whole run.
    pub fn for_iterations(iterations: u32) -> Self {
        let f = iterations as f64 / SCHEDULE_ITERATIONS as f64;
        let scale = |n: f64| ((n * f).round() as u32).max(1);
        Self {
            iterations,
            seed: 0,
            background: Background::Black,
            aniso_ratio: DEFAULT_ANISO_RATIO,
            aniso_weight: 0.0,
            lambda_dssim: metrics::DEFAULT_SSIM_LAMBDA,
            sh_degree: MAX_SH_DEGREE,
            sh_interval: scale(1000.0),
            learning_rates: LearningRates::default(),
            densify: DensifyOptions {
                from_iter: scale(500.0),
                until_iter: scale(0.6 * SCHEDULE_ITERATIONS as f64),
                interval: scale(100.0),
                opacity_reset_interval: scale(3000.0),
                max_gaussians: DEFAULT_MAX_GAUSSIANS,
                ..DensifyOptions::default()
            },
            init: Init::Random { count: DEFAULT_INIT_POINTS },
            near_plane: 0.2,
            filter: ScreenFilter::default(),
        }
    }
}

/// Reported after every `PROGRESS_EVERY` iterations and at the end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainProgress {
    pub iteration: u32,
    pub iterations: u32,
    /// Exponential moving average of the loss (weight 0.4 on the newest, as 3DGS shows it).
    pub loss: f32,
    /// Moving average of the training views' PSNR.
    pub psnr: f32,
    pub gaussians: usize,
    pub sh_degree: u32,
}

/// Iterations between progress reports.
pub const PROGRESS_EVERY: u32 = 10;

/// The trained Gaussians and a summary.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOutput {
    pub params: GaussianParams,
    /// The last progress report.
    pub last: TrainProgress,
    /// The scene extent used for the learning rate and densification (3DGS `cameras_extent`).
    pub extent: f32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    #[error(
        "the training split `{split}` of `{root}` has no views; add frames to its transforms file"
    )]
    NoViews { root: String, split: String },
    #[error(
        "view `{name}` has {got} colour values, but its camera is {width}×{height} (expected \
         {expected}); every image must match its camera"
    )]
    ViewSize { name: String, got: usize, width: u32, height: u32, expected: usize },
    #[error(
        "the training views are composited on {dataset} but training was asked to render on \
         {options}; use the same background for both"
    )]
    Background { dataset: &'static str, options: &'static str },
    #[error("the initial point cloud is empty; give a point cloud with points in it")]
    NoPoints,
    #[error("the initial point cloud has {positions} positions but {colors} colours")]
    PointColours { positions: usize, colors: usize },
    #[error(
        "the training cameras do not share a common view volume (their axes do not meet in \
         front of them); give an initial point cloud with --init-points"
    )]
    NoCommonView,
    #[error("SH degree {0} is above 3")]
    ShDegree(u32),
    #[error(
        "training diverged at iteration {iteration} (the loss is {loss}); lower the learning \
         rates or check the dataset"
    )]
    Diverged { iteration: u32, loss: f32 },
}

/// PhysGaussian's anisotropy regulariser (Eq. 12), L = mean_p(max(max S_p / min S_p, r) − r),
/// S_p the activated scales, and its gradient with respect to the log scales.
pub fn anisotropy_loss(log_scales: &[Vec3], ratio: f32) -> (f32, Vec<Vec3>) {
    let n = log_scales.len();
    if n == 0 {
        return (0.0, Vec::new());
    }
    let inv_n = 1.0 / n as f32;
    let mut sum = 0.0f64;
    let grads = log_scales
        .iter()
        .map(|l| {
            let (imax, imin) = extreme_axes(*l);
            // max S / min S = exp(l_max − l_min).
            let r = (l[imax] - l[imin]).exp();
            let mut g = Vec3::ZERO;
            if r > ratio {
                sum += (r - ratio) as f64;
                g[imax] += r * inv_n;
                g[imin] -= r * inv_n;
            }
            g
        })
        .collect();
    ((sum / n as f64) as f32, grads)
}

/// Indices of the largest and smallest component (first one on ties).
fn extreme_axes(v: Vec3) -> (usize, usize) {
    let (mut imax, mut imin) = (0, 0);
    for k in 1..3 {
        if v[k] > v[imax] {
            imax = k;
        }
        if v[k] < v[imin] {
            imin = k;
        }
    }
    (imax, imin)
}

/// The 99th percentile (nearest rank) of max S / min S over the Gaussians; 1 when empty.
pub fn anisotropy_percentile(log_scales: &[Vec3], fraction: f64) -> f32 {
    let mut r: Vec<f32> =
        log_scales.iter().map(|l| (l.max_element() - l.min_element()).exp()).collect();
    if r.is_empty() {
        return 1.0;
    }
    r.sort_by(f32::total_cmp);
    let rank = ((fraction * r.len() as f64).ceil() as usize).clamp(1, r.len());
    r[rank - 1]
}

/// 3DGS `getNerfppNorm`: 1.1 × the largest distance of a camera centre from their mean.
pub fn scene_extent(cameras: &[Camera]) -> f32 {
    if cameras.is_empty() {
        return 1.0;
    }
    let centres: Vec<Vec3> = cameras.iter().map(Camera::position).collect();
    let mean = centres.iter().copied().sum::<Vec3>() / centres.len() as f32;
    let far = centres.iter().map(|c| (*c - mean).length()).fold(0.0f32, f32::max);
    let extent = 1.1 * far;
    if extent > 0.0 && extent.is_finite() { extent } else { 1.0 }
}

/// The ball every camera sees whole: its centre is the point nearest (least squares) to all
/// optical axes, its radius the smallest over cameras of depth · tan(half the narrower field of
/// view). None when the axes do not meet in front of every camera.
pub fn common_view_ball(cameras: &[Camera]) -> Option<(Vec3, f32)> {
    // Σ (I − d dᵀ) x = Σ (I − d dᵀ) c for axes through c with direction d.
    let mut a = glam::DMat3::ZERO;
    let mut b = glam::DVec3::ZERO;
    for cam in cameras {
        let c = cam.position().as_dvec3();
        let d = (cam.rotation.transpose() * Vec3::Z).as_dvec3().normalize();
        let m = glam::DMat3::IDENTITY - glam::DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += m;
        b += m * c;
    }
    if cameras.is_empty() || a.determinant().abs() < 1e-9 {
        return None;
    }
    let centre = (a.inverse() * b).as_vec3();
    let mut radius = f32::INFINITY;
    for cam in cameras {
        let depth = cam.to_camera(centre).z;
        if depth.is_nan() || depth <= 0.0 {
            return None;
        }
        let tan_half = (0.5 * cam.width as f32 / cam.fx).min(0.5 * cam.height as f32 / cam.fy);
        // The ball's silhouette at depth z with radius ρ spans ρ / √(z² − ρ²) in tangent.
        radius = radius.min(depth * tan_half / (1.0 + tan_half * tan_half).sqrt());
    }
    (radius.is_finite() && radius > 0.0).then_some((centre, radius))
}

/// Initial Gaussians: 3DGS `create_from_pcd` (scale from the mean squared distance to the three
/// nearest neighbours, identity rotation, opacity 0.1, colour as the DC term).
pub fn initial_params(
    init: &Init,
    cameras: &[Camera],
    sh_degree: u32,
    seed: u64,
) -> Result<GaussianParams, TrainError> {
    let (positions, colors) = match init {
        Init::Random { count } => {
            let (centre, radius) = common_view_ball(cameras).ok_or(TrainError::NoCommonView)?;
            let mut rng = SplitMix64::new(seed ^ 0x1417_5eed);
            let mut positions = Vec::with_capacity(*count);
            while positions.len() < *count {
                let p = Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
                if p.length_squared() <= 1.0 {
                    positions.push(centre + p * radius);
                }
            }
            let colors = vec![Vec3::splat(0.5); *count];
            (positions, colors)
        }
        Init::Points { positions, colors } => {
            if positions.len() != colors.len() {
                return Err(TrainError::PointColours {
                    positions: positions.len(),
                    colors: colors.len(),
                });
            }
            (positions.clone(), colors.clone())
        }
    };
    if positions.is_empty() {
        return Err(TrainError::NoPoints);
    }
    let n = positions.len();
    let mut params = GaussianParams::zeros(n, sh_degree);
    let dist2 = mean_sq_dist_to_3_nearest(&positions);
    let k = sh_coeffs_for_degree(sh_degree) * 3;
    for i in 0..n {
        params.positions[i] = positions[i];
        params.log_scales[i] = Vec3::splat(dist2[i].max(1e-7).sqrt().ln());
        params.rotations[i] = [1.0, 0.0, 0.0, 0.0];
        params.opacity_logits[i] = logit(0.1);
        let dc = crate::render::sh::rgb_to_dc(colors[i]);
        params.sh[i * k..i * k + 3].copy_from_slice(&dc.to_array());
    }
    Ok(params)
}

/// Mean squared distance of each point to its three nearest others (simple-knn `distCUDA2`),
/// with a uniform grid; points with fewer than three others use the ones there are.
fn mean_sq_dist_to_3_nearest(points: &[Vec3]) -> Vec<f32> {
    let n = points.len();
    if n < 2 {
        return vec![0.01; n];
    }
    let (lo, hi) = points.iter().fold((points[0], points[0]), |(a, b), &p| (a.min(p), b.max(p)));
    let size = (hi - lo).max(Vec3::splat(1e-6));
    // About two points per cell.
    let cell =
        ((size.x * size.y * size.z) * 2.0 / n as f32).cbrt().max(size.max_element() / 1024.0);
    let dims = ((size / cell).floor() + Vec3::ONE).as_uvec3().min(glam::UVec3::splat(1025));
    let idx = |p: Vec3| {
        ((p - lo) / cell).floor().as_ivec3().clamp(glam::IVec3::ZERO, dims.as_ivec3() - 1)
    };
    let flat = |c: glam::IVec3| {
        (c.x as usize) + dims.x as usize * (c.y as usize + dims.y as usize * c.z as usize)
    };
    let cells = dims.x as usize * dims.y as usize * dims.z as usize;
    let mut start = vec![0usize; cells + 1];
    for &p in points {
        start[flat(idx(p)) + 1] += 1;
    }
    for i in 0..cells {
        start[i + 1] += start[i];
    }
    let mut cursor = start.clone();
    let mut order = vec![0u32; n];
    for (i, &p) in points.iter().enumerate() {
        let c = flat(idx(p));
        order[cursor[c]] = i as u32;
        cursor[c] += 1;
    }
    use rayon::prelude::*;
    (0..n)
        .into_par_iter()
        .map(|i| {
            let p = points[i];
            let c = idx(p);
            let mut best = [f32::INFINITY; 3];
            let mut ring = 0i32;
            loop {
                // Visit the shell of cells at Chebyshev distance `ring`.
                for dz in -ring..=ring {
                    for dy in -ring..=ring {
                        for dx in -ring..=ring {
                            if dx.abs().max(dy.abs()).max(dz.abs()) != ring {
                                continue;
                            }
                            let q = c + glam::IVec3::new(dx, dy, dz);
                            if q.cmpge(glam::IVec3::ZERO).all() && q.cmplt(dims.as_ivec3()).all() {
                                let f = flat(q);
                                for &j in &order[start[f]..start[f + 1]] {
                                    if j as usize == i {
                                        continue;
                                    }
                                    let d = (points[j as usize] - p).length_squared();
                                    if d < best[2] {
                                        best[2] = d;
                                        best.sort_by(f32::total_cmp);
                                    }
                                }
                            }
                        }
                    }
                }
                // Cells beyond this ring are at least ring · cell away.
                let reach = ring as f32 * cell;
                let covered = ring >= dims.max_element() as i32;
                if (best[2] <= reach * reach) || covered {
                    break;
                }
                ring += 1;
            }
            let found: Vec<f32> = best.into_iter().filter(|d| d.is_finite()).collect();
            found.iter().sum::<f32>() / found.len().max(1) as f32
        })
        .collect()
}

/// A shuffled order of `n` views, renewed when used up (3DGS pops a random remaining view).
struct ViewOrder {
    rng: SplitMix64,
    order: Vec<usize>,
}

impl ViewOrder {
    fn next(&mut self, n: usize) -> usize {
        if self.order.is_empty() {
            self.order = (0..n).collect();
            // Fisher–Yates.
            for i in (1..n).rev() {
                let j = (self.rng.next_u64() % (i as u64 + 1)) as usize;
                self.order.swap(i, j);
            }
        }
        self.order.pop().unwrap_or(0)
    }
}

/// Trains Gaussians on the views of `train`, calling `progress` every [`PROGRESS_EVERY`]
/// iterations and at the end.
pub fn train(
    train: &Dataset,
    options: &TrainOptions,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainOutput, TrainError> {
    if train.views.is_empty() {
        return Err(TrainError::NoViews {
            root: train.root.display().to_string(),
            split: train.split.clone(),
        });
    }
    if train.background != options.background {
        return Err(TrainError::Background {
            dataset: train.background.name(),
            options: options.background.name(),
        });
    }
    if options.sh_degree > MAX_SH_DEGREE {
        return Err(TrainError::ShDegree(options.sh_degree));
    }
    for v in &train.views {
        let expected = v.camera.width as usize * v.camera.height as usize * 3;
        if v.rgb.len() != expected {
            return Err(TrainError::ViewSize {
                name: v.name.clone(),
                got: v.rgb.len(),
                width: v.camera.width,
                height: v.camera.height,
                expected,
            });
        }
    }
    let cameras: Vec<Camera> = train.views.iter().map(|v| v.camera).collect();
    let extent = scene_extent(&cameras);
    let mut params = initial_params(&options.init, &cameras, options.sh_degree, options.seed)?;
    let mut adam = Adam::new(&params);
    let mut stats = DensifyStats::new(params.len());
    let mut order =
        ViewOrder { rng: SplitMix64::new(options.seed ^ 0x5eed_0f0f_u64), order: Vec::new() };
    let lr = &options.learning_rates;
    let d = &options.densify;
    let background = Vec3::from(options.background.rgb());
    let mut sh_degree = 0;
    let mut ema_loss = 0.0f32;
    let mut ema_psnr = 0.0f32;
    let mut last = TrainProgress {
        iteration: 0,
        iterations: options.iterations,
        loss: 0.0,
        psnr: 0.0,
        gaussians: params.len(),
        sh_degree,
    };
    for iteration in 1..=options.iterations {
        if options.sh_interval > 0 && iteration % options.sh_interval == 0 {
            sh_degree = (sh_degree + 1).min(options.sh_degree);
        }
        let view = &train.views[order.next(train.views.len())];
        let raster = RasterOptions {
            background,
            near_plane: options.near_plane,
            sh_degree,
            cutoffs: Cutoffs::Hard,
            filter: options.filter,
        };
        let fwd = diff_raster::forward(&params, &view.camera, &raster);
        let (w, h) = (view.camera.width, view.camera.height);
        let (mut loss, d_rgb) =
            metrics::training_loss(&fwd.rgb, &view.rgb, w, h, options.lambda_dssim);
        let mut bwd = diff_raster::backward(&params, &fwd, &d_rgb);
        if options.aniso_weight > 0.0 {
            let (l_aniso, g_aniso) = anisotropy_loss(&params.log_scales, options.aniso_ratio);
            loss += options.aniso_weight * l_aniso;
            for (g, a) in bwd.grads.log_scales.iter_mut().zip(g_aniso) {
                *g += options.aniso_weight * a;
            }
        }
        if !loss.is_finite() {
            return Err(TrainError::Diverged { iteration, loss });
        }
        let step = StepRates {
            position: lr.position_at(iteration, options.iterations, extent),
            sh_dc: lr.sh_dc,
            sh_rest: lr.sh_rest,
            opacity: lr.opacity,
            scaling: lr.scaling,
            rotation: lr.rotation,
        };
        adam.step(&mut params, &bwd.grads, &step);

        if iteration < d.until_iter {
            stats.add_view(&fwd.radii, &bwd.view_space_grad_norm);
            if iteration > d.from_iter && d.interval > 0 && iteration % d.interval == 0 {
                let prune_large = iteration > d.opacity_reset_interval;
                let seed = options.seed ^ (iteration as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                densify::densify_and_prune(
                    &mut params,
                    &mut adam,
                    &mut stats,
                    extent,
                    d,
                    prune_large,
                    seed,
                );
            }
            // 3DGS also resets once at the start of densification on a white background.
            let white_start = options.background == Background::White && iteration == d.from_iter;
            if white_start
                || (d.opacity_reset_interval > 0 && iteration % d.opacity_reset_interval == 0)
            {
                densify::reset_opacity(&mut params, &mut adam);
            }
        }

        let psnr = metrics::psnr(&fwd.rgb, &view.rgb).min(99.0);
        if iteration == 1 {
            (ema_loss, ema_psnr) = (loss, psnr);
        } else {
            ema_loss = 0.4 * loss + 0.6 * ema_loss;
            ema_psnr = 0.4 * psnr + 0.6 * ema_psnr;
        }
        last = TrainProgress {
            iteration,
            iterations: options.iterations,
            loss: ema_loss,
            psnr: ema_psnr,
            gaussians: params.len(),
            sh_degree,
        };
        if iteration % PROGRESS_EVERY == 0 || iteration == options.iterations {
            progress(&last);
        }
    }
    Ok(TrainOutput { params, last, extent })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anisotropy_gradient_matches_finite_differences() {
        let mut rng = SplitMix64::new(3);
        let scales: Vec<Vec3> = (0..40)
            .map(|_| Vec3::new(rng.range(-4.0, -1.0), rng.range(-4.0, -1.0), rng.range(-4.0, -1.0)))
            .collect();
        let r = 3.0;
        let (loss, grad) = anisotropy_loss(&scales, r);
        // Some above and some below the ratio, so both branches count.
        let above = scales.iter().filter(|l| (l.max_element() - l.min_element()).exp() > r).count();
        assert!(above > 5 && above < 35, "{above}");
        assert!(loss > 0.0);
        let h = 1e-3f64;
        let f64_loss = |s: &[Vec3]| -> f64 {
            s.iter()
                .map(|l| {
                    let ratio = ((l.max_element() - l.min_element()) as f64).exp();
                    ratio.max(r as f64) - r as f64
                })
                .sum::<f64>()
                / s.len() as f64
        };
        assert!((f64_loss(&scales) - loss as f64).abs() < 1e-5);
        let mut worst = 0.0f64;
        for i in 0..scales.len() {
            for k in 0..3 {
                let mut up = scales.clone();
                up[i][k] += h as f32;
                let mut down = scales.clone();
                down[i][k] -= h as f32;
                let num = (f64_loss(&up) - f64_loss(&down)) / (2.0 * h);
                worst = worst.max((num - grad[i][k] as f64).abs());
                // A flipped sign would be off by twice the value, far above the tolerance.
                assert!((num - grad[i][k] as f64).abs() <= 1e-4 + 1e-2 * num.abs(), "{i} {k}");
            }
        }
        assert!(grad.iter().any(|g| g.length() > 0.05 / 40.0), "gradients too small to test");
        assert!(worst < 1e-4);
    }

    #[test]
    fn percentile_and_extent() {
        let l: Vec<Vec3> = (1..=100).map(|i| Vec3::new((i as f32).ln(), 0.0, 0.0)).collect();
        assert!((anisotropy_percentile(&l, 0.99) - 99.0).abs() < 1e-3);
        assert!((anisotropy_percentile(&l, 1.0) - 100.0).abs() < 1e-3);
        let cams: Vec<Camera> = (0..8)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / 8.0;
                Camera::look_at(
                    Vec3::new(3.0 * a.cos(), 0.0, 3.0 * a.sin()),
                    Vec3::ZERO,
                    Vec3::Y,
                    40.0,
                    64,
                    64,
                )
            })
            .collect();
        assert!((scene_extent(&cams) - 3.3).abs() < 1e-4);
        let (c, r) = common_view_ball(&cams).unwrap();
        assert!(c.length() < 1e-4, "{c:?}");
        // tan 20° = 0.364: ρ = 3 · 0.364 / √(1 + 0.364²) = 1.026.
        assert!((r - 1.026).abs() < 1e-3, "{r}");
        // Cameras looking away from each other share nothing.
        let away: Vec<Camera> = cams
            .iter()
            .map(|c| Camera::look_at(c.position(), c.position() * 2.0, Vec3::Y, 40.0, 64, 64))
            .collect();
        assert_eq!(common_view_ball(&away), None);
    }

    #[test]
    fn nearest_neighbour_distances_on_a_grid() {
        // Unit grid: the three nearest neighbours of an inner point are at distance 1.
        let mut pts = Vec::new();
        for x in 0..6 {
            for y in 0..6 {
                for z in 0..6 {
                    pts.push(Vec3::new(x as f32, y as f32, z as f32) * 0.5);
                }
            }
        }
        let d = mean_sq_dist_to_3_nearest(&pts);
        assert!(d.iter().all(|&v| (v - 0.25).abs() < 1e-6), "{:?}", &d[..8]);
        // Brute force on random points.
        let mut rng = SplitMix64::new(1);
        let pts: Vec<Vec3> = (0..500)
            .map(|_| Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(0.0, 0.2)))
            .collect();
        let d = mean_sq_dist_to_3_nearest(&pts);
        for i in (0..500).step_by(37) {
            let mut all: Vec<f32> =
                (0..500).filter(|&j| j != i).map(|j| (pts[j] - pts[i]).length_squared()).collect();
            all.sort_by(f32::total_cmp);
            let want = (all[0] + all[1] + all[2]) / 3.0;
            assert!((d[i] - want).abs() <= 1e-6 * want.max(1e-3), "{i}: {} vs {want}", d[i]);
        }
    }
}
