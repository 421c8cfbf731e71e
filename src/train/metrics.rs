//! Image metrics (PSNR, SSIM), the 3DGS training loss with its exact gradient, and the evaluation
//! of a scene against a dataset split.
//!
//! Images are `width · height · 3` linear RGB values, row-major from the top-left pixel.
//!
//! SSIM follows 3DGS `utils/loss_utils.py::ssim` (Wang et al. 2004 with a Gaussian window): an
//! 11×11 window with σ = 1.5 (normalised), C1 = 0.01², C2 = 0.03², every channel on its own, local
//! statistics from `conv2d(…, padding = 5)` — zero padding, so near the border the window's weights
//! sum to less than one — and the mean of the SSIM map over channels and pixels. The 2D window is the
//! outer product of the 1D one and zero padding separates, so two 1D passes give the same sums.
//!
//! The gradient is the adjoint of that computation (what autograd of the conv form gives): with
//! μ = G∗x, s_xx = G∗x², s_xy = G∗(x·y), σ² = s_xx − μ², σ_xy = s_xy − μ_x μ_y, each pixel's SSIM
//! value S has partials a = ∂S/∂μ_x, b = ∂S/∂s_xx, c = ∂S/∂s_xy, and
//! ∂SSIM/∂x = (Gᵀ∗a + 2x·(Gᵀ∗b) + y·(Gᵀ∗c)) / N, where Gᵀ∗ is the same zero-padded blur (G is
//! symmetric).

use glam::Vec3;
use rayon::prelude::*;

use super::dataset::{Background, Dataset, View};
use crate::render::renderer::BackendError;
use crate::render::{Camera, RenderOptions, Renderer, SceneSplats, ScreenFilter, SplatInput};
use crate::scene::GaussianScene;

/// Side of the SSIM window (3DGS `window_size`).
pub const SSIM_WINDOW: usize = 11;
/// Standard deviation of the SSIM window in pixels.
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM stabilisers for a dynamic range of 1: (0.01·L)², (0.03·L)².
pub const SSIM_C1: f32 = 0.01 * 0.01;
pub const SSIM_C2: f32 = 0.03 * 0.03;
/// λ of the 3DGS loss (1 − λ)·L1 + λ·(1 − SSIM).
pub const DEFAULT_SSIM_LAMBDA: f32 = 0.2;

const RADIUS: usize = SSIM_WINDOW / 2;

/// Peak signal-to-noise ratio in dB for values in [0, 1]: 10·log10(1 / MSE), the MSE over every
/// value of both images. Identical images give `f32::INFINITY`.
///
/// # Panics
/// When the images differ in length.
pub fn psnr(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "psnr: images of different lengths");
    if a.is_empty() {
        return f32::INFINITY;
    }
    let sum: f64 = a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum();
    let mse = sum / a.len() as f64;
    if mse == 0.0 { f32::INFINITY } else { (10.0 * (1.0 / mse).log10()) as f32 }
}

/// Mean SSIM of two RGB images (3DGS conventions, see the module documentation).
///
/// # Panics
/// When a slice does not hold `width · height · 3` values.
pub fn ssim(a: &[f32], b: &[f32], width: u32, height: u32) -> f32 {
    ssim_and_gradient(a, b, width, height, false).0
}

/// The 3DGS training loss (1 − λ)·L1 + λ·(1 − SSIM) of `pred` against `target`, L1 the mean
/// absolute difference, and its gradient with respect to every value of `pred`. Where a value
/// equals its target the L1 part's subgradient 0 is used.
///
/// # Panics
/// When a slice does not hold `width · height · 3` values.
pub fn training_loss(
    pred: &[f32],
    target: &[f32],
    width: u32,
    height: u32,
    lambda: f32,
) -> (f32, Vec<f32>) {
    let n = pred.len();
    let (ssim_value, mut grad) = if lambda != 0.0 {
        ssim_and_gradient(pred, target, width, height, true)
    } else {
        check_sizes(pred, target, width, height);
        (1.0, vec![0.0; n])
    };
    let inv_n = 1.0 / n as f32;
    let l1_weight = (1.0 - lambda) * inv_n;
    let mut l1_sum = 0.0f64;
    for ((g, &p), &t) in grad.iter_mut().zip(pred).zip(target) {
        let d = p - t;
        l1_sum += d.abs() as f64;
        // d(1 − SSIM)/dp = −dSSIM/dp.
        let l1_grad = if d > 0.0 {
            l1_weight
        } else if d < 0.0 {
            -l1_weight
        } else {
            0.0
        };
        *g = l1_grad - lambda * *g;
    }
    let l1 = (l1_sum / n as f64) as f32;
    ((1.0 - lambda) * l1 + lambda * (1.0 - ssim_value), grad)
}

