//! Finding and dropping Gaussians that cannot be rendered or simulated.
//!
//! Policy: a Gaussian is invalid when any value the pipeline uses is NaN or infinite (position,
//! any SH coefficient, opacity logit, log scale, quaternion component) or when its quaternion is
//! zero (norm below [`MIN_QUATERNION_NORM`]), since it then has no orientation, and when a value
//! is finite but too large to render: a position coordinate beyond [`MAX_COORDINATE`] (its
//! squares in the projection overflow f32, and one such Gaussian would stretch the automatic
//! camera fit until the scene is a dot) or a log scale above [`MAX_LOG_SCALE`] (its covariance
//! overflows to infinity). Normals are ignored: they are carried for round trips only. Other
//! large or small values are kept (a log scale of −20 is a valid, invisible Gaussian).
//!
//! [`drop_invalid`] removes invalid Gaussians and keeps the order of the rest; a Gaussian that
//! is wrong in several ways is counted once, under the first problem in the order above.
//! [`find_invalid`] reports the first invalid Gaussian instead, for a strict mode that refuses
//! such scenes.

use std::fmt;

use glam::Vec3;
use rayon::prelude::*;

use super::GaussianScene;

/// Quaternions with a smaller norm count as zero.
pub const MIN_QUATERNION_NORM: f64 = 1e-12;

/// The largest position coordinate a Gaussian may have: its square, and sums of a few squares,
/// stay finite in f32 (whose largest value is 3.4e38).
pub const MAX_COORDINATE: f32 = 1e18;

/// The largest log scale a Gaussian may have: the covariance holds exp(2 · log scale), which
/// overflows f32 above 44.36.
pub const MAX_LOG_SCALE: f32 = 44.0;

/// What [`drop_invalid`] removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RepairReport {
    /// Gaussians before repair.
    pub total: usize,
    /// Dropped for a NaN or infinite value.
    pub non_finite: usize,
    /// Dropped for a zero quaternion (all values finite).
    pub zero_rotation: usize,
    /// Dropped for a finite value too large to render (a position beyond [`MAX_COORDINATE`], a
    /// log scale above [`MAX_LOG_SCALE`]).
    pub too_large: usize,
}

impl RepairReport {
    /// Gaussians removed in all.
    pub fn dropped(&self) -> usize {
        self.non_finite + self.zero_rotation + self.too_large
    }

    /// Gaussians left.
    pub fn kept(&self) -> usize {
        self.total - self.dropped()
    }

    /// Whether nothing was dropped.
    pub fn is_clean(&self) -> bool {
        self.dropped() == 0
    }
}

impl fmt::Display for RepairReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_clean() {
            return write!(f, "all {} Gaussians are valid", self.total);
        }
        write!(f, "dropped {} of {} Gaussians: ", self.dropped(), self.total)?;
        let mut parts = Vec::new();
        if self.non_finite > 0 {
            parts.push(format!("{} with non-finite values", self.non_finite));
        }
        if self.zero_rotation > 0 {
            parts.push(if self.zero_rotation == 1 {
                "1 with a zero quaternion".to_string()
            } else {
                format!("{} with zero quaternions", self.zero_rotation)
            });
        }
        if self.too_large > 0 {
            parts.push(format!(
                "{} with a position beyond {MAX_COORDINATE:e} or a log scale above \
                 {MAX_LOG_SCALE} (too large to render)",
                self.too_large
            ));
        }
        f.write_str(&parts.join(", "))
    }
}

/// What is wrong with one Gaussian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Problem {
    NonFinitePosition(Vec3),
    /// Coefficient `coeff` (0 is DC) of colour channel `channel`.
    NonFiniteSh {
        coeff: usize,
        channel: usize,
        value: f32,
    },
    NonFiniteOpacity(f32),
    NonFiniteLogScale(Vec3),
    NonFiniteRotation([f32; 4]),
    ZeroRotation([f32; 4]),
    /// Finite, with a coordinate beyond [`MAX_COORDINATE`].
    FarPosition(Vec3),
    /// Finite, with a component above [`MAX_LOG_SCALE`]: the covariance would be infinite.
    OverflowingLogScale(Vec3),
}

