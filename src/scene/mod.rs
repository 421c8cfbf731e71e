//! Gaussian scene data as a structure of arrays, with the 3DGS activations.
//!
//! Values are stored as a trained 3DGS PLY holds them (logit opacity, log scale, unnormalised
//! quaternion) so that a read-write round trip is bit-exact; the accessors apply the activations of
//! `reference/gaussian-splatting.md`.

pub mod fill;
pub mod load;
pub mod ply;
pub mod prepare;
pub mod procedural;
pub mod repair;
pub mod splat;

use glam::{Mat3, Quat, Vec3};

pub use crate::math::Covariance;

/// Highest spherical-harmonics degree 3DGS uses.
pub const MAX_SH_DEGREE: u32 = 3;

/// SH coefficients per colour channel for a degree: (degree + 1)².
pub const fn sh_coeffs_for_degree(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Why a scene's arrays do not describe one set of Gaussians. The readers never build such a
/// scene, so it points at a bug in the code that assembled the arrays, not at a scene file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InconsistentScene {
    #[error("SH degree {degree} is above {MAX_SH_DEGREE}")]
    ShDegree { degree: u32 },
    #[error("{array} has {found} entries, expected {expected}")]
    Length { array: &'static str, found: usize, expected: usize },
}

/// A 3D Gaussian Splatting scene, one entry per Gaussian in every array.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GaussianScene {
    /// Centres in the scene's world frame.
    pub positions: Vec<Vec3>,
    /// `nx ny nz` when the source file had them (usually zero; carried for round trips only).
    pub normals: Option<Vec<Vec3>>,
    /// Spherical-harmonics degree, 0..=3.
    pub sh_degree: u32,
    /// SH coefficients, coefficient-major with RGB interleaved:
    /// `sh[(i * coeffs + k) * 3 + channel]`, `coeffs = (sh_degree + 1)²`, k = 0 is the DC term.
    /// (A PLY stores `f_rest` channel-major; the readers and writers convert.)
    pub sh: Vec<f32>,
    /// Opacity logits; the opacity is `sigmoid(logit)`.
    pub opacity_logits: Vec<f32>,
    /// Natural-log scales; the scale is `exp(log_scale)`.
    pub log_scales: Vec<Vec3>,
    /// Quaternions as stored, `[w, x, y, z]`, not necessarily normalised.
    pub rotations: Vec<[f32; 4]>,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }
    /// Half the length of the box's diagonal.
    pub fn radius(&self) -> f32 {
        0.5 * self.size().length()
    }
}

/// Logistic sigmoid, the 3DGS opacity activation.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of [`sigmoid`], clamped so 0 and 1 map to finite logits.
pub fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

/// Rotation matrix of a `[w, x, y, z]` quaternion, normalised first (3DGS `computeCov3D`).
/// A zero quaternion gives the identity.
pub fn rotation_matrix(q: [f32; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    let n = (w * w + x * x + y * y + z * z).sqrt();
    if !n.is_finite() || n <= 0.0 {
        return Mat3::IDENTITY;
    }
    Mat3::from_quat(Quat::from_xyzw(x / n, y / n, z / n, w / n))
}

impl GaussianScene {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// SH coefficients per channel, `(sh_degree + 1)²`.
    pub fn sh_coeffs(&self) -> usize {
        sh_coeffs_for_degree(self.sh_degree)
    }

    /// Activated opacity of Gaussian `i`.
    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }

    /// Activated (linear) scale of Gaussian `i`.
    pub fn scale(&self, i: usize) -> Vec3 {
        self.log_scales[i].exp()
    }

    /// World covariance Σ = R S Sᵀ Rᵀ of Gaussian `i`.
    pub fn covariance(&self, i: usize) -> Covariance {
        Covariance::from_scale_rotation(self.scale(i), rotation_matrix(self.rotations[i]))
    }

    /// The SH coefficients of Gaussian `i` (`coeffs * 3` values, layout as in [`Self::sh`]).
    pub fn sh_of(&self, i: usize) -> &[f32] {
        let n = self.sh_coeffs() * 3;
        &self.sh[i * n..(i + 1) * n]
    }

    /// Bounding box of the centres, or `None` for an empty scene.
    pub fn bounds(&self) -> Option<Aabb> {
        let first = *self.positions.first()?;
        let (min, max) =
            self.positions.iter().fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p)));
        Some(Aabb { min, max })
    }

    /// Activated opacities of every Gaussian.
    pub fn opacities(&self) -> Vec<f32> {
        self.opacity_logits.iter().map(|&l| sigmoid(l)).collect()
    }

    /// World covariances of every Gaussian.
    pub fn covariances(&self) -> Vec<Covariance> {
        (0..self.len()).map(|i| self.covariance(i)).collect()
    }

    /// Checks that every array has one entry per Gaussian; readers call it before returning.
    pub fn check_lengths(&self) -> Result<(), InconsistentScene> {
        let n = self.len();
        let k = self.sh_coeffs() * 3;
        let bad = |array: &'static str, found: usize, expected: usize| {
            Err(InconsistentScene::Length { array, found, expected })
        };
        if self.sh_degree > MAX_SH_DEGREE {
            return Err(InconsistentScene::ShDegree { degree: self.sh_degree });
        }
        if let Some(nrm) = &self.normals
            && nrm.len() != n
        {
            return bad("normals", nrm.len(), n);
        }
        if self.sh.len() != n * k {
            return bad("sh", self.sh.len(), n * k);
        }
        if self.opacity_logits.len() != n {
            return bad("opacity", self.opacity_logits.len(), n);
        }
        if self.log_scales.len() != n {
            return bad("scales", self.log_scales.len(), n);
        }
        if self.rotations.len() != n {
            return bad("rotations", self.rotations.len(), n);
        }
        Ok(())
    }

    /// Keeps only the Gaussians for which `keep(i)` is true, in order.
    pub fn retain_indices(&mut self, keep: impl Fn(usize) -> bool) {
        let k = self.sh_coeffs() * 3;
        let idx: Vec<usize> = (0..self.len()).filter(|&i| keep(i)).collect();
        if idx.len() == self.len() {
            return;
        }
        let pick = |v: &Vec<Vec3>| idx.iter().map(|&i| v[i]).collect::<Vec<_>>();
        self.positions = pick(&self.positions);
        self.log_scales = pick(&self.log_scales);
        if let Some(nrm) = &self.normals {
            self.normals = Some(pick(nrm));
        }
        self.opacity_logits = idx.iter().map(|&i| self.opacity_logits[i]).collect();
        self.rotations = idx.iter().map(|&i| self.rotations[i]).collect();
        self.sh = idx.iter().flat_map(|&i| self.sh[i * k..(i + 1) * k].iter().copied()).collect();
    }
}