fn check_sizes(a: &[f32], b: &[f32], width: u32, height: u32) {
    let n = width as usize * height as usize * 3;
    assert!(a.len() == n && b.len() == n, "image sizes: {} and {}, expected {n}", a.len(), b.len());
}

/// The normalised 1D Gaussian of the SSIM window (3DGS `gaussian(window_size, sigma)`).
pub fn ssim_window_1d() -> [f32; SSIM_WINDOW] {
    let mut g = [0.0f64; SSIM_WINDOW];
    for (i, v) in g.iter_mut().enumerate() {
        let d = i as f64 - RADIUS as f64;
        *v = (-(d * d) / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = g.iter().sum();
    g.map(|v| (v / sum) as f32)
}

/// Mean SSIM and, when asked, dSSIM/da for every value of `a`.
fn ssim_and_gradient(
    a: &[f32],
    b: &[f32],
    width: u32,
    height: u32,
    with_gradient: bool,
) -> (f32, Vec<f32>) {
    check_sizes(a, b, width, height);
    let (w, h) = (width as usize, height as usize);
    let pixels = w * h;
    if pixels == 0 {
        return (1.0, Vec::new());
    }
    let window = ssim_window_1d();
    let inv_n = 1.0 / (3 * pixels) as f32;
    let per_channel: Vec<(f64, Vec<f32>)> = (0..3)
        .into_par_iter()
        .map(|c| {
            let x: Vec<f32> = a.iter().skip(c).step_by(3).copied().collect();
            let y: Vec<f32> = b.iter().skip(c).step_by(3).copied().collect();
            let xx: Vec<f32> = x.iter().map(|v| v * v).collect();
            let yy: Vec<f32> = y.iter().map(|v| v * v).collect();
            let xy: Vec<f32> = x.iter().zip(&y).map(|(u, v)| u * v).collect();
            // Fifteen independent blurs (five per channel) keep every core busy.
            let [mu_x, mu_y, s_xx, s_yy, s_xy] = blur_planes([&x, &y, &xx, &yy, &xy], w, h, window);
            let mut sum = 0.0f64;
            // Per-pixel partials (scaled by 1/N) for the backward blurs, reusing the buffers.
            let (mut da, mut db, mut dc) = (mu_x, s_xx, s_xy);
            for i in 0..pixels {
                let (mx, my) = (da[i], mu_y[i]);
                let var_x = db[i] - mx * mx;
                let var_y = s_yy[i] - my * my;
                let cov = dc[i] - mx * my;
                let a1 = 2.0 * mx * my + SSIM_C1;
                let b1 = mx * mx + my * my + SSIM_C1;
                let a2 = 2.0 * cov + SSIM_C2;
                let b2 = var_x + var_y + SSIM_C2;
                let s = (a1 * a2) / (b1 * b2);
                sum += s as f64;
                if with_gradient {
                    // S = (a1 / b1)·(a2 / b2); partials in (μx, σx², σxy), then the chain rule
                    // through σx² = s_xx − μx², σxy = s_xy − μx·μy.
                    let ds_dmu = 2.0 * a2 / (b1 * b2) * (my - mx * a1 / b1);
                    let ds_dvar = -s / b2;
                    let ds_dcov = 2.0 * a1 / (b1 * b2);
                    da[i] = (ds_dmu - 2.0 * mx * ds_dvar - my * ds_dcov) * inv_n;
                    db[i] = ds_dvar * inv_n;
                    dc[i] = ds_dcov * inv_n;
                }
            }
            if !with_gradient {
                return (sum, Vec::new());
            }
            let [da, db, dc] = blur_planes([&da, &db, &dc], w, h, window);
            let grad = (0..pixels).map(|i| da[i] + 2.0 * x[i] * db[i] + y[i] * dc[i]).collect();
            (sum, grad)
        })
        .collect();
    let total: f64 = per_channel.iter().map(|(s, _)| s).sum();
    let mean = (total / (3 * pixels) as f64) as f32;
    if !with_gradient {
        return (mean, Vec::new());
    }
    let mut grad = vec![0.0f32; 3 * pixels];
    for (c, (_, g)) in per_channel.iter().enumerate() {
        for (i, v) in g.iter().enumerate() {
            grad[3 * i + c] = *v;
        }
    }
    (mean, grad)
}

/// Blurs each plane, in parallel.
fn blur_planes<const K: usize>(
    planes: [&[f32]; K],
    width: usize,
    height: usize,
    window: [f32; SSIM_WINDOW],
) -> [Vec<f32>; K] {
    let mut out: [Vec<f32>; K] = std::array::from_fn(|_| Vec::new());
    out.par_iter_mut()
        .zip(planes)
        .for_each(|(o, plane)| *o = Blur::new(width, height, window).apply(plane));
    out
}

/// The separable, zero-padded Gaussian blur of one channel plane, with its scratch buffer.
struct Blur {
    width: usize,
    height: usize,
    window: [f32; SSIM_WINDOW],
    rows: Vec<f32>,
}

impl Blur {
    fn new(width: usize, height: usize, window: [f32; SSIM_WINDOW]) -> Self {
        Self { width, height, window, rows: vec![0.0; width * height] }
    }

    fn apply(&mut self, plane: &[f32]) -> Vec<f32> {
        self.apply_map(|i| plane[i])
    }

    /// Blurs the plane whose value at index i is `value(i)`.
    fn apply_map(&mut self, value: impl Fn(usize) -> f32) -> Vec<f32> {
        let (w, h) = (self.width, self.height);
        let g = self.window;
        let mut line = vec![0.0f32; w];
        // Horizontal pass, one tap at a time over the pixels whose tap lands inside the row (taps
        // outside read zero), so the inner loops run over contiguous slices and vectorise.
        for row in 0..h {
            for (x, v) in line.iter_mut().enumerate() {
                *v = value(row * w + x);
            }
            let out = &mut self.rows[row * w..(row + 1) * w];
            out.fill(0.0);
            for (k, &weight) in g.iter().enumerate() {
                // Output x reads input x + k − RADIUS.
                let (dst_start, src_start) =
                    if k < RADIUS { (RADIUS - k, 0) } else { (0, k - RADIUS) };
                let len = w.saturating_sub(dst_start.max(src_start));
                let dst = &mut out[dst_start..dst_start + len];
                for (d, s) in dst.iter_mut().zip(&line[src_start..src_start + len]) {
                    *d += weight * s;
                }
            }
        }
        // Vertical pass, whole rows at a time so the inner loop vectorises.
        let mut out = vec![0.0f32; w * h];
        for row in 0..h {
            let lo = row.saturating_sub(RADIUS);
            let hi = (row + RADIUS).min(h - 1);
            let dst = &mut out[row * w..(row + 1) * w];
            for src_row in lo..=hi {
                let weight = g[src_row + RADIUS - row];
                let src = &self.rows[src_row * w..(src_row + 1) * w];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += weight * s;
                }
            }
        }
        out
    }
}

/// PSNR and SSIM of one rendered view.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ImageScore {
    pub name: String,
    /// dB; infinite (written `null` in JSON) for a perfect match.
    pub psnr: f32,
    pub ssim: f32,
}

