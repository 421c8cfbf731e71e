//! The rows of the paper's Table 1: how each method deforms trained Gaussians with a lattice.
//!
//! Every row moves a Gaussian's centre by the lattice map, x' = φ(x), and differs in what it does
//! to the covariance A and to the spherical harmonics, with F = ∂φ/∂x at the centre and F = R S
//! its polar decomposition:
//!
//! | row | covariance | SH view direction |
//! |---|---|---|
//! | `fixed_covariance` | A | d |
//! | `rigid_covariance` | R A Rᵀ | Rᵀ d |
//! | `fixed_harmonics` | F A Fᵀ | d |
//! | `ours` | F A Fᵀ | Rᵀ d |
//! | `ours_incremental` | Eq. 10 from A along small lattice steps | Rᵀ d, R integrated likewise |
//!
//! Fixed Covariance only translates the kernels (paper Sec. 4.2), so its harmonics stay as
//! trained. Rigid Covariance moves each kernel rigidly (as Luiten et al. assume), and a rigid
//! motion turns the kernel's appearance with it, so its harmonics follow R.
//!
//! F A Fᵀ, R, and the incremental updates are `physics::kinematics`'s, the functions the simulator
//! uses, so the benchmark measures the simulator's kinematics.
//!
//! The incremental row moves the lattice from rest to its deformed state in `steps` equal steps:
//! the nodes move with constant velocity P1 − P0, and at step k the velocity gradient at a
//! Gaussian is ∇v = ∇D · F_k⁻¹, with ∇D the gradient of the node velocities' interpolation and
//! F_k = I + (k / steps) ∇D the Jacobian of the lattice cell at that step (what a solver on the
//! moving lattice computes from its current nodes). Each step applies Eq. 10,
//! a ← a + Δt (∇v a + a ∇vᵀ) and R ← polar((I + Δt ∇v) R), with Δt = 1 / steps.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::lattice::Lattice;
use crate::physics::kinematics::{
    advance_covariance, advance_rotation, deformed_covariance, sh_rotation,
};
use crate::scene::Covariance;

/// A method of Table 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Row {
    FixedCovariance,
    RigidCovariance,
    FixedHarmonics,
    Ours,
    OursIncremental,
}

impl Row {
    /// Every row, in the order of the table.
    pub const ALL: [Row; 5] = [
        Row::FixedCovariance,
        Row::RigidCovariance,
        Row::FixedHarmonics,
        Row::Ours,
        Row::OursIncremental,
    ];

    /// The key in `results.json` and `results.csv`.
    pub fn key(self) -> &'static str {
        match self {
            Row::FixedCovariance => "fixed_covariance",
            Row::RigidCovariance => "rigid_covariance",
            Row::FixedHarmonics => "fixed_harmonics",
            Row::Ours => "ours",
            Row::OursIncremental => "ours_incremental",
        }
    }

    /// The row's name in the table (the paper's, where the paper has the row).
    pub fn label(self) -> &'static str {
        match self {
            Row::FixedCovariance => "Fixed Covariance",
            Row::RigidCovariance => "Rigid Covariance",
            Row::FixedHarmonics => "Fixed Harmonics",
            Row::Ours => "Ours",
            Row::OursIncremental => "Ours (incremental, Eq. 10)",
        }
    }

    pub fn from_key(key: &str) -> Option<Row> {
        Row::ALL.into_iter().find(|r| r.key() == key)
    }
}

/// Lattice steps of the incremental row unless asked otherwise. Explicit Euler on a 90° turn
/// inflates a covariance by about (π/2)² / steps, 0.5% at 500 steps.
pub const DEFAULT_INCREMENTAL_STEPS: u32 = 500;

/// Deformed Gaussians, ready to borrow as a `render::SplatInput` with the scene's opacities and SH.
#[derive(Debug, Clone, PartialEq)]
pub struct Deformed {
    pub positions: Vec<Vec3>,
    pub covariances: Vec<Covariance>,
    /// Per-Gaussian R for rows that turn the harmonics (SH evaluated at Rᵀ d).
    pub view_rotations: Option<Vec<Mat3>>,
}

/// The lattice evaluated at every Gaussian's centre, shared by the rows of one operator.
#[derive(Debug, Clone, PartialEq)]
pub struct LatticeAtGaussians {
    /// x' = φ(x).
    pub positions: Vec<Vec3>,
    /// F = ∂φ/∂x at x.
    pub gradients: Vec<Mat3>,
}

impl LatticeAtGaussians {
    pub fn new(lattice: &Lattice, centres: &[Vec3]) -> Self {
        let (positions, gradients) =
            centres.par_iter().map(|&x| lattice.map_and_gradient(x)).unzip();
        Self { positions, gradients }
    }

