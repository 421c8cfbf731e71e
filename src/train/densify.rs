//! Adaptive density control of 3DGS (`GaussianModel.densify_and_prune`, `reset_opacity`): clone
//! small and split large Gaussians whose view-space positional gradient is large, prune
//! transparent and oversized ones, and reset opacities now and then.
//!
//! The Adam moments follow the parameters: new Gaussians start with zero moments, pruned rows
//! are removed from both.

use glam::Vec3;

use super::adam::Adam;
use super::params::GaussianParams;
use crate::scene::logit;
use crate::scene::procedural::SplitMix64;

/// When and how densification runs (3DGS `OptimizationParams`, iteration counts as options).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DensifyOptions {
    /// Densify after this iteration...
    pub from_iter: u32,
    /// ... and before this one.
    pub until_iter: u32,
    /// Every this many iterations.
    pub interval: u32,
    /// Mean view-space gradient norm (NDC units) above which a Gaussian is densified.
    pub grad_threshold: f32,
    /// Gaussians with max scale ≤ this fraction of the scene extent are cloned, larger ones split.
    pub percent_dense: f32,
    /// Gaussians below this opacity are pruned.
    pub min_opacity: f32,
    /// Opacities are reset to at most 0.01 every this many iterations (0: never).
    pub opacity_reset_interval: u32,
    /// After the first opacity reset, Gaussians whose screen radius exceeded this (pixels) are
    /// pruned...
    pub max_screen_radius: f32,
    /// ... and so are those larger than this fraction of the scene extent.
    pub max_world_fraction: f32,
    /// No densification step takes the count above this (the largest gradients go first).
    pub max_gaussians: usize,
}

impl Default for DensifyOptions {
    fn default() -> Self {
        Self {
            from_iter: 500,
            until_iter: 15_000,
            interval: 100,
            grad_threshold: 0.0002,
            percent_dense: 0.01,
            min_opacity: 0.005,
            opacity_reset_interval: 3000,
            max_screen_radius: 20.0,
            max_world_fraction: 0.1,
            max_gaussians: 2_000_000,
        }
    }
}

/// Per-Gaussian statistics gathered between densification steps.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DensifyStats {
    /// Sum of view-space gradient norms over the views in which the Gaussian was visible.
    pub grad_sum: Vec<f32>,
    /// Number of those views.
    pub views: Vec<u32>,
    /// Largest screen radius seen (pixels).
    pub max_radius: Vec<f32>,
}

impl DensifyStats {
    pub fn new(n: usize) -> Self {
        Self { grad_sum: vec![0.0; n], views: vec![0; n], max_radius: vec![0.0; n] }
    }

    /// Adds one rendered view: `radii` 0 for Gaussians not visible in it.
    pub fn add_view(&mut self, radii: &[f32], grad_norms: &[f32]) {
        for i in 0..self.grad_sum.len() {
            if radii[i] > 0.0 {
                self.grad_sum[i] += grad_norms[i];
                self.views[i] += 1;
                self.max_radius[i] = self.max_radius[i].max(radii[i]);
            }
        }
    }

    fn mean_grad(&self, i: usize) -> f32 {
        if self.views[i] == 0 { 0.0 } else { self.grad_sum[i] / self.views[i] as f32 }
    }
}

/// What one densification step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
}

/// Appends `count` rows of zero moments (new Gaussians start fresh, as in 3DGS).
fn append_zero_moments(adam: &mut Adam, count: usize) {
    let sh = adam.m.sh_stride();
    for moments in [&mut adam.m, &mut adam.v] {
        let n = moments.len() + count;
        moments.positions.resize(n, Vec3::ZERO);
        moments.log_scales.resize(n, Vec3::ZERO);
        moments.rotations.resize(n, [0.0; 4]);
        moments.opacity_logits.resize(n, 0.0);
        moments.sh.resize(n * sh, 0.0);
    }
}