/// A scene's scores on a dataset split: per image, and the means over the images (the mean of the
/// per-image PSNRs, as 3DGS `metrics.py` reports).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Evaluation {
    pub split: String,
    pub background: Background,
    pub images: Vec<ImageScore>,
    pub mean_psnr: f32,
    pub mean_ssim: f32,
}

/// Renders `input` from `camera` on `background` with `renderer` through `filter` (the one the
/// scene was trained with): `width · height · 3` values clamped to [0, 1], as 3DGS clamps a
/// render before scoring it.
pub fn render_input_rgb(
    renderer: &mut dyn Renderer,
    input: &SplatInput,
    camera: &Camera,
    background: Background,
    filter: ScreenFilter,
) -> Result<Vec<f32>, BackendError> {
    let background = Vec3::from(background.rgb());
    let options = RenderOptions { background, filter, ..RenderOptions::default() };
    let (image, _) = renderer.render(input, camera, &options)?;
    Ok(image
        .rgba
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .map(|v| v.clamp(0.0, 1.0))
        .collect())
}

/// Renders every view of `dataset` on its background and scores it against the ground truth.
pub fn evaluate(
    renderer: &mut dyn Renderer,
    scene: &GaussianScene,
    dataset: &Dataset,
    filter: ScreenFilter,
) -> Result<Evaluation, BackendError> {
    evaluate_each(renderer, scene, dataset, filter, |_, _, _| {})
}

