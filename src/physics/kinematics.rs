//! Gaussian kinematics (paper Sec. 3.4–3.6): how a particle's deformation moves its Gaussian's
//! covariance and the orientation of its spherical harmonics, and the map back to world space for the
//! rasteriser.
//!
//! Two modes: the total form a = F A⁰ Fᵀ with R from F = R S (Eq. 8, 9), and the incremental form
//! a ← a + dt (∇v a + a ∇vᵀ), R ← polar((I + dt ∇v) R) (Eq. 10), which needs no total F.
//! The rasteriser evaluates colour at d' = Rᵀ d with R in world space: Qᵀ R Q for a scene turned by Q
//! before simulation (the official code forgets the conjugation).

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use crate::math::svd::polar;
use crate::scene::Covariance;
use crate::scene::prepare::SimTransform;

/// a = F A⁰ Fᵀ (Eq. 8).
pub fn deformed_covariance(a0: &Covariance, f: &Mat3) -> Covariance {
    a0.transformed(f)
}

/// One explicit step of the rate form ȧ = ∇v a + a ∇vᵀ (Eq. 10).
pub fn advance_covariance(a: &Covariance, grad_v: &Mat3, dt: f32) -> Covariance {
    let m = a.to_mat3();
    let la = *grad_v * m;
    // ∇v a + a ∇vᵀ = L a + (L a)ᵀ, symmetric by construction.
    Covariance::from_mat3(&(m + dt * (la + la.transpose())))
}

/// The rotation of the polar decomposition of (I + dt ∇v) R (Sec. 3.6).
pub fn advance_rotation(r: &Mat3, grad_v: &Mat3, dt: f32) -> Mat3 {
    polar(&((Mat3::IDENTITY + dt * *grad_v) * *r)).0
}

/// R of F = R S (Eq. 9): the local rotation the harmonics follow. A proper rotation even for an
/// inverted F (the SVD keeps det U = det V = +1).
pub fn sh_rotation(f: &Mat3) -> Mat3 {
    polar(f).0
}

/// Render inputs in world space from the total deformation gradients: positions, covariances
/// Qᵀ (F A⁰ Fᵀ) Q / s² and view rotations Qᵀ R Q, one per particle, in particle order.
///
/// `x_sim`, `f` and `a0_sim` must have the same length.
pub fn world_render_state(
    transform: &SimTransform,
    x_sim: &[Vec3],
    f: &[Mat3],
    a0_sim: &[Covariance],
) -> (Vec<Vec3>, Vec<Covariance>, Vec<Mat3>) {
    assert!(x_sim.len() == f.len() && f.len() == a0_sim.len(), "mismatched particle arrays");
    let positions = x_sim.par_iter().map(|&x| transform.point_to_world(x)).collect();
    let (covariances, rotations) = f
        .par_iter()
        .zip(a0_sim.par_iter())
        .map(|(f, a0)| {
            let a = transform.covariance_to_world(&deformed_covariance(a0, f));
            (a, transform.rotation_to_world(&sh_rotation(f)))
        })
        .unzip();
    (positions, covariances, rotations)
}

