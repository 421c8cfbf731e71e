//! Symmetric 3×3 covariance matrices stored as six numbers.

use glam::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// A symmetric 3×3 matrix `[xx, xy, xz, yy, yz, zz]` (the layout 3DGS and PhysGaussian use for
/// `cov3D`), in the world frame unless stated otherwise. Plain data: a slice of them is the
/// flat f32 array the GPU kernels read.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    Serialize,
    Deserialize,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(transparent)]
pub struct Covariance(pub [f32; 6]);

impl Covariance {
    pub const fn new(xx: f32, xy: f32, xz: f32, yy: f32, yz: f32, zz: f32) -> Self {
        Self([xx, xy, xz, yy, yz, zz])
    }

    /// An isotropic covariance σ² I.
    pub fn isotropic(sigma: f32) -> Self {
        let s = sigma * sigma;
        Self::new(s, 0.0, 0.0, s, 0.0, s)
    }

    /// Σ = R S Sᵀ Rᵀ with S = diag(scale).
    pub fn from_scale_rotation(scale: Vec3, rotation: Mat3) -> Self {
        let m = rotation * Mat3::from_diagonal(scale);
        Self::from_mat3(&(m * m.transpose()))
    }

    /// The symmetric part of `m`, read from its upper triangle.
    pub fn from_mat3(m: &Mat3) -> Self {
        // glam is column-major: m.col(j)[i] is row i, column j.
        Self::new(m.x_axis.x, m.y_axis.x, m.z_axis.x, m.y_axis.y, m.z_axis.y, m.z_axis.z)
    }

    pub fn to_mat3(&self) -> Mat3 {
        let [xx, xy, xz, yy, yz, zz] = self.0;
        Mat3::from_cols(Vec3::new(xx, xy, xz), Vec3::new(xy, yy, yz), Vec3::new(xz, yz, zz))
    }

    /// M Σ Mᵀ: the covariance after the linear map `m` (paper Eq. 8 with m = F).
    pub fn transformed(&self, m: &Mat3) -> Self {
        Self::from_mat3(&(*m * self.to_mat3() * m.transpose()))
    }

    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_rotation_round_trip() {
        let r = Mat3::from_rotation_z(0.7) * Mat3::from_rotation_x(-0.3);
        let c = Covariance::from_scale_rotation(Vec3::new(1.0, 2.0, 3.0), r);
        // Eigenvalues are the squared scales: trace and determinant pin them.
        let m = c.to_mat3();
        assert!((m.x_axis.x + m.y_axis.y + m.z_axis.z - 14.0).abs() < 1e-4);
        assert!((m.determinant() - 36.0).abs() < 1e-3);
        // Transforming by R back to axis-aligned gives diag(1, 4, 9).
        let d = c.transformed(&r.transpose()).0;
        let want = [1.0, 0.0, 0.0, 4.0, 0.0, 9.0];
        for (a, b) in d.iter().zip(want) {
            assert!((a - b).abs() < 1e-4, "{d:?}");
        }
    }
}