/// [`evaluate`], calling `visit(view, rendered_rgb, score)` after each view (to report progress or
/// keep the renders).
pub fn evaluate_each(
    renderer: &mut dyn Renderer,
    scene: &GaussianScene,
    dataset: &Dataset,
    filter: ScreenFilter,
    mut visit: impl FnMut(&View, &[f32], &ImageScore),
) -> Result<Evaluation, BackendError> {
    let splats = SceneSplats::new(scene);
    score_views(renderer, &splats.input(), dataset, filter, |i, rendered, score| {
        visit(&dataset.views[i], rendered, score)
    })
}

/// Renders `input` from every view of `dataset` on its background and scores it against the
/// ground truth; `visit(view index, rendered_rgb, score)` sees each view.
pub fn score_views(
    renderer: &mut dyn Renderer,
    input: &SplatInput,
    dataset: &Dataset,
    filter: ScreenFilter,
    mut visit: impl FnMut(usize, &[f32], &ImageScore),
) -> Result<Evaluation, BackendError> {
    let mut images = Vec::with_capacity(dataset.views.len());
    for (i, view) in dataset.views.iter().enumerate() {
        let camera = &view.camera;
        let rendered = render_input_rgb(renderer, input, camera, dataset.background, filter)?;
        let (w, h) = (view.camera.width, view.camera.height);
        let score = ImageScore {
            name: view.name.clone(),
            psnr: psnr(&rendered, &view.rgb),
            ssim: ssim(&rendered, &view.rgb, w, h),
        };
        visit(i, &rendered, &score);
        images.push(score);
    }
    let mean = |f: fn(&ImageScore) -> f32| {
        if images.is_empty() {
            return f32::NAN;
        }
        (images.iter().map(|s| f(s) as f64).sum::<f64>() / images.len() as f64) as f32
    };
    let (mean_psnr, mean_ssim) = (mean(|s| s.psnr), mean(|s| s.ssim));
    Ok(Evaluation {
        split: dataset.split.clone(),
        background: dataset.background,
        images,
        mean_psnr,
        mean_ssim,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::scene::procedural::SplitMix64;

    fn random_image(rng: &mut SplitMix64, width: u32, height: u32) -> Vec<f32> {
        (0..width * height * 3).map(|_| rng.next_f32()).collect()
    }

    /// Straightforward SSIM in f64: for every pixel and channel, the 11×11 window's weighted sums
    /// over the in-bounds pixels (zero padding), then the SSIM formula; no separable passes.
    fn ssim_direct(a: &[f64], b: &[f64], width: usize, height: usize) -> f64 {
        let mut g = [0.0f64; 11];
        for (i, v) in g.iter_mut().enumerate() {
            *v = (-((i as f64 - 5.0).powi(2)) / (2.0 * 1.5 * 1.5)).exp();
        }
        let s: f64 = g.iter().sum();
        let g = g.map(|v| v / s);
        let (c1, c2) = (1e-4, 9e-4);
        let mut total = 0.0;
        for c in 0..3 {
            for py in 0..height as i64 {
                for px in 0..width as i64 {
                    let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                    for dy in -5..=5i64 {
                        for dx in -5..=5i64 {
                            let (qx, qy) = (px + dx, py + dy);
                            if qx < 0 || qy < 0 || qx >= width as i64 || qy >= height as i64 {
                                continue;
                            }
                            let wgt = g[(dx + 5) as usize] * g[(dy + 5) as usize];
                            let i = (qy as usize * width + qx as usize) * 3 + c;
                            mx += wgt * a[i];
                            my += wgt * b[i];
                            sxx += wgt * a[i] * a[i];
                            syy += wgt * b[i] * b[i];
                            sxy += wgt * a[i] * b[i];
                        }
                    }
                    let (vx, vy, cov) = (sxx - mx * mx, syy - my * my, sxy - mx * my);
                    total += (2.0 * mx * my + c1) * (2.0 * cov + c2)
                        / ((mx * mx + my * my + c1) * (vx + vy + c2));
                }
            }
        }
        total / (3 * width * height) as f64
    }

    fn loss_direct(p: &[f64], t: &[f64], width: usize, height: usize, lambda: f64) -> f64 {
        let l1 = p.iter().zip(t).map(|(a, b)| (a - b).abs()).sum::<f64>() / p.len() as f64;
        (1.0 - lambda) * l1 + lambda * (1.0 - ssim_direct(p, t, width, height))
    }

    fn to_f64(v: &[f32]) -> Vec<f64> {
        v.iter().map(|&x| x as f64).collect()
    }

    #[test]
    fn window_matches_the_3dgs_gaussian() {
        let g = ssim_window_1d();
        assert!((g.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // exp(−25/4.5) / Σ and the centre weight 1 / Σ, Σ = Σ_{d=−5..5} exp(−d²/4.5) = 3.759942…
        assert!((g[5] - 0.266_011_7).abs() < 1e-6, "{}", g[5]);
        assert!((g[0] - 0.001_028_4).abs() < 1e-6, "{}", g[0]);
        assert_eq!(g[0], g[10]);
    }

    #[test]
    fn identical_images_score_one_and_infinite_psnr() {
        let mut rng = SplitMix64::new(3);
        let a = random_image(&mut rng, 17, 9);
        assert!((ssim(&a, &a, 17, 9) - 1.0).abs() < 1e-6);
        assert_eq!(psnr(&a, &a), f32::INFINITY);
    }

    #[test]
    fn psnr_of_a_known_error() {
        // Every value off by 0.1: MSE 0.01, PSNR 20 dB.
        let a = vec![0.5f32; 30];
        let b = vec![0.6f32; 30];
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-4, "{}", psnr(&a, &b));
        // Half off by 0.2: MSE 0.02, PSNR 10·log10(50) = 16.9897 dB.
        let c: Vec<f32> = (0..30).map(|i| if i % 2 == 0 { 0.5 } else { 0.7 }).collect();
        assert!((psnr(&a, &c) - 16.989_7).abs() < 1e-3);
    }

    #[test]
    fn constant_images_reduce_to_the_luminance_term_with_zero_padding() {
        // Constant images a and b: with zero padding every window sum is a·s_p, s_p = u(px)·u(py)
        // the in-bounds weight (u(k) the 1D weights of the taps inside the image), so
        // μx = a·s, μy = b·s, σx² = a²·s(1 − s), σy² = b²·s(1 − s), σxy = ab·s(1 − s).
        // Where the whole window fits (s = 1) SSIM is the luminance term (2ab + C1)/(a² + b² + C1).
        let (w, h) = (23u32, 15u32);
        let (a, b) = (0.2f64, 0.6f64);
        let g: Vec<f64> = {
            let g: Vec<f64> = (0..11).map(|i| (-((i as f64 - 5.0).powi(2)) / 4.5).exp()).collect();
            let s: f64 = g.iter().sum();
            g.iter().map(|v| v / s).collect()
        };
        let inside = |k: usize, n: usize| -> f64 {
            (0..11).filter(|&t| (k + t).checked_sub(5).is_some_and(|q| q < n)).map(|t| g[t]).sum()
        };
        let (c1, c2) = (1e-4, 9e-4);
        let mut expected = 0.0;
        for py in 0..h as usize {
            for px in 0..w as usize {
                let s = inside(px, w as usize) * inside(py, h as usize);
                let v = s * (1.0 - s);
                let (mx, my) = (a * s, b * s);
                expected += (2.0 * mx * my + c1) * (2.0 * a * b * v + c2)
                    / ((mx * mx + my * my + c1) * ((a * a + b * b) * v + c2));
            }
        }
        expected /= (w * h) as f64;
        let ia = vec![a as f32; (w * h * 3) as usize];
        let ib = vec![b as f32; (w * h * 3) as usize];
        let got = ssim(&ia, &ib, w, h);
        // f32 as in 3DGS: inside, σ² = s_xx − μ² is a difference of nearly equal numbers, and its
        // rounding (~1e-8) is not small against C2 = 9e-4; hence 1e-4 rather than 1e-6.
        assert!((got as f64 - expected).abs() < 1e-4, "{got} vs {expected}");
        // The centre pixel alone, for the record: (2·0.12 + 1e-4)/(0.4 + 1e-4) = 0.600_100_0.
        let luminance = (2.0 * a * b + c1) / (a * a + b * b + c1);
        assert!((luminance - 0.600_099_98).abs() < 1e-7, "{luminance}");
        // The borders lower it below the luminance term (σ's from zero padding).
        assert!((got as f64) < luminance);
    }

    #[test]
    fn ssim_matches_a_direct_window_reference() {
        let mut rng = SplitMix64::new(11);
        for (w, h) in [(12u32, 10u32), (31, 7), (40, 33)] {
            let a = random_image(&mut rng, w, h);
            // A correlated pair: b = 0.7·a + 0.3·noise, so SSIM is well inside (0, 1).
            let b: Vec<f32> = a.iter().map(|&v| 0.7 * v + 0.3 * rng.next_f32()).collect();
            let expected = ssim_direct(&to_f64(&a), &to_f64(&b), w as usize, h as usize);
            let got = ssim(&a, &b, w, h);
            assert!((got as f64 - expected).abs() < 2e-6, "{w}×{h}: {got} vs {expected}");
            assert!(expected > 0.2 && expected < 0.95, "{expected}");
        }
    }

    /// The analytic gradient against central differences of the independent f64 loss, at every
    /// value of a random 12×10 image, for λ = 0.2, 0 and 1.
    #[test]
    fn training_loss_gradient_matches_finite_differences() {
        let (w, h) = (12u32, 10u32);
        let mut rng = SplitMix64::new(5);
        let target = random_image(&mut rng, w, h);
        // Keep every |pred − target| ≥ 0.05, away from the L1 kink, so central differences with
        // step 1e-5 never straddle it.
        let pred: Vec<f32> = target
            .iter()
            .map(|&t| {
                let d = rng.range(0.05, 0.4);
                if t > 0.5 { t - d } else { t + d }
            })
            .collect();
        let p64 = to_f64(&pred);
        let t64 = to_f64(&target);
        for lambda in [0.2f32, 0.0, 1.0] {
            let (loss, grad) = training_loss(&pred, &target, w, h, lambda);
            let direct = loss_direct(&p64, &t64, w as usize, h as usize, lambda as f64);
            assert!((loss as f64 - direct).abs() < 1e-6, "λ {lambda}: {loss} vs {direct}");
            let scale = grad.iter().fold(0.0f32, |m, g| m.max(g.abs())) as f64;
            let step = 1e-5;
            let mut worst = 0.0f64;
            for i in 0..pred.len() {
                let mut p = p64.clone();
                p[i] += step;
                let up = loss_direct(&p, &t64, w as usize, h as usize, lambda as f64);
                p[i] -= 2.0 * step;
                let down = loss_direct(&p, &t64, w as usize, h as usize, lambda as f64);
                let fd = (up - down) / (2.0 * step);
                let err = (grad[i] as f64 - fd).abs();
                // 0.01 % of the value, with a floor at 1e-5 of the largest gradient for f32 noise.
                let tolerance = 1e-4 * fd.abs() + 1e-5 * scale;
                assert!(
                    err <= tolerance,
                    "λ {lambda}, value {i}: analytic {} vs finite difference {fd}",
                    grad[i]
                );
                worst = worst.max(err / (fd.abs() + 1e-5 * scale));
            }
            println!("λ {lambda}: worst relative gradient error {worst:.2e}");
        }
    }

    #[test]
    fn ssim_gradient_has_the_direction_that_raises_ssim() {
        // A step along the gradient of −loss (λ = 1) raises SSIM: the sign convention is right.
        let (w, h) = (20u32, 16u32);
        let mut rng = SplitMix64::new(8);
        let target = random_image(&mut rng, w, h);
        let pred = random_image(&mut rng, w, h);
        let (loss, grad) = training_loss(&pred, &target, w, h, 1.0);
        let stepped: Vec<f32> = pred.iter().zip(&grad).map(|(p, g)| p - 0.5 * g).collect();
        let (after, _) = training_loss(&stepped, &target, w, h, 1.0);
        assert!(after < loss, "{after} !< {loss}");
        assert!((1.0 - loss - ssim(&pred, &target, w, h)).abs() < 1e-6);
    }

    /// At the trainer's image size, the fast path agrees with the direct reference, and λ = 1
    /// gives 1 − SSIM. Prints the time per call (not asserted: tests never judge speed).
    #[test]
    fn training_loss_at_200_by_200_matches_the_reference() {
        let mut rng = SplitMix64::new(1);
        let target = random_image(&mut rng, 200, 200);
        let pred: Vec<f32> = target.iter().map(|&v| 0.8 * v + 0.2 * rng.next_f32()).collect();
        let expected = ssim_direct(&to_f64(&pred), &to_f64(&target), 200, 200);
        let (loss, grad) = training_loss(&pred, &target, 200, 200, 1.0);
        assert!((1.0 - loss as f64 - expected).abs() < 1e-5, "{loss} vs 1 − {expected}");
        assert_eq!(grad.len(), 200 * 200 * 3);
        let calls = 20;
        let start = std::time::Instant::now();
        for _ in 0..calls {
            std::hint::black_box(training_loss(&pred, &target, 200, 200, DEFAULT_SSIM_LAMBDA));
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / calls as f64;
        println!("training_loss at 200×200: {ms:.2} ms per call");
    }
}
