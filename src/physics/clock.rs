//! The substep clock: a substep length that respects the CFL bound and divides the frame time.

/// How simulated time advances between output frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    /// Substep length; `substeps_per_frame · substep_dt = frame_dt`.
    pub substep_dt: f32,
    pub substeps_per_frame: u32,
    /// Simulated time between output frames.
    pub frame_dt: f64,
}

/// The numbers behind a CFL decision, for messages and logs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CflBound {
    pub dx: f32,
    /// Largest elastic wave speed √((λ + 2μ)/ρ) over the materials.
    pub wave_speed: f32,
    /// Largest initial or prescribed speed.
    pub max_speed: f32,
    /// CFL number c.
    pub cfl: f32,
}

impl CflBound {
    /// The largest stable substep, c·dx / (max speed + wave speed).
    pub fn max_dt(&self) -> f64 {
        self.cfl as f64 * self.dx as f64 / (self.max_speed as f64 + self.wave_speed as f64)
    }
}

/// Why a clock cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error(
        "substep_dt = {requested:e} s exceeds the CFL bound {bound:e} s (= {cfl} · dx {dx} / (max speed \
         {max_speed} + wave speed {wave_speed:.1}) m/s); set `simulation.substep_dt` to at most \
         {bound:e} or to \"auto\""
    )]
    AboveCfl { requested: f64, bound: f64, cfl: f32, dx: f32, max_speed: f32, wave_speed: f32 },
    #[error(
        "a frame would need {substeps} substeps of {dt:.3e} s (at most {max} are allowed): the CFL \
         bound is {cfl} · dx {dx} / (max speed {max_speed} + wave speed {wave_speed:.1}) m/s; {fix}",
        max = MAX_SUBSTEPS_PER_FRAME,
        fix = too_many_fix(*max_speed, *wave_speed)
    )]
    TooManySubsteps { substeps: u64, dt: f64, cfl: f32, dx: f32, max_speed: f32, wave_speed: f32 },
}

/// What to change when a frame needs too many substeps: the larger of the two speeds.
fn too_many_fix(max_speed: f32, wave_speed: f32) -> &'static str {
    if max_speed > wave_speed {
        "the initial or prescribed speed dominates: lower `scene.velocity`, a region's `velocity` \
         or `angular_velocity`, or a boundary's speed"
    } else {
        "the material's wave speed dominates: lower the stiffness (`youngs_modulus`), use a \
         coarser grid (larger dx) or a higher frame rate (shorter frame_dt)"
    }
}

/// Most substeps a frame may take before the job is refused as impractical.
pub const MAX_SUBSTEPS_PER_FRAME: u64 = 10_000_000;

/// A clock for `frame_dt`: `requested` seconds (must respect the bound), or `None` for automatic.
pub fn plan(frame_dt: f64, requested: Option<f64>, bound: &CflBound) -> Result<Clock, ClockError> {
    let max_dt = bound.max_dt();
    let dt = match requested {
        Some(dt) if dt > max_dt * (1.0 + 1e-9) => {
            return Err(ClockError::AboveCfl {
                requested: dt,
                bound: max_dt,
                cfl: bound.cfl,
                dx: bound.dx,
                max_speed: bound.max_speed,
                wave_speed: bound.wave_speed,
            });
        }
        Some(dt) => dt,
        None => max_dt,
    };
    // Round the count up so frames land exactly on multiples of frame_dt with dt ≤ the request.
    let substeps = (frame_dt / dt - 1e-9).ceil().max(1.0);
    if substeps > MAX_SUBSTEPS_PER_FRAME as f64 {
        return Err(ClockError::TooManySubsteps {
            substeps: substeps as u64,
            dt,
            cfl: bound.cfl,
            dx: bound.dx,
            max_speed: bound.max_speed,
            wave_speed: bound.wave_speed,
        });
    }
    let substeps = substeps as u32;
    Ok(Clock {
        substep_dt: (frame_dt / substeps as f64) as f32,
        substeps_per_frame: substeps,
        frame_dt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bound() -> CflBound {
        // E = 1e5, ν = 0.3, ρ = 1000: wave speed ≈ 11.6 m/s; dx = 1/64.
        CflBound { dx: 1.0 / 64.0, wave_speed: 11.6, max_speed: 3.0, cfl: 0.4 }
    }

    #[test]
    fn auto_picks_the_largest_dividing_step_under_the_bound() {
        let b = bound();
        let c = plan(1.0 / 30.0, None, &b).unwrap();
        assert!(c.substep_dt as f64 <= b.max_dt() * (1.0 + 1e-6));
        assert!((c.substep_dt as f64 * c.substeps_per_frame as f64 - 1.0 / 30.0).abs() < 1e-9);
        // One substep fewer would break the bound.
        assert!(1.0 / 30.0 / (c.substeps_per_frame - 1) as f64 > b.max_dt());
    }

    #[test]
    fn a_step_above_the_bound_is_refused_with_the_numbers() {
        let e = plan(0.01, Some(1e-3), &bound()).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("exceeds the CFL bound 4.28") && text.contains("\"auto\""), "{text}");
        let ok = plan(0.01, Some(1e-4), &bound()).unwrap();
        assert_eq!((ok.substeps_per_frame, ok.substep_dt), (100, 1e-4));
    }

    #[test]
    fn too_many_substeps_name_the_speed_that_dominates() {
        let fast = CflBound { max_speed: 1e6, ..bound() };
        let text = plan(1.0, None, &fast).unwrap_err().to_string();
        assert!(text.contains("max speed 1000000") && text.contains("`scene.velocity`"), "{text}");
        let stiff = CflBound { wave_speed: 1e6, ..bound() };
        let text = plan(1.0, None, &stiff).unwrap_err().to_string();
        assert!(text.contains("wave speed dominates") && text.contains("youngs_modulus"), "{text}");
    }

    #[test]
    fn requested_steps_that_do_not_divide_the_frame_shrink() {
        let c = plan(0.01, Some(3e-4), &bound()).unwrap();
        assert_eq!(c.substeps_per_frame, 34);
        assert!(c.substep_dt < 3e-4);
    }
}
