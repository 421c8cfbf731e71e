//! Adam with the per-group learning rates and the position schedule of 3DGS
//! (`train.py`, `GaussianModel.training_setup`, `get_expon_lr_func`).
//!
//! The moments have the shape of the parameters, so densification copies and drops their rows
//! with the parameters' own functions; a new Gaussian starts with zero moments and the shared
//! step count, as 3DGS's `cat_tensors_to_optimizer` does.

use glam::Vec3;
use rayon::prelude::*;

use super::params::GaussianParams;

/// β1, β2 and ε of 3DGS (`torch.optim.Adam(..., eps=1e-15)`).
pub const BETA1: f32 = 0.9;
pub const BETA2: f32 = 0.999;
pub const EPSILON: f32 = 1e-15;

/// Learning rates of the parameter groups (3DGS `OptimizationParams`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearningRates {
    /// Position lr at the first and last step, times the scene extent (exponential decay).
    pub position_init: f32,
    pub position_final: f32,
    /// SH degree 0 (3DGS `feature_lr`).
    pub sh_dc: f32,
    /// Higher SH degrees (3DGS: feature_lr / 20).
    pub sh_rest: f32,
    /// Opacity logits: 0.05 as in the original 3DGS release (later versions use 0.025).
    pub opacity: f32,
    /// Log scales.
    pub scaling: f32,
    /// Raw quaternions.
    pub rotation: f32,
}

impl Default for LearningRates {
    fn default() -> Self {
        Self {
            position_init: 1.6e-4,
            position_final: 1.6e-6,
            sh_dc: 2.5e-3,
            sh_rest: 2.5e-3 / 20.0,
            opacity: 0.05,
            scaling: 5e-3,
            rotation: 1e-3,
        }
    }
}

impl LearningRates {
    /// 3DGS `get_expon_lr_func` without delay: log-linear from `position_init · extent` at step 0
    /// to `position_final · extent` at `max_steps`, constant after.
    pub fn position_at(&self, step: u32, max_steps: u32, extent: f32) -> f32 {
        let t = if max_steps == 0 { 1.0 } else { (step as f64 / max_steps as f64).min(1.0) };
        let (a, b) = ((self.position_init * extent) as f64, (self.position_final * extent) as f64);
        (a.ln() * (1.0 - t) + b.ln() * t).exp() as f32
    }
}

/// Adam moments for every parameter and the step count.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// First moments (shape of the parameters).
    pub m: GaussianParams,
    /// Second moments.
    pub v: GaussianParams,
    /// Steps taken so far.
    pub step: u32,
}

/// The learning rates of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRates {
    pub position: f32,
    pub sh_dc: f32,
    pub sh_rest: f32,
    pub opacity: f32,
    pub scaling: f32,
    pub rotation: f32,
}

/// One Adam update of a run of values with a single learning rate (torch's formulation).
fn update(values: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], lr: f32, c: Bias) {
    for (((p, &g), m), v) in values.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = BETA1 * *m + (1.0 - BETA1) * g;
        *v = BETA2 * *v + (1.0 - BETA2) * g * g;
        let denom = v.sqrt() / c.sqrt_c2 + EPSILON;
        *p -= lr / c.c1 * *m / denom;
    }
}

#[derive(Clone, Copy)]
struct Bias {
    c1: f32,
    sqrt_c2: f32,
}

fn flat4(v: &mut [[f32; 4]]) -> &mut [f32] {
    v.as_flattened_mut()
}

/// [`par_update`] for vector-valued parameters.
fn par_update3(
    values: &mut [Vec3],
    grads: &[Vec3],
    m: &mut [Vec3],
    v: &mut [Vec3],
    lr: f32,
    c: Bias,
) {
    values
        .par_chunks_mut(CHUNK)
        .zip(grads.par_chunks(CHUNK))
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .for_each(|(((p, g), m), v)| {
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                update(p.as_mut(), g.as_ref(), m.as_mut(), v.as_mut(), lr, c);
            }
        });
}

/// Chunk length of the parallel updates; the result does not depend on it (element-wise).
const CHUNK: usize = 4096;

fn par_update(values: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], lr: f32, c: Bias) {
    values
        .par_chunks_mut(CHUNK)
        .zip(grads.par_chunks(CHUNK))
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .for_each(|(((p, g), m), v)| update(p, g, m, v, lr, c));
}

impl Adam {
    /// Zero moments for `params`.
    pub fn new(params: &GaussianParams) -> Self {
        Self {
            m: GaussianParams::zeros(params.len(), params.sh_degree),
            v: GaussianParams::zeros(params.len(), params.sh_degree),
            step: 0,
        }
    }

