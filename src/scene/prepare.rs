//! From a loaded scene to the solver's initial state (PhysGaussian's preprocessing, paper Sec. 4.1):
//! drop faint Gaussians, rotate, select the simulated region and normalise it into the grid domain.
//!
//! Pure: the scene is read, never changed. The result names every Gaussian by its scene index, so the
//! caller can build particles from `simulated` and render `static_` as they are.
//!
//! - Gaussians whose opacity is not above `opacity_threshold` are dropped entirely: neither simulated
//!   nor rendered (as the official code does, which masks them out before anything else).
//! - Rotations are applied in order, x ← R_k ⋯ R_1 x, with the official right-handed matrices.
//! - `sim_region` is tested in rotated world space with strict inequalities (as the official code).
//!   Gaussians outside it are `static_`: rendered unchanged, not simulated.
//! - Simulation space is x_sim = s·(Q x_world) + t; covariances become s² Q Σ Qᵀ there.

use glam::{Mat3, Vec3};

use super::{Aabb, Covariance, GaussianScene};

/// Where the selection goes in simulation space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Fit the selection's bounds (of the centres) into the domain, leaving `margin` × the domain's
    /// extent free on each side, keeping the aspect ratio, and move its centre to `center` (the
    /// domain's centre unless the job places it elsewhere).
    NormaliseTo { domain_min: Vec3, domain_max: Vec3, margin: f32, center: Vec3 },
    /// PhysGaussian's `scale`: centre the selection's bounding box, scale it so its largest extent is
    /// `scale`, then move its centre to `center` (the official code uses (1, 1, 1)).
    Scale { scale: f32, center: Vec3 },
}

impl Default for Target {
    fn default() -> Self {
        Target::NormaliseTo {
            domain_min: Vec3::ZERO,
            domain_max: Vec3::splat(2.0),
            margin: 0.2,
            center: Vec3::ONE,
        }
    }
}

/// What to simulate and how to place it in the grid domain.
#[derive(Debug, Clone, PartialEq)]
pub struct Preparation {
    /// Gaussians with opacity ≤ this are dropped (PhysGaussian default 0.02).
    pub opacity_threshold: f32,
    /// `(axis, degrees)` pairs, axis 0 = x, 1 = y, 2 = z, applied in order.
    pub rotations: Vec<(usize, f32)>,
    /// The simulated box in rotated world space; `None` simulates everything.
    pub sim_region: Option<Aabb>,
    pub target: Target,
}

impl Default for Preparation {
    fn default() -> Self {
        Self {
            opacity_threshold: 0.02,
            rotations: Vec::new(),
            sim_region: None,
            target: Target::default(),
        }
    }
}

/// The map between world space and simulation space: x_sim = s·(Q x_world) + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTransform {
    /// Q, world → rotated world.
    pub rotation: Mat3,
    /// s > 0.
    pub scale: f32,
    pub translation: Vec3,
}

impl Default for SimTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl SimTransform {
    pub const IDENTITY: Self =
        Self { rotation: Mat3::IDENTITY, scale: 1.0, translation: Vec3::ZERO };

    pub fn point_to_sim(&self, x_world: Vec3) -> Vec3 {
        self.scale * (self.rotation * x_world) + self.translation
    }

    pub fn point_to_world(&self, x_sim: Vec3) -> Vec3 {
        self.rotation.transpose() * ((x_sim - self.translation) / self.scale)
    }

    /// A direction (an up vector, a normal) from simulation to world space: Qᵀ v.
    pub fn direction_to_world(&self, v_sim: Vec3) -> Vec3 {
        self.rotation.transpose() * v_sim
    }

    pub fn direction_to_sim(&self, v_world: Vec3) -> Vec3 {
        self.rotation * v_world
    }

    /// s² Q Σ Qᵀ.
    pub fn covariance_to_sim(&self, a_world: &Covariance) -> Covariance {
        let m = self.scale * self.rotation;
        a_world.transformed(&m)
    }

    /// Qᵀ a Q / s².
    pub fn covariance_to_world(&self, a_sim: &Covariance) -> Covariance {
        let m = self.rotation.transpose() / self.scale;
        a_sim.transformed(&m)
    }

    /// A rotation acting in simulation space, seen in world space: Qᵀ R Q. The uniform scale cancels.
    pub fn rotation_to_world(&self, r_sim: &Mat3) -> Mat3 {
        self.rotation.transpose() * *r_sim * self.rotation
    }

    /// Q R Qᵀ.
    pub fn rotation_to_sim(&self, r_world: &Mat3) -> Mat3 {
        self.rotation * *r_world * self.rotation.transpose()
    }