    /// The Gaussians of `row`, from their rest covariances (world frame, one per centre).
    /// `steps` is used by [`Row::OursIncremental`] only.
    ///
    /// # Panics
    /// When `covariances` does not hold one covariance per centre, or `steps` is 0.
    pub fn deform(&self, row: Row, covariances: &[Covariance], steps: u32) -> Deformed {
        assert_eq!(covariances.len(), self.gradients.len(), "one covariance per Gaussian");
        let f = &self.gradients;
        let positions = self.positions.clone();
        let each =
            |g: &(dyn Fn(&Covariance, &Mat3) -> (Covariance, Mat3) + Sync)| -> (Vec<_>, Vec<_>) {
                covariances.par_iter().zip(f.par_iter()).map(|(a, f)| g(a, f)).unzip()
            };
        match row {
            Row::FixedCovariance => {
                Deformed { positions, covariances: covariances.to_vec(), view_rotations: None }
            }
            Row::FixedHarmonics => Deformed {
                positions,
                covariances: covariances
                    .par_iter()
                    .zip(f.par_iter())
                    .map(|(a, f)| deformed_covariance(a, f))
                    .collect(),
                view_rotations: None,
            },
            Row::RigidCovariance => {
                let (covariances, rotations) = each(&|a, f| {
                    let r = sh_rotation(f);
                    (deformed_covariance(a, &r), r)
                });
                Deformed { positions, covariances, view_rotations: Some(rotations) }
            }
            Row::Ours => {
                let (covariances, rotations) =
                    each(&|a, f| (deformed_covariance(a, f), sh_rotation(f)));
                Deformed { positions, covariances, view_rotations: Some(rotations) }
            }
            Row::OursIncremental => {
                assert!(steps > 0, "the incremental row needs at least one step");
                let (covariances, rotations) = each(&|a, f| incremental(a, f, steps));
                Deformed { positions, covariances, view_rotations: Some(rotations) }
            }
        }
    }
}

/// Eq. 10 along `steps` lattice steps from rest to F (see the module documentation): the final
/// covariance and SH rotation.
fn incremental(a0: &Covariance, f: &Mat3, steps: u32) -> (Covariance, Mat3) {
    // ∇D, the gradient of the node velocities (the displacement gradient, over unit time).
    let g = *f - Mat3::IDENTITY;
    let dt = 1.0 / steps as f32;
    let (mut a, mut r) = (*a0, Mat3::IDENTITY);
    for k in 0..steps {
        let fk = Mat3::IDENTITY + (k as f32 * dt) * g;
        let grad_v = g * fk.inverse();
        a = advance_covariance(&a, &grad_v, dt);
        r = advance_rotation(&r, &grad_v, dt);
    }
    (a, r)
}

#[cfg(test)]
mod tests {
    use glam::{DMat3, DVec3};

    use super::*;
    use crate::bench::lattice::Interpolation;
    use crate::render::{Camera, CpuRenderer, RenderOptions, Renderer, SplatInput, sh};

    /// A 3×3×3 linear lattice over [−1, 1]³ whose nodes move by x ↦ M x + t: φ is that affine map
    /// everywhere inside, and F = M.
    fn affine_lattice(m: Mat3, t: Vec3) -> Lattice {
        let (m, t) = (m.as_dmat3(), t.as_dvec3());
        let origin = DVec3::splat(-1.0);
        let mut displacements = Vec::new();
        for w in 0..3 {
            for v in 0..3 {
                for u in 0..3 {
                    let p = origin + DVec3::new(u as f64, v as f64, w as f64);
                    displacements.push(m * p + t - p);
                }
            }
        }
        Lattice::from_grid(
            [3, 3, 3],
            [Interpolation::Linear; 3],
            origin,
            DMat3::IDENTITY,
            displacements,
        )
    }

    fn cov_err(a: &Covariance, b: &Covariance) -> f32 {
        a.0.iter().zip(b.0).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
    }

    /// The centre pixel's colour of one Gaussian rendered on black, divided by its opacity: the
    /// Gaussian's colour seen from the camera's direction.
    fn seen_colour(d: &Deformed, opacity: f32, sh_coeffs: &[f32], camera: &Camera) -> Vec3 {
        let input = SplatInput {
            positions: &d.positions,
            covariances: &d.covariances,
            opacities: &[opacity],
            sh_degree: 1,
            sh: sh_coeffs,
            view_rotations: d.view_rotations.as_deref(),
            keys: Default::default(),
        };
        let (image, _) = CpuRenderer.render(&input, camera, &RenderOptions::default()).unwrap();
        let i =
            4 * (camera.width as usize * (camera.height as usize / 2) + camera.width as usize / 2);
        Vec3::new(image.rgba[i], image.rgba[i + 1], image.rgba[i + 2]) / opacity
    }

