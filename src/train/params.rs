//! The trainable parameters of a scene, stored as a 3DGS PLY stores them (and as the optimiser
//! sees them): positions, log scales, raw quaternions `[w, x, y, z]`, opacity logits and SH
//! coefficients in the [`GaussianScene`] layout.
//!
//! The same structure also holds gradients and Adam moments, so densification can copy and
//! remove rows of all of them with one set of functions.

use glam::{Mat3, Vec3};

use crate::scene::{
    GaussianScene, InconsistentScene, rotation_matrix, sh_coeffs_for_degree, sigmoid,
};

/// Trainable Gaussians, one entry per Gaussian in every array (structure of arrays).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GaussianParams {
    /// Centres, world frame.
    pub positions: Vec<Vec3>,
    /// Natural-log scales; the scale is `exp(log_scale)`.
    pub log_scales: Vec<Vec3>,
    /// Quaternions `[w, x, y, z]` as optimised, not normalised.
    pub rotations: Vec<[f32; 4]>,
    /// Opacity logits; the opacity is `sigmoid(logit)`.
    pub opacity_logits: Vec<f32>,
    /// The SH degree the coefficients are stored for (the most training will use).
    pub sh_degree: u32,
    /// SH coefficients, `sh[(i * coeffs + k) * 3 + channel]` with `coeffs = (sh_degree + 1)²`.
    pub sh: Vec<f32>,
}

impl GaussianParams {
    /// `n` Gaussians with every value zero (the shape of gradients and Adam moments).
    pub fn zeros(n: usize, sh_degree: u32) -> Self {
        Self {
            positions: vec![Vec3::ZERO; n],
            log_scales: vec![Vec3::ZERO; n],
            rotations: vec![[0.0; 4]; n],
            opacity_logits: vec![0.0; n],
            sh_degree,
            sh: vec![0.0; n * sh_coeffs_for_degree(sh_degree) * 3],
        }
    }

    /// The stored values of a scene, unchanged (normals are dropped).
    pub fn from_scene(scene: &GaussianScene) -> Self {
        Self {
            positions: scene.positions.clone(),
            log_scales: scene.log_scales.clone(),
            rotations: scene.rotations.clone(),
            opacity_logits: scene.opacity_logits.clone(),
            sh_degree: scene.sh_degree,
            sh: scene.sh.clone(),
        }
    }

    /// A scene with exactly these stored values, ready for [`crate::scene::load::save_ply`].
    pub fn to_scene(&self) -> GaussianScene {
        GaussianScene {
            positions: self.positions.clone(),
            normals: None,
            sh_degree: self.sh_degree,
            sh: self.sh.clone(),
            opacity_logits: self.opacity_logits.clone(),
            log_scales: self.log_scales.clone(),
            rotations: self.rotations.clone(),
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// SH values per Gaussian, `(sh_degree + 1)² · 3`.
    pub fn sh_stride(&self) -> usize {
        sh_coeffs_for_degree(self.sh_degree) * 3
    }

    /// The SH coefficients of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[f32] {
        let k = self.sh_stride();
        &self.sh[i * k..(i + 1) * k]
    }

    /// Activated scale of Gaussian `i`.
    pub fn scale(&self, i: usize) -> Vec3 {
        self.log_scales[i].exp()
    }

    /// Rotation of Gaussian `i` from its normalised quaternion (identity for a zero quaternion).
    pub fn rotation(&self, i: usize) -> Mat3 {
        rotation_matrix(self.rotations[i])
    }

    /// Activated opacity of Gaussian `i`.
    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }

    /// Checks that every array has one entry per Gaussian and the degree is at most 3.
    pub fn check_lengths(&self) -> Result<(), InconsistentScene> {
        self.to_scene().check_lengths()
    }

    /// Appends Gaussian `i` of `other` (same SH degree) to `self`.
    pub fn push_from(&mut self, other: &Self, i: usize) {
        self.positions.push(other.positions[i]);
        self.log_scales.push(other.log_scales[i]);
        self.rotations.push(other.rotations[i]);
        self.opacity_logits.push(other.opacity_logits[i]);
        self.sh.extend_from_slice(other.sh_of(i));
    }

    /// Keeps the Gaussians whose `keep` entry is true, in order.
    pub fn retain(&mut self, keep: &[bool]) {
        let k = self.sh_stride();
        let mut w = 0;
        for (r, &kept) in keep.iter().enumerate().take(self.len()) {
            if !kept {
                continue;
            }
            if w != r {
                self.positions[w] = self.positions[r];
                self.log_scales[w] = self.log_scales[r];
                self.rotations[w] = self.rotations[r];
                self.opacity_logits[w] = self.opacity_logits[r];
                self.sh.copy_within(r * k..(r + 1) * k, w * k);
            }
            w += 1;
        }
        self.positions.truncate(w);
        self.log_scales.truncate(w);
        self.rotations.truncate(w);
        self.opacity_logits.truncate(w);
        self.sh.truncate(w * k);
    }

    /// Sets every value to zero, keeping the shape.
    pub fn fill_zero(&mut self) {
        self.positions.fill(Vec3::ZERO);
        self.log_scales.fill(Vec3::ZERO);
        self.rotations.fill([0.0; 4]);
        self.opacity_logits.fill(0.0);
        self.sh.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::procedural::{Builtin, generate};

    #[test]
    fn scene_round_trip_keeps_stored_values() {
        let mut scene = generate(Builtin::Torus, 50, 3, 4);
        let params = GaussianParams::from_scene(&scene);
        params.check_lengths().unwrap();
        assert_eq!(params.to_scene(), scene);
        // Activations agree with the scene's accessors.
        for i in [0, 17, 49] {
            assert_eq!(params.scale(i), scene.scale(i));
            assert_eq!(params.opacity(i), scene.opacity(i));
            assert_eq!(params.sh_of(i), scene.sh_of(i));
            let r = params.rotation(i);
            assert!((r.determinant() - 1.0).abs() < 1e-5);
        }
        // Normals are not a training parameter.
        scene.normals = Some(vec![Vec3::X; 50]);
        assert_eq!(GaussianParams::from_scene(&scene).to_scene().normals, None);
    }

    #[test]
    fn retain_and_push_move_whole_rows() {
        let p = GaussianParams::from_scene(&generate(Builtin::Ball, 6, 1, 2));
        let mut q = p.clone();
        q.retain(&[true, false, true, false, false, true]);
        assert_eq!(q.len(), 3);
        q.check_lengths().unwrap();
        for (new, old) in [(0, 0), (1, 2), (2, 5)] {
            assert_eq!(q.positions[new], p.positions[old]);
            assert_eq!(q.rotations[new], p.rotations[old]);
            assert_eq!(q.opacity_logits[new], p.opacity_logits[old]);
            assert_eq!(q.log_scales[new], p.log_scales[old]);
            assert_eq!(q.sh_of(new), p.sh_of(old));
        }
        q.push_from(&p, 4);
        assert_eq!(q.sh_of(3), p.sh_of(4));
        q.check_lengths().unwrap();
        let z = GaussianParams::zeros(4, 2);
        z.check_lengths().unwrap();
        assert_eq!(z.sh.len(), 4 * 27);
    }
}