    /// Lengths scale by s.
    pub fn length_to_world(&self, l_sim: f32) -> f32 {
        l_sim / self.scale
    }
}

/// The outcome of [`prepare`].
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    /// Scene indices of the simulated Gaussians, in scene order.
    pub simulated: Vec<usize>,
    /// Scene indices of Gaussians rendered as they are (outside `sim_region`), in scene order.
    pub static_: Vec<usize>,
    /// Number of Gaussians dropped by the opacity threshold.
    pub dropped: usize,
    pub transform: SimTransform,
    /// Simulation-space centres of `simulated`, index for index.
    pub positions: Vec<Vec3>,
    /// Simulation-space covariances A⁰ of `simulated`.
    pub covariances: Vec<Covariance>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PrepareError {
    #[error("the scene has no Gaussians")]
    EmptyScene,
    #[error(
        "no Gaussian is more opaque than opacity_threshold {threshold} ({count} Gaussians, the most \
         opaque has opacity {max_opacity}); lower opacity_threshold"
    )]
    AllTransparent { threshold: f32, count: usize, max_opacity: f32 },
    #[error(
        "no Gaussian lies in sim_region {region}; the scene's bounds (after the rotations) are {bounds}"
    )]
    EmptyRegion { region: String, bounds: String },
    #[error(
        "the selected Gaussians have zero size (all {count} centres within {extent} of each other); \
         cannot scale them into the domain"
    )]
    Degenerate { count: usize, extent: f32 },
    #[error("Gaussian {index} has a non-finite {what}")]
    NonFinite { index: usize, what: &'static str },
    #[error("rotation {index}: axis must be 0 (x), 1 (y) or 2 (z), got {axis}")]
    BadAxis { index: usize, axis: usize },
    #[error("invalid preparation: {0}")]
    Invalid(String),
}

/// Formats a box as `[xmin, xmax] × [ymin, ymax] × [zmin, zmax]`.
pub fn format_aabb(b: &Aabb) -> String {
    format!("[{}, {}] × [{}, {}] × [{}, {}]", b.min.x, b.max.x, b.min.y, b.max.y, b.min.z, b.max.z)
}

/// The rotation of one `(axis, degrees)` pair; multiples of 90° are exact.
pub fn axis_rotation(axis: usize, degrees: f32) -> Mat3 {
    let quarter = degrees / 90.0;
    let (s, c) = if quarter == quarter.round() {
        // Exact values keep 90° turns free of the ~1e-8 residue of sin/cos(π/2).
        match (quarter as i64).rem_euclid(4) {
            0 => (0.0, 1.0),
            1 => (1.0, 0.0),
            2 => (0.0, -1.0),
            _ => (-1.0, 0.0),
        }
    } else {
        degrees.to_radians().sin_cos()
    };
    // Columns of the official matrices (utils/transformation_utils.py), which are the standard ones.
    match axis {
        0 => Mat3::from_cols(Vec3::X, Vec3::new(0.0, c, s), Vec3::new(0.0, -s, c)),
        1 => Mat3::from_cols(Vec3::new(c, 0.0, -s), Vec3::Y, Vec3::new(s, 0.0, c)),
        _ => Mat3::from_cols(Vec3::new(c, s, 0.0), Vec3::new(-s, c, 0.0), Vec3::Z),
    }
}

/// Q = R_k ⋯ R_1 for rotations applied in order.
pub fn rotation_of(rotations: &[(usize, f32)]) -> Result<Mat3, PrepareError> {
    let mut q = Mat3::IDENTITY;
    for (index, &(axis, degrees)) in rotations.iter().enumerate() {
        if axis > 2 {
            return Err(PrepareError::BadAxis { index, axis });
        }
        if !degrees.is_finite() {
            return Err(PrepareError::Invalid(format!("rotation {index}: degrees is not finite")));
        }
        q = axis_rotation(axis, degrees) * q;
    }
    Ok(q)
}

fn bounds_of(points: impl Iterator<Item = Vec3>) -> Option<Aabb> {
    let mut it = points;
    let first = it.next()?;
    let (min, max) = it.fold((first, first), |(lo, hi), p| (lo.min(p), hi.max(p)));
    Some(Aabb { min, max })
}