impl Problem {
    /// The [`RepairReport`] counter this problem goes to.
    fn counter<'r>(&self, report: &'r mut RepairReport) -> &'r mut usize {
        match self {
            Problem::ZeroRotation(_) => &mut report.zero_rotation,
            Problem::FarPosition(_) | Problem::OverflowingLogScale(_) => &mut report.too_large,
            _ => &mut report.non_finite,
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v3 = |v: &Vec3| format!("({:?}, {:?}, {:?})", v.x, v.y, v.z);
        let q4 = |q: &[f32; 4]| format!("({:?}, {:?}, {:?}, {:?})", q[0], q[1], q[2], q[3]);
        match self {
            Problem::NonFinitePosition(p) => write!(f, "a non-finite position {}", v3(p)),
            Problem::NonFiniteSh { coeff, channel, value } => write!(
                f,
                "a non-finite SH coefficient {coeff} of channel {} ({value:?})",
                ["red", "green", "blue"].get(*channel).unwrap_or(&"?")
            ),
            Problem::NonFiniteOpacity(o) => write!(f, "a non-finite opacity logit ({o:?})"),
            Problem::NonFiniteLogScale(s) => write!(f, "a non-finite log scale {}", v3(s)),
            Problem::NonFiniteRotation(q) => write!(f, "a non-finite quaternion {}", q4(q)),
            Problem::ZeroRotation(q) => write!(f, "a zero quaternion {}", q4(q)),
            Problem::FarPosition(p) => {
                write!(f, "a position {} beyond ±{MAX_COORDINATE:e}, too far to render", v3(p))
            }
            Problem::OverflowingLogScale(s) => write!(
                f,
                "a log scale {} above {MAX_LOG_SCALE}, whose covariance is infinite",
                v3(s)
            ),
        }
    }
}

/// The first invalid Gaussian of a scene.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("Gaussian {index} has {problem}")]
pub struct InvalidGaussian {
    pub index: usize,
    pub problem: Problem,
}

/// Checks Gaussian `i`; the scene must pass [`GaussianScene::check_lengths`].
fn problem_of(scene: &GaussianScene, i: usize) -> Option<Problem> {
    let p = scene.positions[i];
    if !p.is_finite() {
        return Some(Problem::NonFinitePosition(p));
    }
    if p.abs().max_element() > MAX_COORDINATE {
        return Some(Problem::FarPosition(p));
    }
    if let Some(j) = scene.sh_of(i).iter().position(|v| !v.is_finite()) {
        return Some(Problem::NonFiniteSh {
            coeff: j / 3,
            channel: j % 3,
            value: scene.sh_of(i)[j],
        });
    }
    let o = scene.opacity_logits[i];
    if !o.is_finite() {
        return Some(Problem::NonFiniteOpacity(o));
    }
    let s = scene.log_scales[i];
    if !s.is_finite() {
        return Some(Problem::NonFiniteLogScale(s));
    }
    if s.max_element() > MAX_LOG_SCALE {
        return Some(Problem::OverflowingLogScale(s));
    }
    let q = scene.rotations[i];
    if !q.iter().all(|v| v.is_finite()) {
        return Some(Problem::NonFiniteRotation(q));
    }
    // In f64 so tiny components do not underflow to a false zero.
    let norm = q.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>().sqrt();
    if norm < MIN_QUATERNION_NORM {
        return Some(Problem::ZeroRotation(q));
    }
    None
}

/// The first invalid Gaussian, or `None` when all are valid.
///
/// # Panics
/// When the scene's arrays disagree in length ([`GaussianScene::check_lengths`]).
pub fn find_invalid(scene: &GaussianScene) -> Option<InvalidGaussian> {
    (0..scene.len()).into_par_iter().find_first(|&i| problem_of(scene, i).is_some()).and_then(
        |index| problem_of(scene, index).map(|problem| InvalidGaussian { index, problem }),
    )
}