/// A standard normal sample (Box–Muller).
fn normal(rng: &mut SplitMix64) -> f32 {
    let u1 = 1.0 - rng.next_f32(); // (0, 1]
    let u2 = rng.next_f32();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// 3DGS `densify_and_prune`: clone, split, then prune; resets the statistics.
///
/// `prune_large` turns on the screen-radius and world-size rules (3DGS: after the first opacity
/// reset). `seed` fixes the split samples.
pub fn densify_and_prune(
    params: &mut GaussianParams,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    extent: f32,
    options: &DensifyOptions,
    prune_large: bool,
    seed: u64,
) -> DensifyReport {
    let n = params.len();
    let dense_limit = options.percent_dense * extent;
    let mut candidates: Vec<(f32, usize)> = (0..n)
        .map(|i| (stats.mean_grad(i), i))
        .filter(|&(g, _)| g >= options.grad_threshold)
        .collect();
    // Largest gradients first, index as the tie-break, so a cap keeps the most needed ones.
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut budget = options.max_gaussians.saturating_sub(n);
    let mut clone = Vec::new();
    let mut split = Vec::new();
    for &(_, i) in &candidates {
        let large = params.scale(i).max_element() > dense_limit;
        // A split adds one Gaussian net (two samples replace the original), a clone adds one.
        if budget == 0 {
            break;
        }
        budget -= 1;
        if large { split.push(i) } else { clone.push(i) }
    }
    clone.sort_unstable();
    split.sort_unstable();

    let original = params.clone();
    for &i in &clone {
        params.push_from(&original, i);
    }
    // Two samples per split Gaussian, drawn from it, with scale / 1.6 (3DGS N = 2, 0.8·N).
    let mut rng = SplitMix64::new(seed);
    for _sample in 0..2 {
        for &i in &split {
            let s = original.scale(i);
            let z = Vec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng));
            let at = original.positions[i] + original.rotation(i) * (s * z);
            params.push_from(&original, i);
            let last = params.len() - 1;
            params.positions[last] = at;
            params.log_scales[last] = (s / 1.6).map(f32::ln);
        }
    }
    append_zero_moments(adam, clone.len() + 2 * split.len());

    // Prune: the split originals, the transparent, and (later) the oversized.
    let total = params.len();
    let mut keep = vec![true; total];
    for &i in &split {
        keep[i] = false;
    }
    let world_limit = options.max_world_fraction * extent;
    let mut pruned = 0;
    for (i, kept) in keep.iter_mut().enumerate() {
        if !*kept {
            continue;
        }
        let transparent = params.opacity(i) < options.min_opacity;
        // New Gaussians inherit their origin's screen radius, as 3DGS pads with zeros: not big.
        let big_on_screen = i < n && stats.max_radius[i] > options.max_screen_radius;
        let big_in_world = params.scale(i).max_element() > world_limit;
        if transparent || (prune_large && (big_on_screen || big_in_world)) {
            *kept = false;
            pruned += 1;
        }
    }
    params.retain(&keep);
    adam.m.retain(&keep);
    adam.v.retain(&keep);
    *stats = DensifyStats::new(params.len());
    DensifyReport { cloned: clone.len(), split: split.len(), pruned }
}