/// Render inputs in world space from the incremental state: current sim-space covariances `a_sim`
/// and rotations `r_sim` (Eq. 10).
pub fn world_render_state_incremental(
    transform: &SimTransform,
    x_sim: &[Vec3],
    a_sim: &[Covariance],
    r_sim: &[Mat3],
) -> (Vec<Vec3>, Vec<Covariance>, Vec<Mat3>) {
    assert!(x_sim.len() == a_sim.len() && a_sim.len() == r_sim.len(), "mismatched particle arrays");
    let positions = x_sim.par_iter().map(|&x| transform.point_to_world(x)).collect();
    let covariances = a_sim.par_iter().map(|a| transform.covariance_to_world(a)).collect();
    let rotations = r_sim.par_iter().map(|r| transform.rotation_to_world(r)).collect();
    (positions, covariances, rotations)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    fn mat_err(a: &Mat3, b: &Mat3) -> f32 {
        (*a - *b).to_cols_array().iter().fold(0.0f32, |m, x| m.max(x.abs()))
    }

    fn cov_err(a: &Covariance, b: &Covariance) -> f32 {
        a.0.iter().zip(b.0).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
    }

    fn block_covariances() -> Vec<Covariance> {
        (0..8)
            .map(|i| {
                let r = Mat3::from_rotation_z(0.3 * i as f32) * Mat3::from_rotation_x(0.7);
                Covariance::from_scale_rotation(Vec3::new(0.02, 0.05, 0.01 + 0.01 * i as f32), r)
            })
            .collect()
    }

    /// exp(L t) in f64 by scaling and squaring a Taylor series.
    fn expm(l: &Mat3, t: f64) -> Mat3 {
        let a = l.as_dmat3() * (t / 1024.0);
        let (mut sum, mut term) = (DMat3::IDENTITY, DMat3::IDENTITY);
        for k in 1..20 {
            term = term * a * (1.0 / k as f64);
            sum += term;
        }
        for _ in 0..10 {
            sum = sum * sum;
        }
        sum.as_mat3()
    }

    #[test]
    fn rigid_rotation_gives_r_a_rt_and_r() {
        let r = Mat3::from_rotation_y(0.9) * Mat3::from_rotation_z(-1.3);
        for a0 in block_covariances() {
            let a = deformed_covariance(&a0, &r);
            let want = Covariance::from_mat3(&(r * a0.to_mat3() * r.transpose()));
            assert!(cov_err(&a, &want) < 1e-6, "{a:?} vs {want:?}");
        }
        assert!(mat_err(&sh_rotation(&r), &r) < 1e-6);
        // A rotation of 180° minus a little (ill-conditioned for naive polar iterations).
        let r2 = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 3.1);
        assert!(mat_err(&sh_rotation(&r2), &r2) < 1e-6);
    }

    #[test]
    fn sheared_block_gives_f_a_ft() {
        let f = Mat3::from_cols(
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.4, 1.0, 0.0),
            Vec3::new(0.0, -0.2, 1.1),
        );
        for a0 in block_covariances() {
            let a = deformed_covariance(&a0, &f);
            let want = f * a0.to_mat3() * f.transpose();
            assert!(cov_err(&a, &Covariance::from_mat3(&want)) < 1e-7);
            // Symmetric and positive: the determinant scales by det(F)².
            let ratio = a.to_mat3().determinant() / a0.to_mat3().determinant();
            assert!((ratio / f.determinant().powi(2) - 1.0).abs() < 1e-3, "{ratio}");
        }
        // R of a pure shear is a proper rotation and R S = F.
        let (r, s) = polar(&f);
        assert!((r.determinant() - 1.0).abs() < 1e-5);
        assert!(mat_err(&(r * s), &f) < 1e-5);
        assert!(mat_err(&sh_rotation(&f), &r) < 1e-7);
    }

    #[test]
    fn incremental_and_total_f_agree_on_a_smooth_motion() {
        // Steady rotation about z plus a mild shear: ∇v = L is constant, F(t) = exp(L t).
        let w = Mat3::from_cols(Vec3::new(0.0, 1.5, 0.0), Vec3::new(-1.5, 0.0, 0.0), Vec3::ZERO);
        let shear = Mat3::from_cols(Vec3::ZERO, Vec3::new(0.2, 0.0, 0.0), Vec3::new(0.0, 0.1, 0.0));
        let l = w + shear;
        let (dt, steps) = (1e-4f32, 10_000);
        for a0 in block_covariances() {
            let mut a = a0;
            for _ in 0..steps {
                a = advance_covariance(&a, &l, dt);
            }
            let total = deformed_covariance(&a0, &expm(&l, dt as f64 * steps as f64));
            let scale = a0.0.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            let err = cov_err(&a, &total) / scale;
            assert!(err < 1e-3, "relative covariance error {err}");
        }

        // Rotations: with a stretch that commutes with the spin, polar(F) is exactly exp(W t), which
        // the incremental update integrates.
        let stretch = Mat3::from_diagonal(Vec3::new(0.3, 0.3, -0.2));
        let l = w + stretch;
        let mut r = Mat3::IDENTITY;
        for _ in 0..steps {
            r = advance_rotation(&r, &l, dt);
        }
        let f = expm(&l, dt as f64 * steps as f64);
        let err = mat_err(&r, &sh_rotation(&f));
        assert!(err < 1e-3, "rotation error {err}");
        assert!((r.determinant() - 1.0).abs() < 1e-4);
    }

    #[test]
    fn world_render_state_matches_hand_computation() {
        // Q: 90° about x (y → z, z → −y); s = 0.5; t = (1, 1, 1).
        let q = Mat3::from_cols(Vec3::X, Vec3::Z, -Vec3::Y);
        let t = SimTransform { rotation: q, scale: 0.5, translation: Vec3::ONE };
        // Sim point (1, 1.5, 1): world = Qᵀ (0, 0.5, 0) / 0.5 = Qᵀ (0, 1, 0) = (0, 0, −1).
        let x_sim = [Vec3::new(1.0, 1.5, 1.0)];
        // F: stretch ×2 along sim x; rotation part identity.
        let f = [Mat3::from_diagonal(Vec3::new(2.0, 1.0, 1.0))];
        // A⁰ = diag(0.01, 0.04, 0.09) in sim space.
        let a0 = [Covariance::new(0.01, 0.0, 0.0, 0.04, 0.0, 0.09)];
        let (pos, cov, rot) = world_render_state(&t, &x_sim, &f, &a0);
        assert!((pos[0] - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-6, "{:?}", pos[0]);
        // F A⁰ Fᵀ = diag(0.04, 0.04, 0.09); Qᵀ diag Q swaps y and z; / s² = ×4.
        let want = Covariance::new(0.16, 0.0, 0.0, 0.36, 0.0, 0.16);
        assert!(cov_err(&cov[0], &want) < 1e-6, "{:?}", cov[0]);
        assert!(mat_err(&rot[0], &Mat3::IDENTITY) < 1e-6);

        // A sim-space turn of 90° about sim z is, in world space, the same turn about Qᵀ z = +y.
        let rz = Mat3::from_cols(Vec3::Y, -Vec3::X, Vec3::Z);
        let (_, cov, rot) = world_render_state(&t, &x_sim, &[rz], &a0);
        let want_r = Mat3::from_axis_angle(Vec3::Y, std::f32::consts::FRAC_PI_2);
        assert!(mat_err(&rot[0], &want_r) < 1e-6, "{:?}", rot[0]);
        // Rz A⁰ Rzᵀ = diag(0.04, 0.01, 0.09); world: swap y,z → diag(0.04, 0.09, 0.01) × 4.
        let want = Covariance::new(0.16, 0.0, 0.0, 0.36, 0.0, 0.04);
        assert!(cov_err(&cov[0], &want) < 1e-6, "{:?}", cov[0]);

        // The incremental variant gives the same for the same state.
        let a_sim = [deformed_covariance(&a0[0], &rz)];
        let (pos2, cov2, rot2) = world_render_state_incremental(&t, &x_sim, &a_sim, &[rz]);
        assert_eq!((pos2[0], cov2[0], rot2[0]), (pos[0], cov[0], rot[0]));
    }
}