    #[test]
    fn each_row_matches_a_hand_computed_gaussian() {
        // F = R S: scale ×2 in the xy-plane, then 90° about z ((x, y, z) ↦ (−y, x, z)); t = (0.5,
        // 0.1, 0). The stretch commutes with the turn all along the path from rest, so the
        // incremental rotation ends at R too.
        let r = Mat3::from_cols(Vec3::Y, -Vec3::X, Vec3::Z);
        let f = r * Mat3::from_diagonal(Vec3::new(2.0, 2.0, 1.0));
        let lattice = affine_lattice(f, Vec3::new(0.5, 0.1, 0.0));
        let mean = Vec3::new(0.1, 0.2, 0.3);
        let a0 = Covariance::new(0.0001, 0.0, 0.0, 0.0004, 0.0, 0.0009);
        let at = LatticeAtGaussians::new(&lattice, &[mean]);
        // x' = R (0.2, 0.4, 0.3) + t = (−0.4, 0.2, 0.3) + (0.5, 0.1, 0).
        let moved = Vec3::new(0.1, 0.3, 0.3);
        // S A⁰ S = diag(4e-4, 16e-4, 9e-4); R · Rᵀ swaps x and y.
        let stretched = Covariance::new(0.0016, 0.0, 0.0, 0.0004, 0.0, 0.0009);
        let turned = Covariance::new(0.0004, 0.0, 0.0, 0.0001, 0.0, 0.0009);

        // Degree-1 SH: DC 0.4 grey plus an x-term (basis −C1·x) that is red for −x, blue for +x.
        let dc = 0.4f32;
        let coeffs = [dc, dc, dc, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.5, 0.0, 0.5];
        // Seen looking along +y: d = (0, 1, 0); turned back, Rᵀ d = (1, 0, 0).
        let camera = Camera::look_at(moved - 2.0 * Vec3::Y, moved, Vec3::Z, 30.0, 33, 33);
        let base = sh::C0 * dc + 0.5;
        let unturned_colour = Vec3::splat(base);
        let turned_colour = Vec3::new(base + 0.5 * sh::C1, base, base - 0.5 * sh::C1);
        // The two colours differ by far more than the tolerance, so the checks tell rows apart.
        assert!((turned_colour - unturned_colour).abs().max_element() > 0.1);

        let cases = [
            (Row::FixedCovariance, a0, unturned_colour),
            (Row::RigidCovariance, turned, turned_colour),
            (Row::FixedHarmonics, stretched, unturned_colour),
            (Row::Ours, stretched, turned_colour),
        ];
        for (row, want_cov, want_colour) in cases {
            let d = at.deform(row, &[a0], 1);
            assert!((d.positions[0] - moved).length() < 1e-6, "{row:?}: {:?}", d.positions[0]);
            assert!(cov_err(&d.covariances[0], &want_cov) < 1e-8, "{row:?}: {:?}", d.covariances);
            let colour = seen_colour(&d, 0.8, &coeffs, &camera);
            let err = (colour - want_colour).abs().max_element();
            assert!(err < 1e-3, "{row:?}: {colour} vs {want_colour}");
        }

        // The incremental row converges to Ours at first order in the step size.
        let err = |steps: u32| {
            let d = at.deform(Row::OursIncremental, &[a0], steps);
            assert!((d.positions[0] - moved).length() < 1e-6);
            let rotation = d.view_rotations.as_ref().unwrap()[0];
            let r_err = (rotation - r).abs().to_cols_array().into_iter().fold(0.0, f32::max);
            (cov_err(&d.covariances[0], &stretched) / 0.0016, r_err, d)
        };
        let (cov_100, rot_100, _) = err(100);
        let (cov_400, rot_400, d) = err(400);
        assert!(cov_400 < 0.01 && rot_400 < 0.01, "{cov_400} {rot_400}");
        assert!(cov_400 < 0.5 * cov_100, "first order: {cov_100} then {cov_400}");
        assert!(rot_400 <= rot_100 + 1e-6, "{rot_100} then {rot_400}");
        let colour = seen_colour(&d, 0.8, &coeffs, &camera);
        assert!((colour - turned_colour).abs().max_element() < 5e-3, "{colour}");
    }

    #[test]
    fn row_keys_round_trip() {
        for row in Row::ALL {
            assert_eq!(Row::from_key(row.key()), Some(row));
        }
        assert_eq!(Row::from_key("nope"), None);
    }
}