    /// One step on every parameter with its group's learning rate.
    pub fn step(&mut self, params: &mut GaussianParams, grads: &GaussianParams, lr: &StepRates) {
        self.step += 1;
        let t = self.step as i32;
        let c = Bias { c1: 1.0 - BETA1.powi(t), sqrt_c2: (1.0 - BETA2.powi(t)).sqrt() };
        let (m, v) = (&mut self.m, &mut self.v);
        par_update3(
            &mut params.positions,
            &grads.positions,
            &mut m.positions,
            &mut v.positions,
            lr.position,
            c,
        );
        par_update3(
            &mut params.log_scales,
            &grads.log_scales,
            &mut m.log_scales,
            &mut v.log_scales,
            lr.scaling,
            c,
        );
        par_update(
            flat4(&mut params.rotations),
            grads.rotations.as_flattened(),
            flat4(&mut m.rotations),
            flat4(&mut v.rotations),
            lr.rotation,
            c,
        );
        par_update(
            &mut params.opacity_logits,
            &grads.opacity_logits,
            &mut m.opacity_logits,
            &mut v.opacity_logits,
            lr.opacity,
            c,
        );
        // SH: the first three values of each Gaussian are the DC term.
        let k = params.sh_stride();
        params
            .sh
            .par_chunks_mut(k)
            .zip(grads.sh.par_chunks(k))
            .zip(m.sh.par_chunks_mut(k))
            .zip(v.sh.par_chunks_mut(k))
            .with_min_len(256)
            .for_each(|(((p, g), m), v)| {
                update(&mut p[..3], &g[..3], &mut m[..3], &mut v[..3], lr.sh_dc, c);
                update(&mut p[3..], &g[3..], &mut m[3..], &mut v[3..], lr.sh_rest, c);
            });
    }

    /// Zeroes the opacity moments (3DGS `reset_opacity` replaces the tensor and its state).
    pub fn reset_opacity(&mut self) {
        self.m.opacity_logits.fill(0.0);
        self.v.opacity_logits.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_steps_match_a_hand_computation() {
        // One value per group; Adam's first step moves by lr · sign(g) (m̂ = g, v̂ = g²).
        let mut p = GaussianParams::zeros(1, 1);
        p.positions[0] = Vec3::new(1.0, 2.0, 3.0);
        let mut g = GaussianParams::zeros(1, 1);
        g.positions[0] = Vec3::new(0.5, -2.0, 0.0);
        g.opacity_logits[0] = 3.0;
        g.sh[0] = 1.0;
        g.sh[5] = -1.0;
        g.rotations[0] = [0.0, 0.0, 0.0, -4.0];
        g.log_scales[0] = Vec3::new(0.0, 1.0, 0.0);
        let lr = StepRates {
            position: 0.1,
            sh_dc: 0.01,
            sh_rest: 0.001,
            opacity: 0.05,
            scaling: 0.02,
            rotation: 0.03,
        };
        let mut adam = Adam::new(&p);
        let before = p.clone();
        adam.step(&mut p, &g, &lr);
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(close(p.positions[0].x, 0.9) && close(p.positions[0].y, 2.1));
        assert_eq!(p.positions[0].z, 3.0, "zero gradient, zero moment: no move");
        assert!(close(p.opacity_logits[0], -0.05));
        assert!(close(p.sh[0], -0.01) && close(p.sh[5], 0.001));
        assert!(close(p.rotations[0][3], 0.03));
        assert!(close(p.log_scales[0].y, -0.02));

        // Second step with gradient g2 on x: m = 0.9·0.1·0.5·... computed in f64 by hand.
        let (g1, g2) = (0.5f64, -0.25f64);
        let m = 0.9 * (0.1 * g1) + 0.1 * g2;
        let v = 0.999 * (0.001 * g1 * g1) + 0.001 * g2 * g2;
        let (c1, c2) = (1.0 - 0.9f64.powi(2), 1.0 - 0.999f64.powi(2));
        let want = 0.9 - 0.1 / c1 * m / ((v.sqrt() / c2.sqrt()) + 1e-15);
        g.positions[0] = Vec3::new(g2 as f32, 0.0, 0.0);
        adam.step(&mut p, &g, &lr);
        assert!((p.positions[0].x as f64 - want).abs() < 1e-6, "{} vs {want}", p.positions[0].x);
        assert_ne!(before, p);
    }

    #[test]
    fn position_schedule_decays_exponentially() {
        let lr = LearningRates::default();
        let extent = 2.0;
        assert!((lr.position_at(0, 1000, extent) - 3.2e-4).abs() < 1e-9);
        assert!((lr.position_at(1000, 1000, extent) - 3.2e-6).abs() < 1e-11);
        assert!((lr.position_at(5000, 1000, extent) - 3.2e-6).abs() < 1e-11);
        // Halfway is the geometric mean.
        assert!((lr.position_at(500, 1000, extent) - 3.2e-5).abs() < 1e-9);
    }
}