/// 3DGS `reset_opacity`: opacity = min(opacity, 0.01), with fresh Adam moments for it.
pub fn reset_opacity(params: &mut GaussianParams, adam: &mut Adam) {
    let cap = logit(0.01);
    for l in &mut params.opacity_logits {
        *l = l.min(cap);
    }
    adam.reset_opacity();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(n: usize) -> GaussianParams {
        let mut p = GaussianParams::zeros(n, 1);
        for i in 0..n {
            p.positions[i] = Vec3::new(i as f32, 0.0, 0.0);
            p.rotations[i] = [1.0, 0.0, 0.0, 0.0];
            p.opacity_logits[i] = 2.0;
            p.log_scales[i] = Vec3::splat(0.01f32.ln());
            p.sh[i * 12] = i as f32;
        }
        p
    }

    #[test]
    fn clone_small_split_large_and_prune() {
        let extent = 2.0;
        let options = DensifyOptions::default();
        let mut p = params(5);
        // 0: small, large gradient → clone. 1: large, large gradient → split. 2: large gradient
        // but seen in no view → untouched. 3: transparent → pruned. 4: nothing.
        p.log_scales[1] = Vec3::new(0.1f32.ln(), 0.05f32.ln(), 0.02f32.ln());
        p.opacity_logits[3] = logit(0.001);
        let mut adam = Adam::new(&p);
        adam.m.opacity_logits.fill(1.0);
        let mut stats = DensifyStats::new(5);
        let radii = [3.0, 3.0, 0.0, 3.0, 3.0];
        stats.add_view(&radii, &[0.001, 0.0005, 1.0, 0.0, 0.0001]);
        stats.add_view(&radii, &[0.0, 0.0, 1.0, 0.0, 0.0001]);
        assert!((stats.mean_grad(0) - 0.0005).abs() < 1e-9);
        let before = p.clone();
        let report = densify_and_prune(&mut p, &mut adam, &mut stats, extent, &options, false, 7);
        assert_eq!(report, DensifyReport { cloned: 1, split: 1, pruned: 1 });
        // Kept: 0, 2, 4, the clone of 0, two samples of 1.
        assert_eq!(p.len(), 6);
        p.check_lengths().unwrap();
        assert_eq!(
            p.positions[..3],
            [before.positions[0], before.positions[2], before.positions[4]]
        );
        assert_eq!(p.positions[3], before.positions[0]);
        assert_eq!(p.sh_of(3), before.sh_of(0));
        for s in 4..6 {
            assert_eq!(p.sh_of(s), before.sh_of(1));
            let want = before.scale(1) / 1.6;
            assert!((p.scale(s) - want).abs().max_element() < 1e-6);
            // Drawn from the original: within a few of its standard deviations.
            let d = p.positions[s] - before.positions[1];
            assert!(d.abs().max_element() < 0.5 && d.length() > 0.0, "{d:?}");
        }
        assert_ne!(p.positions[4], p.positions[5]);
        // Moments follow: old rows keep theirs, new rows start at zero.
        assert_eq!(adam.m.len(), 6);
        assert_eq!(adam.m.opacity_logits, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(stats, DensifyStats::new(6));
    }

    #[test]
    fn large_gaussians_are_pruned_only_when_asked() {
        let options = DensifyOptions::default();
        let mut p = params(3);
        p.log_scales[1] = Vec3::splat(0.5f32.ln()); // > 0.1 · extent 2
        let run = |prune_large: bool, radius: f32| {
            let mut q = p.clone();
            let mut adam = Adam::new(&q);
            let mut stats = DensifyStats::new(3);
            stats.add_view(&[1.0, 1.0, radius], &[0.0; 3]);
            densify_and_prune(&mut q, &mut adam, &mut stats, 2.0, &options, prune_large, 1);
            q.len()
        };
        assert_eq!(run(false, 50.0), 3);
        assert_eq!(run(true, 5.0), 2, "world-size rule");
        assert_eq!(run(true, 50.0), 1, "screen-radius rule too");
    }

    #[test]
    fn the_cap_keeps_the_largest_gradients() {
        let options = DensifyOptions { max_gaussians: 6, ..DensifyOptions::default() };
        let mut p = params(5);
        let mut adam = Adam::new(&p);
        let mut stats = DensifyStats::new(5);
        stats.add_view(&[1.0; 5], &[0.001, 0.003, 0.002, 0.0, 0.0]);
        let r = densify_and_prune(&mut p, &mut adam, &mut stats, 2.0, &options, false, 1);
        assert_eq!(r.cloned, 1);
        assert_eq!(p.positions[5], Vec3::new(1.0, 0.0, 0.0));
    }

    #[test]
    fn opacity_reset_caps_at_one_percent() {
        let mut p = params(2);
        p.opacity_logits = vec![3.0, -6.0];
        let mut adam = Adam::new(&p);
        adam.v.opacity_logits.fill(2.0);
        reset_opacity(&mut p, &mut adam);
        assert!((p.opacity(0) - 0.01).abs() < 1e-6);
        assert_eq!(p.opacity_logits[1], -6.0);
        assert_eq!(adam.v.opacity_logits, [0.0, 0.0]);
    }
}