/// Removes every invalid Gaussian, keeping the order of the rest.
///
/// # Panics
/// When the scene's arrays disagree in length ([`GaussianScene::check_lengths`]).
pub fn drop_invalid(scene: &mut GaussianScene) -> RepairReport {
    let problems: Vec<Option<Problem>> =
        (0..scene.len()).into_par_iter().map(|i| problem_of(scene, i)).collect();
    let mut report = RepairReport { total: scene.len(), ..Default::default() };
    for p in problems.iter().flatten() {
        *p.counter(&mut report) += 1;
    }
    if !report.is_clean() {
        scene.retain_indices(|i| problems[i].is_none());
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(n: usize) -> GaussianScene {
        GaussianScene {
            positions: (0..n).map(|i| Vec3::new(i as f32, 0.0, 1.0)).collect(),
            normals: Some(vec![Vec3::ZERO; n]),
            sh_degree: 1,
            sh: (0..n * 12).map(|j| j as f32).collect(),
            opacity_logits: vec![2.0; n],
            log_scales: vec![Vec3::splat(-3.0); n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
        }
    }

    #[test]
    fn invalid_gaussians_are_dropped_in_order() {
        let mut s = scene(8);
        s.positions[1].x = f32::NAN;
        s.log_scales[3].y = f32::INFINITY;
        s.rotations[4] = [0.0; 4];
        s.rotations[6] = [1e-13, 0.0, 0.0, 0.0];
        // Tiny but nonzero is kept.
        s.rotations[7] = [1e-10, 0.0, 0.0, 0.0];
        // Non-finite normals do not matter.
        s.normals.as_mut().unwrap()[5] = Vec3::NAN;
        assert_eq!(find_invalid(&s).unwrap().index, 1);
        let report = drop_invalid(&mut s);
        assert_eq!(
            report,
            RepairReport { total: 8, non_finite: 2, zero_rotation: 2, too_large: 0 }
        );
        assert_eq!(report.kept(), 4);
        s.check_lengths().unwrap();
        let xs: Vec<f32> = s.positions.iter().map(|p| p.x).collect();
        assert_eq!(xs, vec![0.0, 2.0, 5.0, 7.0]);
        // SH rows moved with their Gaussians.
        assert_eq!(s.sh_of(1)[0], 24.0);
        assert_eq!(find_invalid(&s), None);
        assert!(drop_invalid(&mut s).is_clean());
    }

    #[test]
    fn sh_and_opacity_are_checked() {
        let mut s = scene(3);
        s.sh[12 + 7] = f32::NEG_INFINITY;
        s.opacity_logits[2] = f32::NAN;
        let first = find_invalid(&s).unwrap();
        assert_eq!(
            first.problem,
            Problem::NonFiniteSh { coeff: 2, channel: 1, value: f32::NEG_INFINITY }
        );
        assert_eq!(
            first.to_string(),
            "Gaussian 1 has a non-finite SH coefficient 2 of channel green (-inf)"
        );
        let report = drop_invalid(&mut s);
        assert_eq!(report.non_finite, 2);
        assert_eq!(s.len(), 1);
    }

    #[test]
    fn messages_read_well() {
        let mut s = scene(20);
        s.positions[17] = Vec3::new(f32::NAN, 0.0, 1.0);
        assert_eq!(
            find_invalid(&s).unwrap().to_string(),
            "Gaussian 17 has a non-finite position (NaN, 0.0, 1.0)"
        );
        let r = RepairReport { total: 4721, non_finite: 2, zero_rotation: 1, too_large: 0 };
        assert_eq!(
            r.to_string(),
            "dropped 3 of 4721 Gaussians: 2 with non-finite values, 1 with a zero quaternion"
        );
        let r = RepairReport { total: 10, zero_rotation: 2, ..Default::default() };
        assert_eq!(r.to_string(), "dropped 2 of 10 Gaussians: 2 with zero quaternions");
        assert_eq!(
            RepairReport { total: 5, ..Default::default() }.to_string(),
            "all 5 Gaussians are valid"
        );
    }

    #[test]
    fn values_too_large_to_render_are_invalid() {
        let mut s = scene(6);
        // Finite, but its squares overflow, and the camera fit would shrink the scene to a dot.
        s.positions[1].x = 1e30;
        s.positions[2].z = -2e18;
        // exp(2 · 100) is infinite in f32: the covariance would be too.
        s.log_scales[3] = Vec3::new(-3.0, 100.0, -3.0);
        // Large but representable values stay.
        s.positions[4].y = 1e17;
        s.log_scales[5] = Vec3::splat(40.0);
        let first = find_invalid(&s).unwrap();
        assert_eq!(first.problem, Problem::FarPosition(Vec3::new(1e30, 0.0, 1.0)));
        assert!(first.to_string().contains("too far to render"), "{first}");
        let report = drop_invalid(&mut s);
        assert_eq!(report, RepairReport { total: 6, too_large: 3, ..Default::default() });
        assert!(report.to_string().contains("3 with a position beyond 1e18"), "{report}");
        let xs: Vec<f32> = s.positions.iter().map(|p| p.x).collect();
        assert_eq!(xs, vec![0.0, 4.0, 5.0]);
        let mut s = scene(2);
        s.log_scales[1].z = 44.5;
        let e = find_invalid(&s).unwrap();
        assert_eq!(e.index, 1);
        assert!(e.to_string().contains("whose covariance is infinite"), "{e}");
    }
}