fn check_target(target: &Target) -> Result<(), PrepareError> {
    match *target {
        Target::NormaliseTo { domain_min, domain_max, margin, center } => {
            if !center.is_finite() {
                return Err(PrepareError::Invalid(format!("the centre {center} is not finite")));
            }
            if !(domain_min.is_finite() && domain_max.is_finite())
                || domain_max.cmple(domain_min).any()
            {
                return Err(PrepareError::Invalid(format!(
                    "the domain [{domain_min}, {domain_max}] is empty"
                )));
            }
            if !(0.0..0.5).contains(&margin) {
                return Err(PrepareError::Invalid(format!(
                    "margin must be in [0, 0.5), got {margin}"
                )));
            }
        }
        Target::Scale { scale, center } => {
            if !scale.is_finite() || scale <= 0.0 || !center.is_finite() {
                return Err(PrepareError::Invalid(format!(
                    "scale must be positive and centre finite, got scale {scale}, centre {center}"
                )));
            }
        }
    }
    Ok(())
}

/// Selects, rotates and normalises the Gaussians of `scene` as `prep` says.
pub fn prepare(scene: &GaussianScene, prep: &Preparation) -> Result<Prepared, PrepareError> {
    if scene.is_empty() {
        return Err(PrepareError::EmptyScene);
    }
    if !prep.opacity_threshold.is_finite() {
        return Err(PrepareError::Invalid("opacity_threshold is not finite".into()));
    }
    check_target(&prep.target)?;
    let q = rotation_of(&prep.rotations)?;

    let kept: Vec<usize> =
        (0..scene.len()).filter(|&i| scene.opacity(i) > prep.opacity_threshold).collect();
    if kept.is_empty() {
        let max_opacity = scene.opacities().into_iter().fold(0.0f32, f32::max);
        return Err(PrepareError::AllTransparent {
            threshold: prep.opacity_threshold,
            count: scene.len(),
            max_opacity,
        });
    }
    for &i in &kept {
        if !scene.positions[i].is_finite() {
            return Err(PrepareError::NonFinite { index: i, what: "position" });
        }
    }

    let rotated = |i: usize| q * scene.positions[i];
    let (mut simulated, mut static_) = (Vec::new(), Vec::new());
    for &i in &kept {
        let inside = match &prep.sim_region {
            None => true,
            Some(r) => {
                let p = rotated(i);
                p.cmpgt(r.min).all() && p.cmplt(r.max).all()
            }
        };
        if inside { simulated.push(i) } else { static_.push(i) }
    }
    if simulated.is_empty() {
        let bounds = bounds_of(kept.iter().map(|&i| rotated(i))).map(|b| format_aabb(&b));
        let region = prep.sim_region.as_ref().map(format_aabb).unwrap_or_default();
        return Err(PrepareError::EmptyRegion { region, bounds: bounds.unwrap_or_default() });
    }

    let sel = bounds_of(simulated.iter().map(|&i| rotated(i))).expect("non-empty selection");
    let size = sel.size();
    let extent = size.max_element();
    // Relative to the coordinates' magnitude, so float noise on a single point still counts as zero.
    let magnitude = sel.min.abs().max(sel.max.abs()).max_element();
    if extent.is_nan() || extent <= 1e-6 * magnitude.max(f32::MIN_POSITIVE) {
        return Err(PrepareError::Degenerate { count: simulated.len(), extent });
    }
    let (scale, translation) = match prep.target {
        Target::Scale { scale, center } => {
            let s = scale / extent;
            (s, center - s * sel.center())
        }
        Target::NormaliseTo { domain_min, domain_max, margin, center } => {
            let dom = domain_max - domain_min;
            let avail = dom * (1.0 - 2.0 * margin);
            // Axes along which the selection is flat do not constrain the scale.
            let mut s = f32::INFINITY;
            for a in 0..3 {
                if size[a] > 1e-6 * extent {
                    s = s.min(avail[a] / size[a]);
                }
            }
            (s, center - s * sel.center())
        }
    };
    let transform = SimTransform { rotation: q, scale, translation };

    let mut positions = Vec::with_capacity(simulated.len());
    let mut covariances = Vec::with_capacity(simulated.len());
    for &i in &simulated {
        let a = scene.covariance(i);
        if !a.is_finite() {
            return Err(PrepareError::NonFinite { index: i, what: "covariance" });
        }
        positions.push(transform.point_to_sim(scene.positions[i]));
        covariances.push(transform.covariance_to_sim(&a));
    }
    Ok(Prepared {
        simulated,
        static_,
        dropped: scene.len() - kept.len(),
        transform,
        positions,
        covariances,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::logit;

    /// A scene with the given centres, opacities and isotropic scales, SH degree 0.
    fn scene(points: &[Vec3], opacity: &[f32], scale: f32) -> GaussianScene {
        let n = points.len();
        GaussianScene {
            positions: points.to_vec(),
            normals: None,
            sh_degree: 0,
            sh: vec![0.1; n * 3],
            opacity_logits: opacity.iter().map(|&o| logit(o)).collect(),
            log_scales: vec![Vec3::splat(scale.ln()); n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
        }
    }

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).abs().max_element() <= tol
    }

    fn mat_close(a: &Mat3, b: &Mat3, tol: f32) -> bool {
        (0..3).all(|c| close(a.col(c), b.col(c), tol))
    }

    #[test]
    fn opacity_threshold_drops_faint_gaussians_entirely() {
        let pts = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
        let s = scene(&pts, &[0.9, 0.01, 0.5, 0.02], 0.1);
        let p =
            prepare(&s, &Preparation { opacity_threshold: 0.02, ..Default::default() }).unwrap();
        // 0.02 is not above the threshold: dropped like 0.01.
        assert_eq!(p.simulated, vec![0, 2]);
        assert!(p.static_.is_empty());
        assert_eq!(p.dropped, 2);
        assert_eq!(p.positions.len(), 2);
        let none = prepare(&s, &Preparation { opacity_threshold: 0.95, ..Default::default() });
        assert!(matches!(none, Err(PrepareError::AllTransparent { .. })), "{none:?}");
    }

    #[test]
    fn rotations_apply_in_order() {
        let q = rotation_of(&[(0, 90.0), (2, 90.0)]).unwrap();
        // x-turn: z → −y; then z-turn: −y → +x.
        assert_eq!(q * Vec3::Z, Vec3::X);
        assert_eq!(q * Vec3::X, Vec3::Y);
        assert_eq!(q * Vec3::Y, Vec3::Z);
        // The other order gives a different map.
        let r = rotation_of(&[(2, 90.0), (0, 90.0)]).unwrap();
        assert_eq!(r * Vec3::Z, -Vec3::Y);
        // A non-multiple of 90° matches glam's right-handed rotation.
        let a = rotation_of(&[(1, 30.0)]).unwrap();
        assert!(mat_close(&a, &Mat3::from_rotation_y(30f32.to_radians()), 1e-6));
        assert!(matches!(rotation_of(&[(3, 10.0)]), Err(PrepareError::BadAxis { axis: 3, .. })));

        // Through prepare: the transform's rotation is Q and the sim region is tested after it.
        let s = scene(&[Vec3::Z, Vec3::new(0.0, 0.0, 2.0), -Vec3::Z], &[0.9; 3], 0.1);
        let prep = Preparation {
            rotations: vec![(0, 90.0), (2, 90.0)],
            // In rotated space the points lie at x = 1, 2, −1.
            sim_region: Some(Aabb { min: Vec3::new(0.5, -1.0, -1.0), max: Vec3::splat(3.0) }),
            ..Default::default()
        };
        let p = prepare(&s, &prep).unwrap();
        assert_eq!(p.transform.rotation, q);
        assert_eq!(p.simulated, vec![0, 1]);
        assert_eq!(p.static_, vec![2]);
    }

    #[test]
    fn sim_region_selects_and_keeps_the_rest_static() {
        let pts: Vec<Vec3> = (0..10).map(|i| Vec3::new(i as f32, 0.0, 0.0)).collect();
        let s = scene(&pts, &[0.9; 10], 0.1);
        let region = Aabb { min: Vec3::new(2.5, -1.0, -1.0), max: Vec3::new(6.5, 1.0, 1.0) };
        let p =
            prepare(&s, &Preparation { sim_region: Some(region), ..Default::default() }).unwrap();
        assert_eq!(p.simulated, vec![3, 4, 5, 6]);
        assert_eq!(p.static_, vec![0, 1, 2, 7, 8, 9]);
        let away = Aabb { min: Vec3::splat(100.0), max: Vec3::splat(101.0) };
        let err =
            prepare(&s, &Preparation { sim_region: Some(away), ..Default::default() }).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("no Gaussian lies in sim_region [100, 101]"), "{msg}");
        assert!(msg.contains("[0, 9] × [0, 0] × [0, 0]"), "{msg}");
    }

    #[test]
    fn normalisation_fits_the_domain_with_the_margin() {
        let pts = [Vec3::new(-3.0, 0.0, 5.0), Vec3::new(1.0, 1.0, 6.0), Vec3::new(0.0, 2.0, 5.5)];
        let s = scene(&pts, &[0.9; 3], 0.1);
        let target = Target::NormaliseTo {
            domain_min: Vec3::ZERO,
            domain_max: Vec3::splat(2.0),
            margin: 0.1,
            center: Vec3::ONE,
        };
        let p = prepare(&s, &Preparation { target, ..Default::default() }).unwrap();
        // Largest extent is 4 (x); the free box is [0.2, 1.8]: s = 1.6 / 4.
        assert!((p.transform.scale - 0.4).abs() < 1e-6);
        let b = bounds_of(p.positions.iter().copied()).unwrap();
        assert!(close(b.min.with_y(0.0).with_z(0.0), Vec3::new(0.2, 0.0, 0.0), 1e-6), "{b:?}");
        assert!((b.max.x - 1.8).abs() < 1e-6);
        assert!(close(b.center(), Vec3::ONE, 1e-6), "{b:?}");
        assert!(
            b.min.cmpge(Vec3::splat(0.2 - 1e-6)).all()
                && b.max.cmple(Vec3::splat(1.8 + 1e-6)).all()
        );

        // PhysGaussian's scale: largest extent becomes `scale`, centred at `center`.
        let target = Target::Scale { scale: 0.6, center: Vec3::ONE };
        let p = prepare(&s, &Preparation { target, ..Default::default() }).unwrap();
        let b = bounds_of(p.positions.iter().copied()).unwrap();
        assert!((b.size().max_element() - 0.6).abs() < 1e-6);
        assert!(close(b.center(), Vec3::ONE, 1e-6));

        // One point (or several at the same place) cannot be scaled.
        let one = scene(&[Vec3::ONE, Vec3::ONE], &[0.9; 2], 0.1);
        let err = prepare(&one, &Preparation::default()).unwrap_err();
        assert!(matches!(err, PrepareError::Degenerate { count: 2, .. }), "{err:?}");
    }

    #[test]
    fn transform_round_trips() {
        let s = scene(
            &[Vec3::new(-1.0, 2.0, 0.5), Vec3::new(3.0, -1.0, 2.0), Vec3::new(0.0, 0.0, -2.0)],
            &[0.9; 3],
            0.3,
        );
        let prep = Preparation { rotations: vec![(0, 37.0), (1, -120.0)], ..Default::default() };
        let p = prepare(&s, &prep).unwrap();
        let t = p.transform;
        assert!(t.scale != 1.0 && t.translation != Vec3::ZERO);
        for (k, &i) in p.simulated.iter().enumerate() {
            let x = s.positions[i];
            assert!(close(t.point_to_world(p.positions[k]), x, 1e-5));
            assert!(close(t.point_to_sim(x), p.positions[k], 1e-5));
        }
        // An anisotropic covariance: sim = s² Q Σ Qᵀ, and back.
        let r = Mat3::from_rotation_z(0.4) * Mat3::from_rotation_x(1.1);
        let a = Covariance::from_scale_rotation(Vec3::new(0.1, 0.5, 2.0), r);
        let a_sim = t.covariance_to_sim(&a);
        let want = Covariance::from_mat3(
            &(t.scale * t.scale * t.rotation * a.to_mat3() * t.rotation.transpose()),
        );
        for (x, y) in a_sim.0.iter().zip(want.0) {
            assert!((x - y).abs() < 1e-5 * (1.0 + y.abs()));
        }
        // Traces scale by s² (trace is rotation invariant).
        let tr = |c: &Covariance| c.0[0] + c.0[3] + c.0[5];
        assert!((tr(&a_sim) / tr(&a) - t.scale * t.scale).abs() < 1e-4);
        let back = t.covariance_to_world(&a_sim);
        for (x, y) in back.0.iter().zip(a.0) {
            assert!((x - y).abs() < 1e-5, "{back:?} vs {a:?}");
        }
        // Rotations: world = Qᵀ R Q.
        let r_sim = Mat3::from_rotation_y(0.8);
        let r_world = t.rotation_to_world(&r_sim);
        let want = t.rotation.transpose() * r_sim * t.rotation;
        assert!(mat_close(&r_world, &want, 1e-6));
        assert!(mat_close(&t.rotation_to_sim(&r_world), &r_sim, 1e-5));
        // A rigid turn in sim space is the conjugated turn in world space.
        let x = Vec3::new(0.3, -0.2, 0.9);
        let moved_sim = r_sim * (t.point_to_sim(x) - Vec3::ONE) + Vec3::ONE;
        let moved_world = t.point_to_world(moved_sim);
        let pivot = t.point_to_world(Vec3::ONE);
        assert!(close(moved_world, r_world * (x - pivot) + pivot, 1e-5));
    }
}
