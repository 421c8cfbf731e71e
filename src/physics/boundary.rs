//! Boundary conditions: grid-node conditions applied in the grid update, and particle-level
//! conditions applied before P2G (PhysGaussian's `boundary_conditions`, `reference/mpm.md`).
//!
//! Every condition is a pure function of its parameters, the simulated time and the node or
//! particle it acts on. Moving colliders are placed analytically at `start + velocity (t − t₀)`
//! inside their window, never by mutating state, so a run resumed from a checkpoint sees exactly
//! the same boundaries and `apply_grid` may be called from many threads at once.
//!
//! Windows are half open: a condition with `start_time`, `end_time` acts for
//! `start_time ≤ t < end_time`, where `t` is the time at the start of the substep. Positions and
//! sizes are in simulation space; box "half sizes" are PhysGaussian's `size` (it tests
//! `|x − point| < size`).

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::Particles;
use super::grid::GridSpec;

/// How a collider surface treats velocity that moves into it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// The node takes the collider's velocity.
    Sticky,
    /// The normal component is removed, in both directions; tangential motion is free.
    Slip,
    /// Like slip, but only while moving into the surface; moving away is free.
    Separate,
    /// Coulomb friction with coefficient μ on the tangential velocity, separating when moving away.
    Friction(f32),
}

/// Why a boundary condition cannot be applied. The names are those of the condition's fields;
/// the spec's keys of the same names set them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoundaryError {
    #[error(
        "the friction coefficient must be finite and ≥ 0, got {0}; give `friction` a value such \
         as 0.3 (0 slides freely)"
    )]
    Friction(f32),
    #[error("{what} must be finite, got {value}")]
    NotFinite { what: &'static str, value: Vec3 },
    #[error("{what} must be a unit vector (use the constructor to normalise), got {value}")]
    NotUnit { what: &'static str, value: Vec3 },
    #[error(
        "the time window needs a finite start ≤ end, got [{start_time}, {end_time}); give a \
         finite `start_time` and an `end_time` no earlier than it"
    )]
    Window { start_time: f32, end_time: f32 },
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive { what: &'static str, value: Vec3 },
    #[error(
        "sequential release needs distinct finite start and end positions, got {start_position} \
         and {end_position}; give `start_position` and `end_position` different values"
    )]
    ReleasePositions { start_position: f32, end_position: f32 },
    #[error("sequential release needs at least one layer; set `layers` to 1 or more")]
    NoLayers,
    #[error(
        "rotation speeds must be finite, got angular speed {angular_speed} and translation speed \
         {translation_speed}"
    )]
    RotationSpeeds { angular_speed: f32, translation_speed: f32 },
}

impl Surface {
    fn validate(&self) -> Result<(), BoundaryError> {
        match *self {
            Surface::Friction(mu) if !(mu.is_finite() && mu >= 0.0) => {
                Err(BoundaryError::Friction(mu))
            }
            _ => Ok(()),
        }
    }
}

/// A condition on grid-node velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GridBoundary {
    /// Walls `thickness` nodes thick at every face of the domain (PhysGaussian's `bounding_box`,
    /// which removes only the outward component: that is `Surface::Separate`). Always active.
    Walls { thickness: usize, surface: Surface },
    /// PhysGaussian's `surface_collider`: nodes with (x − p(t))·n < 0 get the surface rule on
    /// their velocity relative to the collider. `normal` is the unit normal pointing into the free
    /// region; p(t) = point + velocity (t − start_time). Only the normal part of `velocity` moves
    /// the plane (a piston); a tangential part drags sticky and frictional surfaces (a belt).
    HalfSpace {
        point: Vec3,
        normal: Vec3,
        surface: Surface,
        velocity: Vec3,
        start_time: f32,
        end_time: f32,
    },
    /// A solid sphere with centre c(t) = center + velocity (t − start_time). Nodes strictly
    /// inside get the surface rule on v − velocity with the sphere's outward normal at the node.
    Sphere {
        center: Vec3,
        radius: f32,
        surface: Surface,
        velocity: Vec3,
        start_time: f32,
        end_time: f32,
    },
    /// PhysGaussian's `cuboid` (`set_velocity_on_cuboid`): nodes strictly inside the box
    /// |x − c(t)| < half_size, c(t) = center + velocity (t − start_time), take `velocity`.
    Cuboid { center: Vec3, half_size: Vec3, velocity: Vec3, start_time: f32, end_time: f32 },
    /// The grid half of [`ParticleBoundary::SequentialRelease`] (same fields, same schedule): nodes
    /// within reach of a held layer (1.5 dx·‖n‖₁, the B-spline support) get v = 0, so held
    /// particles gather exactly zero velocity and do not move at all. Released particles within
    /// that reach of the held part stay attached to it, as they would to real material.
    SequentialRelease {
        normal: Vec3,
        start_position: f32,
        end_position: f32,
        layers: u32,
        start_time: f32,
        end_time: f32,
    },
}

/// A condition on particle velocities, applied before P2G. Conditions that prescribe a velocity
/// also set the affine matrix C to that velocity field's gradient, so P2G transfers the prescribed
/// field itself rather than the centre value plus a stale gradient. The grid update still adds
/// g dt and stress to those nodes, so enforced motion is followed to O(dt) per substep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParticleBoundary {
    /// PhysGaussian's `particle_impulse`: particles inside the box |x − center| < half_size get
    /// v += force / m · dt during the `substeps` substeps that start at `start_time`. Selection
    /// is by current position at each of those substeps.
    Impulse { center: Vec3, half_size: Vec3, force: Vec3, start_time: f32, substeps: u32 },
    /// An impulse given as a velocity change (the spec's `delta_v`): particles inside the box get
    /// v += acceleration · dt during the `substeps` substeps that start at `start_time`, the same
    /// change for every particle whatever its mass. The job sets `acceleration` to
    /// delta_v / (dt · substeps) once the step is known.
    Kick { center: Vec3, half_size: Vec3, acceleration: Vec3, start_time: f32, substeps: u32 },
    /// PhysGaussian's `enforce_particle_translation`: particles inside the box that moves with
    /// the velocity, |x − c(t)| < half_size with c(t) = center + velocity (t − start_time), get
    /// v = velocity and C = 0.
    EnforceTranslation {
        center: Vec3,
        half_size: Vec3,
        velocity: Vec3,
        start_time: f32,
        end_time: f32,
    },
    /// PhysGaussian's `enforce_particle_velocity_rotation`: particles inside the cylinder about
    /// the unit `axis` through p(t) = point + translation_speed axis (t − start_time), with
    /// |(x − p)·axis| < half_height and distance to the axis < radius, get
    /// v = angular_speed axis × (x − p) + translation_speed axis (right-handed about `axis`).
    EnforceRotation {
        point: Vec3,
        axis: Vec3,
        radius: f32,
        half_height: f32,
        angular_speed: f32,
        translation_speed: f32,
        start_time: f32,
        end_time: f32,
    },
    /// PhysGaussian's `release_particles_sequentially`: the span from `start_position` to
    /// `end_position` along the unit `normal` (positions are x·normal) is cut into `layers`
    /// equal layers, numbered from the start side. During the window all particles in the span
    /// are held (v = 0, C = 0) and layer k is released at start_time + (k + 1)/layers ·
    /// (end_time − start_time). Particles outside the span are never held. Particle velocities
    /// alone do not stop the grid moving held particles (gravity and stress act on the nodes):
    /// pair it with the grid condition [`ParticleBoundary::pinning_grid_boundary`] returns.
    SequentialRelease {
        normal: Vec3,
        start_position: f32,
        end_position: f32,
        layers: u32,
        start_time: f32,
        end_time: f32,
    },
}

#[inline]
fn in_window(time: f32, start_time: f32, end_time: f32) -> bool {
    time >= start_time && time < end_time
}

/// Applies a surface condition for a static collider with outward normal `n` (unit) to `v`.
/// For a moving collider pass v − v_collider and add v_collider back.
#[inline]
pub fn apply_surface(surface: Surface, n: Vec3, v: Vec3) -> Vec3 {
    let vn = v.dot(n);
    match surface {
        Surface::Sticky => Vec3::ZERO,
        Surface::Slip => v - vn * n,
        Surface::Separate => {
            if vn < 0.0 {
                v - vn * n
            } else {
                v
            }
        }
        Surface::Friction(mu) => {
            if vn >= 0.0 {
                return v;
            }
            let vt = v - vn * n;
            let speed = vt.length();
            // The normal impulse −vn removes up to μ|vn| of tangential speed.
            if speed <= -mu * vn { Vec3::ZERO } else { vt * (1.0 + mu * vn / speed) }
        }
    }
}

/// The matrix K with K r = a × r.
#[inline]
fn cross_matrix(a: Vec3) -> Mat3 {
    Mat3::from_cols(Vec3::new(0.0, a.z, -a.y), Vec3::new(-a.z, 0.0, a.x), Vec3::new(a.y, -a.x, 0.0))
}

/// Sequential release schedule: the number of layers already released at `time`, or `None` when
/// nothing is held (outside the window, or every layer released).
#[inline]
fn released_layers(layers: u32, start_time: f32, end_time: f32, time: f32) -> Option<u32> {
    if layers == 0 || !in_window(time, start_time, end_time) {
        return None;
    }
    let frac = (time - start_time) / (end_time - start_time);
    let released = (frac * layers as f32).floor();
    (released < layers as f32).then_some(released as u32)
}

/// The span coordinate u ∈ [0, 1] from the start position to the end position.
#[inline]
fn span_coordinate(x: Vec3, normal: Vec3, start_position: f32, end_position: f32) -> f32 {
    (x.dot(normal) - start_position) / (end_position - start_position)
}

/// Whether a particle at `x` is held by a sequential release at `time`.
#[inline]
fn layer_held(
    x: Vec3,
    normal: Vec3,
    (start_position, end_position, layers): (f32, f32, u32),
    (start_time, end_time): (f32, f32),
    time: f32,
) -> bool {
    let Some(released) = released_layers(layers, start_time, end_time, time) else {
        return false;
    };
    let u = span_coordinate(x, normal, start_position, end_position);
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let layer = ((u * layers as f32).floor() as u32).min(layers - 1);
    layer >= released
}

fn check_finite(what: &'static str, value: Vec3) -> Result<(), BoundaryError> {
    if value.is_finite() { Ok(()) } else { Err(BoundaryError::NotFinite { what, value }) }
}

fn check_unit(what: &'static str, value: Vec3) -> Result<(), BoundaryError> {
    if value.is_finite() && (value.length() - 1.0).abs() < 1e-4 {
        Ok(())
    } else {
        Err(BoundaryError::NotUnit { what, value })
    }
}

fn check_window(start_time: f32, end_time: f32) -> Result<(), BoundaryError> {
    // A finite start keeps start + velocity (t − start) finite; the end may be +∞.
    if start_time.is_finite() && end_time >= start_time {
        Ok(())
    } else {
        Err(BoundaryError::Window { start_time, end_time })
    }
}

fn check_positive(what: &'static str, value: Vec3) -> Result<(), BoundaryError> {
    if value.is_finite() && value.min_element() > 0.0 {
        Ok(())
    } else {
        Err(BoundaryError::NotPositive { what, value })
    }
}

fn check_release(start_position: f32, end_position: f32, layers: u32) -> Result<(), BoundaryError> {
    if !(start_position.is_finite() && end_position.is_finite()) || start_position == end_position {
        return Err(BoundaryError::ReleasePositions { start_position, end_position });
    }
    if layers == 0 {
        return Err(BoundaryError::NoLayers);
    }
    Ok(())
}

impl GridBoundary {
    /// A static half space, always active; `normal` (pointing into the free region) is normalised.
    pub fn half_space(point: Vec3, normal: Vec3, surface: Surface) -> Self {
        GridBoundary::HalfSpace {
            point,
            normal: normal.normalize_or_zero(),
            surface,
            velocity: Vec3::ZERO,
            start_time: 0.0,
            end_time: f32::INFINITY,
        }
    }

    /// A static sphere, always active.
    pub fn sphere(center: Vec3, radius: f32, surface: Surface) -> Self {
        GridBoundary::Sphere {
            center,
            radius,
            surface,
            velocity: Vec3::ZERO,
            start_time: 0.0,
            end_time: f32::INFINITY,
        }
    }

    /// A box whose nodes take `velocity` while the box moves with it, always active.
    pub fn cuboid(center: Vec3, half_size: Vec3, velocity: Vec3) -> Self {
        GridBoundary::Cuboid {
            center,
            half_size,
            velocity,
            start_time: 0.0,
            end_time: f32::INFINITY,
        }
    }

    /// The grid half of a sequential release; `normal` is normalised.
    pub fn sequential_release(
        normal: Vec3,
        start_position: f32,
        end_position: f32,
        layers: u32,
        start_time: f32,
        end_time: f32,
    ) -> Self {
        GridBoundary::SequentialRelease {
            normal: normal.normalize_or_zero(),
            start_position,
            end_position,
            layers,
            start_time,
            end_time,
        }
    }

    /// Sets the collider velocity (half space, sphere, cuboid; other variants are unchanged).
    pub fn moving(mut self, v: Vec3) -> Self {
        match &mut self {
            GridBoundary::HalfSpace { velocity, .. }
            | GridBoundary::Sphere { velocity, .. }
            | GridBoundary::Cuboid { velocity, .. } => *velocity = v,
            GridBoundary::Walls { .. } | GridBoundary::SequentialRelease { .. } => {}
        }
        self
    }

    /// Sets the active window [start, end) (walls are always active and stay unchanged).
    pub fn during(mut self, start: f32, end: f32) -> Self {
        match &mut self {
            GridBoundary::HalfSpace { start_time, end_time, .. }
            | GridBoundary::Sphere { start_time, end_time, .. }
            | GridBoundary::Cuboid { start_time, end_time, .. }
            | GridBoundary::SequentialRelease { start_time, end_time, .. } => {
                *start_time = start;
                *end_time = end;
            }
            GridBoundary::Walls { .. } => {}
        }
        self
    }

    /// Whether the condition acts at `time`.
    pub fn is_active(&self, time: f32) -> bool {
        match *self {
            GridBoundary::Walls { .. } => true,
            GridBoundary::HalfSpace { start_time, end_time, .. }
            | GridBoundary::Sphere { start_time, end_time, .. }
            | GridBoundary::Cuboid { start_time, end_time, .. }
            | GridBoundary::SequentialRelease { start_time, end_time, .. } => {
                in_window(time, start_time, end_time)
            }
        }
    }

    /// The largest speed the condition prescribes, for the CFL bound.
    pub fn max_speed(&self) -> f32 {
        match *self {
            GridBoundary::Walls { .. } | GridBoundary::SequentialRelease { .. } => 0.0,
            GridBoundary::HalfSpace { velocity, .. }
            | GridBoundary::Sphere { velocity, .. }
            | GridBoundary::Cuboid { velocity, .. } => velocity.length(),
        }
    }

    /// Checks what `apply_grid` relies on: unit normals, positive sizes, finite values, sane windows.
    pub fn validate(&self) -> Result<(), BoundaryError> {
        match *self {
            GridBoundary::Walls { surface, .. } => surface.validate(),
            GridBoundary::HalfSpace { point, normal, surface, velocity, start_time, end_time } => {
                check_finite("half space point", point)?;
                check_unit("half space normal", normal)?;
                check_finite("half space velocity", velocity)?;
                surface.validate()?;
                check_window(start_time, end_time)
            }
            GridBoundary::Sphere { center, radius, surface, velocity, start_time, end_time } => {
                check_finite("sphere center", center)?;
                check_positive("sphere radius", Vec3::splat(radius))?;
                check_finite("sphere velocity", velocity)?;
                surface.validate()?;
                check_window(start_time, end_time)
            }
            GridBoundary::Cuboid { center, half_size, velocity, start_time, end_time } => {
                check_finite("cuboid center", center)?;
                check_positive("cuboid half size", half_size)?;
                check_finite("cuboid velocity", velocity)?;
                check_window(start_time, end_time)
            }
            GridBoundary::SequentialRelease {
                normal,
                start_position,
                end_position,
                layers,
                start_time,
                end_time,
            } => {
                check_unit("sequential release normal", normal)?;
                check_release(start_position, end_position, layers)?;
                check_window(start_time, end_time)
            }
        }
    }
}

impl ParticleBoundary {
    /// An impulse of `force` per particle for `substeps` substeps from `start_time`.
    pub fn impulse(
        center: Vec3,
        half_size: Vec3,
        force: Vec3,
        start_time: f32,
        substeps: u32,
    ) -> Self {
        ParticleBoundary::Impulse { center, half_size, force, start_time, substeps }
    }

    /// A velocity change of `acceleration` · dt a substep for `substeps` substeps from
    /// `start_time`.
    pub fn kick(
        center: Vec3,
        half_size: Vec3,
        acceleration: Vec3,
        start_time: f32,
        substeps: u32,
    ) -> Self {
        ParticleBoundary::Kick { center, half_size, acceleration, start_time, substeps }
    }

    /// Particles in the (moving) box move at `velocity`, always active.
    pub fn translation(center: Vec3, half_size: Vec3, velocity: Vec3) -> Self {
        ParticleBoundary::EnforceTranslation {
            center,
            half_size,
            velocity,
            start_time: 0.0,
            end_time: f32::INFINITY,
        }
    }

    /// Particles in the cylinder spin about `axis` (normalised) at `angular_speed` (rad/s,
    /// right-handed) and translate along it at `translation_speed`, always active.
    pub fn rotation(
        point: Vec3,
        axis: Vec3,
        radius: f32,
        half_height: f32,
        angular_speed: f32,
        translation_speed: f32,
    ) -> Self {
        ParticleBoundary::EnforceRotation {
            point,
            axis: axis.normalize_or_zero(),
            radius,
            half_height,
            angular_speed,
            translation_speed,
            start_time: 0.0,
            end_time: f32::INFINITY,
        }
    }

    /// Layers along `normal` (normalised) held and released in order over [start_time, end_time).
    pub fn sequential_release(
        normal: Vec3,
        start_position: f32,
        end_position: f32,
        layers: u32,
        start_time: f32,
        end_time: f32,
    ) -> Self {
        ParticleBoundary::SequentialRelease {
            normal: normal.normalize_or_zero(),
            start_position,
            end_position,
            layers,
            start_time,
            end_time,
        }
    }

    /// Sets the active window [start, end) (an impulse keeps its own start and substep count).
    pub fn during(mut self, start: f32, end: f32) -> Self {
        match &mut self {
            ParticleBoundary::EnforceTranslation { start_time, end_time, .. }
            | ParticleBoundary::EnforceRotation { start_time, end_time, .. }
            | ParticleBoundary::SequentialRelease { start_time, end_time, .. } => {
                *start_time = start;
                *end_time = end;
            }
            ParticleBoundary::Impulse { .. } | ParticleBoundary::Kick { .. } => {}
        }
        self
    }

    /// The grid condition that makes this one exact: for a sequential release, the grid half that
    /// zeroes the nodes held particles reach. Other conditions have none.
    pub fn pinning_grid_boundary(&self) -> Option<GridBoundary> {
        match *self {
            ParticleBoundary::SequentialRelease {
                normal,
                start_position,
                end_position,
                layers,
                start_time,
                end_time,
            } => Some(GridBoundary::SequentialRelease {
                normal,
                start_position,
                end_position,
                layers,
                start_time,
                end_time,
            }),
            _ => None,
        }
    }

    /// Whether the condition acts in the substep that starts at `time` and lasts `dt`.
    pub fn is_active(&self, time: f32, dt: f32) -> bool {
        match *self {
            ParticleBoundary::Impulse { start_time, substeps, .. }
            | ParticleBoundary::Kick { start_time, substeps, .. } => {
                impulse_active(start_time, substeps, time, dt)
            }
            ParticleBoundary::EnforceTranslation { start_time, end_time, .. }
            | ParticleBoundary::EnforceRotation { start_time, end_time, .. }
            | ParticleBoundary::SequentialRelease { start_time, end_time, .. } => {
                in_window(time, start_time, end_time)
            }
        }
    }

    /// The largest speed the condition prescribes, for the CFL bound (an impulse prescribes none:
    /// see [`impulse_speed_gain`]).
    pub fn max_speed(&self) -> f32 {
        match *self {
            ParticleBoundary::Impulse { .. }
            | ParticleBoundary::Kick { .. }
            | ParticleBoundary::SequentialRelease { .. } => 0.0,
            ParticleBoundary::EnforceTranslation { velocity, .. } => velocity.length(),
            ParticleBoundary::EnforceRotation {
                radius, angular_speed, translation_speed, ..
            } => (angular_speed * radius).hypot(translation_speed),
        }
    }

    /// Checks what `apply_particles` relies on: unit axes, positive sizes, finite values.
    pub fn validate(&self) -> Result<(), BoundaryError> {
        match *self {
            ParticleBoundary::Impulse { center, half_size, force, start_time, .. } => {
                check_finite("impulse center", center)?;
                check_positive("impulse half size", half_size)?;
                check_finite("impulse force", force)?;
                check_window(start_time, start_time)
            }
            ParticleBoundary::Kick { center, half_size, acceleration, start_time, .. } => {
                check_finite("impulse center", center)?;
                check_positive("impulse half size", half_size)?;
                check_finite("impulse acceleration", acceleration)?;
                check_window(start_time, start_time)
            }
            ParticleBoundary::EnforceTranslation {
                center,
                half_size,
                velocity,
                start_time,
                end_time,
            } => {
                check_finite("translation center", center)?;
                check_positive("translation half size", half_size)?;
                check_finite("translation velocity", velocity)?;
                check_window(start_time, end_time)
            }
            ParticleBoundary::EnforceRotation {
                point,
                axis,
                radius,
                half_height,
                angular_speed,
                translation_speed,
                start_time,
                end_time,
            } => {
                check_finite("rotation point", point)?;
                check_unit("rotation axis", axis)?;
                check_positive(
                    "rotation radius and half height",
                    Vec3::new(radius, half_height, 1.0),
                )?;
                if !(angular_speed.is_finite() && translation_speed.is_finite()) {
                    return Err(BoundaryError::RotationSpeeds { angular_speed, translation_speed });
                }
                check_window(start_time, end_time)
            }
            ParticleBoundary::SequentialRelease {
                normal,
                start_position,
                end_position,
                layers,
                start_time,
                end_time,
            } => {
                check_unit("sequential release normal", normal)?;
                check_release(start_position, end_position, layers)?;
                check_window(start_time, end_time)
            }
        }
    }
}

/// An impulse acts in the `substeps` substeps whose starts lie nearest to start_time + k dt,
/// k = 0, 1, ...: counting substeps with a half-step tolerance keeps f32 round-off in the
/// accumulated time from adding or dropping one.
#[inline]
fn impulse_active(start_time: f32, substeps: u32, time: f32, dt: f32) -> bool {
    let k = (time - start_time) / dt;
    k >= -0.5 && k < substeps as f32 - 0.5
}

/// The largest prescribed speed of all conditions (colliders, enforced translations and
/// rotations), over all time, for the caller's CFL check.
pub fn max_boundary_speed(grid: &[GridBoundary], particles: &[ParticleBoundary]) -> f32 {
    let g = grid.iter().map(GridBoundary::max_speed);
    let p = particles.iter().map(ParticleBoundary::max_speed);
    g.chain(p).fold(0.0, f32::max)
}

/// The largest velocity change the impulses give a particle of mass `min_mass` over all their
/// substeps of length `dt`, for the caller's CFL check.
pub fn impulse_speed_gain(particles: &[ParticleBoundary], min_mass: f32, dt: f32) -> f32 {
    particles
        .iter()
        .map(|b| match *b {
            ParticleBoundary::Impulse { force, substeps, .. } => {
                force.length() / min_mass * dt * substeps as f32
            }
            ParticleBoundary::Kick { acceleration, substeps, .. } => {
                acceleration.length() * dt * substeps as f32
            }
            _ => 0.0,
        })
        .fold(0.0, f32::max)
}

/// Applies one particle condition to one particle with position `x` and mass `m`.
#[inline]
fn apply_particle(
    b: &ParticleBoundary,
    x: Vec3,
    m: f32,
    v: &mut Vec3,
    c: &mut Mat3,
    time: f32,
    dt: f32,
) {
    match *b {
        ParticleBoundary::Impulse { center, half_size, force, start_time, substeps } => {
            if impulse_active(start_time, substeps, time, dt)
                && m > 0.0
                && ((x - center).abs() - half_size).max_element() < 0.0
            {
                *v += force / m * dt;
            }
        }
        ParticleBoundary::Kick { center, half_size, acceleration, start_time, substeps } => {
            if impulse_active(start_time, substeps, time, dt)
                && ((x - center).abs() - half_size).max_element() < 0.0
            {
                *v += acceleration * dt;
            }
        }
        ParticleBoundary::EnforceTranslation {
            center,
            half_size,
            velocity,
            start_time,
            end_time,
        } => {
            if !in_window(time, start_time, end_time) {
                return;
            }
            let c_t = center + velocity * (time - start_time);
            if ((x - c_t).abs() - half_size).max_element() < 0.0 {
                *v = velocity;
                *c = Mat3::ZERO;
            }
        }
        ParticleBoundary::EnforceRotation {
            point,
            axis,
            radius,
            half_height,
            angular_speed,
            translation_speed,
            start_time,
            end_time,
        } => {
            if !in_window(time, start_time, end_time) {
                return;
            }
            let p_t = point + (translation_speed * (time - start_time)) * axis;
            let offset = x - p_t;
            let h = offset.dot(axis);
            let radial = offset - h * axis;
            if h.abs() < half_height && radial.length_squared() < radius * radius {
                *v = angular_speed * axis.cross(offset) + translation_speed * axis;
                *c = cross_matrix(angular_speed * axis);
            }
        }
        ParticleBoundary::SequentialRelease {
            normal,
            start_position,
            end_position,
            layers,
            start_time,
            end_time,
        } => {
            let span = (start_position, end_position, layers);
            if layer_held(x, normal, span, (start_time, end_time), time) {
                *v = Vec3::ZERO;
                *c = Mat3::ZERO;
            }
        }
    }
}

/// Applies every particle condition at simulated time `time` (before the substep's P2G), in list
/// order for each particle. Particles are independent, so the parallel loop is deterministic.
pub fn apply_particles(
    boundaries: &[ParticleBoundary],
    particles: &mut Particles,
    time: f32,
    dt: f32,
) {
    if !boundaries.iter().any(|b| b.is_active(time, dt)) {
        return;
    }
    let Particles { x, v, c, mass, .. } = particles;
    x.par_iter()
        .zip(mass.par_iter())
        .zip(v.par_iter_mut())
        .zip(c.par_iter_mut())
        .with_min_len(1024)
        .for_each(|(((x, m), v), c)| {
            for b in boundaries {
                apply_particle(b, *x, *m, v, c, time, dt);
            }
        });
}

/// Applies every grid condition, in list order, to the velocity `v` of node `node` at simulated
/// time `time`. A pure function of its arguments.
#[inline]
pub fn apply_grid(
    boundaries: &[GridBoundary],
    spec: &GridSpec,
    node: [usize; 3],
    time: f32,
    v: &mut Vec3,
) {
    if boundaries.is_empty() {
        return;
    }
    let x = spec.node_position(node);
    for b in boundaries {
        match *b {
            GridBoundary::Walls { thickness, surface } => {
                for axis in 0..3 {
                    let mut n = Vec3::ZERO;
                    if node[axis] < thickness {
                        n[axis] = 1.0;
                    } else if node[axis] + thickness >= spec.n[axis] {
                        n[axis] = -1.0;
                    } else {
                        continue;
                    }
                    *v = apply_surface(surface, n, *v);
                }
            }
            GridBoundary::HalfSpace { point, normal, surface, velocity, start_time, end_time } => {
                if !in_window(time, start_time, end_time) {
                    continue;
                }
                let p_t = point + velocity * (time - start_time);
                if (x - p_t).dot(normal) < 0.0 {
                    *v = apply_surface(surface, normal, *v - velocity) + velocity;
                }
            }
            GridBoundary::Sphere { center, radius, surface, velocity, start_time, end_time } => {
                if !in_window(time, start_time, end_time) {
                    continue;
                }
                let d = x - (center + velocity * (time - start_time));
                let d2 = d.length_squared();
                if d2 < radius * radius {
                    let len = d2.sqrt();
                    // At the centre the normal is undefined: the node moves with the sphere.
                    *v = if len > 1e-6 * radius {
                        apply_surface(surface, d / len, *v - velocity) + velocity
                    } else {
                        velocity
                    };
                }
            }
            GridBoundary::Cuboid { center, half_size, velocity, start_time, end_time } => {
                if !in_window(time, start_time, end_time) {
                    continue;
                }
                let c_t = center + velocity * (time - start_time);
                if ((x - c_t).abs() - half_size).max_element() < 0.0 {
                    *v = velocity;
                }
            }
            GridBoundary::SequentialRelease {
                normal,
                start_position,
                end_position,
                layers,
                start_time,
                end_time,
            } => {
                let Some(released) = released_layers(layers, start_time, end_time, time) else {
                    continue;
                };
                // A held particle reaches nodes up to 1.5 dx away per axis; the small extra
                // keeps round-off from leaving one of them free.
                let reach = 1.51 * spec.dx * normal.abs().element_sum();
                let margin = reach / (end_position - start_position).abs();
                let u = span_coordinate(x, normal, start_position, end_position);
                if u >= released as f32 / layers as f32 - margin && u <= 1.0 + margin {
                    *v = Vec3::ZERO;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::solver::{SimParams, SimState, step_reference};
    use crate::physics::{Grid, Material, Model};

    const G: f32 = 9.8;

    fn grid_v(b: &[GridBoundary], spec: &GridSpec, node: [usize; 3], t: f32, v: Vec3) -> Vec3 {
        let mut v = v;
        apply_grid(b, spec, node, t, &mut v);
        v
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).length() < 1e-5
    }

    /// One particle at `x` with velocity `v`; returns its velocity and C after the conditions.
    fn particle_v(b: &[ParticleBoundary], x: Vec3, v: Vec3, t: f32, dt: f32) -> (Vec3, Mat3) {
        let mat = Material::new(Model::FixedCorotated, 1e5, 0.3, 1000.0);
        let mut p = Particles::default();
        p.push(x, v, 1e-6, 0, &mat);
        p.c[0] = Mat3::from_diagonal(Vec3::splat(3.0));
        apply_particles(b, &mut p, t, dt);
        (p.v[0], p.c[0])
    }

    #[test]
    fn surfaces_treat_inward_and_outward_motion() {
        let n = Vec3::Z;
        let into = Vec3::new(1.0, 0.0, -2.0);
        let away = Vec3::new(1.0, 0.0, 2.0);
        assert_eq!(apply_surface(Surface::Sticky, n, into), Vec3::ZERO);
        assert_eq!(apply_surface(Surface::Slip, n, into), Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(apply_surface(Surface::Slip, n, away), Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(apply_surface(Surface::Separate, n, away), away);
        assert_eq!(apply_surface(Surface::Separate, n, into), Vec3::new(1.0, 0.0, 0.0));
        // μ|vn| = 0.25·2 = 0.5 of the tangential speed 1 is removed.
        let f = apply_surface(Surface::Friction(0.25), n, into);
        assert!((f - Vec3::new(0.5, 0.0, 0.0)).length() < 1e-6, "{f}");
        assert_eq!(apply_surface(Surface::Friction(1.0), n, into), Vec3::ZERO);
        assert_eq!(apply_surface(Surface::Friction(1.0), n, away), away);
    }

    #[test]
    fn coulomb_friction_keeps_direction_and_reduces_to_separate_without_mu() {
        let n = Vec3::new(0.0, 0.6, 0.8);
        let t = Vec3::new(0.0, 0.8, -0.6);
        let b = Vec3::X;
        let v = 2.0 * t + 1.0 * b - 0.5 * n;
        let out = apply_surface(Surface::Friction(0.4), n, v);
        // |vt| = √5 loses 0.4·0.5 = 0.2 along its own direction; the normal part is gone.
        let vt = 2.0 * t + b;
        let want = vt * (1.0 - 0.2 / vt.length());
        assert!(close(out, want), "{out} vs {want}");
        assert!(out.dot(n).abs() < 1e-6);
        assert!(close(
            apply_surface(Surface::Friction(0.0), n, v),
            apply_surface(Surface::Separate, n, v)
        ));
        // Exactly at the threshold the node stops; no division by a zero tangential speed.
        assert_eq!(apply_surface(Surface::Friction(0.3), n, -n), Vec3::ZERO);
        let stop = apply_surface(Surface::Friction(2.0), n, 0.9 * t - 0.5 * n);
        assert_eq!(stop, Vec3::ZERO);
    }

    #[test]
    fn walls_act_on_the_outer_nodes_only() {
        let spec = GridSpec::cube(16, 1.0);
        let slip = [GridBoundary::Walls { thickness: 3, surface: Surface::Slip }];
        let v = Vec3::new(-1.0, 1.0, 1.0);
        assert_eq!(grid_v(&slip, &spec, [2, 8, 8], 0.0, v), Vec3::new(0.0, 1.0, 1.0));
        assert_eq!(grid_v(&slip, &spec, [13, 8, 8], 0.0, v), Vec3::new(0.0, 1.0, 1.0));
        assert_eq!(grid_v(&slip, &spec, [3, 8, 12], 0.0, v), v);
        let sep = [GridBoundary::Walls { thickness: 3, surface: Surface::Separate }];
        // A corner node moving out of the domain on every axis stops; moving in, it is free.
        assert_eq!(grid_v(&sep, &spec, [0, 0, 15], 0.0, Vec3::new(-1.0, -1.0, 1.0)), Vec3::ZERO);
        assert_eq!(
            grid_v(&sep, &spec, [0, 0, 15], 0.0, Vec3::new(1.0, 1.0, -1.0)),
            Vec3::new(1.0, 1.0, -1.0)
        );
    }

    #[test]
    fn half_space_applies_each_rule_on_the_far_side_only() {
        let spec = GridSpec::cube(16, 1.0);
        let plane = |s| [GridBoundary::half_space(Vec3::splat(0.5), Vec3::new(0.0, 0.0, 2.0), s)];
        let (below, on, above) = ([8, 8, 7], [8, 8, 8], [8, 8, 9]);
        let into = Vec3::new(1.0, 0.0, -2.0);
        let away = Vec3::new(1.0, 0.0, 2.0);
        let tangent = Vec3::new(1.0, 0.0, 0.0);
        let cases = [
            (Surface::Sticky, Vec3::ZERO, Vec3::ZERO),
            (Surface::Slip, tangent, tangent),
            (Surface::Separate, tangent, away),
            (Surface::Friction(0.25), 0.5 * tangent, away),
        ];
        for (s, want_into, want_away) in cases {
            let b = plane(s);
            assert!(close(grid_v(&b, &spec, below, 0.0, into), want_into), "{s:?} into");
            assert!(close(grid_v(&b, &spec, below, 0.0, away), want_away), "{s:?} away");
            for node in [on, above] {
                assert_eq!(grid_v(&b, &spec, node, 0.0, into), into, "{s:?} {node:?}");
            }
        }
    }

    #[test]
    fn moving_half_space_pushes_as_a_piston_and_drags_as_a_belt() {
        let spec = GridSpec::cube(16, 1.0);
        let u = Vec3::new(0.5, 0.0, 0.0);
        let piston = |s| {
            [GridBoundary::half_space(Vec3::splat(0.25), Vec3::X, s).moving(u).during(0.1, 1.0)]
        };
        // Node 5 sits at x = 0.3125: ahead of the plane at t = 0.1, behind it at t = 0.3.
        let node = [5, 8, 8];
        let rest = Vec3::ZERO;
        assert_eq!(grid_v(&piston(Surface::Slip), &spec, node, 0.1, rest), rest);
        assert!(close(grid_v(&piston(Surface::Slip), &spec, node, 0.3, rest), u));
        let side = Vec3::new(0.0, 0.3, 0.0);
        assert!(close(grid_v(&piston(Surface::Slip), &spec, node, 0.3, side), u + side));
        // Faster than the piston: free with Separate, held to it with Slip.
        let fast = Vec3::new(1.0, 0.0, 0.0);
        assert_eq!(grid_v(&piston(Surface::Separate), &spec, node, 0.3, fast), fast);
        assert!(close(grid_v(&piston(Surface::Slip), &spec, node, 0.3, fast), u));
        // A floor moving tangentially: sticky carries the node along, friction partly.
        let w = Vec3::new(0.0, 1.0, 0.0);
        let floor = |s| [GridBoundary::half_space(Vec3::splat(0.5), Vec3::Z, s).moving(w)];
        let falling = Vec3::new(0.0, 0.0, -1.0);
        assert!(close(grid_v(&floor(Surface::Sticky), &spec, [8, 8, 4], 0.0, falling), w));
        let f = grid_v(&floor(Surface::Friction(0.5)), &spec, [8, 8, 4], 0.0, falling);
        assert!(close(f, 0.5 * w), "{f}");
        // Its tangential motion does not move the plane.
        assert_eq!(grid_v(&floor(Surface::Sticky), &spec, [8, 8, 9], 5.0, falling), falling);
    }

    #[test]
    fn sphere_applies_rules_with_its_outward_normal() {
        let spec = GridSpec::cube(16, 1.0);
        let ball = |s| [GridBoundary::sphere(Vec3::splat(0.5), 0.2, s)];
        let front = [10, 8, 8]; // x = 0.625: normal +x.
        let into = Vec3::new(-1.0, 1.0, 0.0);
        let away = Vec3::new(1.0, 1.0, 0.0);
        let tangent = Vec3::new(0.0, 1.0, 0.0);
        assert_eq!(grid_v(&ball(Surface::Sticky), &spec, front, 0.0, into), Vec3::ZERO);
        assert!(close(grid_v(&ball(Surface::Slip), &spec, front, 0.0, into), tangent));
        assert!(close(grid_v(&ball(Surface::Slip), &spec, front, 0.0, away), tangent));
        assert_eq!(grid_v(&ball(Surface::Separate), &spec, front, 0.0, away), away);
        assert!(close(grid_v(&ball(Surface::Separate), &spec, front, 0.0, into), tangent));
        assert!(close(
            grid_v(&ball(Surface::Friction(0.5)), &spec, front, 0.0, into),
            0.5 * tangent
        ));
        // A diagonal node gets the radial normal.
        let diag = [9, 9, 8];
        let n = Vec3::new(1.0, 1.0, 0.0).normalize();
        let out = grid_v(&ball(Surface::Slip), &spec, diag, 0.0, Vec3::new(-1.0, 0.0, 0.0));
        assert!(out.dot(n).abs() < 1e-6, "{out}");
        assert_eq!(grid_v(&ball(Surface::Sticky), &spec, [14, 8, 8], 0.0, into), into);
        assert_eq!(grid_v(&ball(Surface::Slip), &spec, [8, 8, 8], 0.0, into), Vec3::ZERO);
    }

    #[test]
    fn moving_sphere_applies_rules_relative_to_its_velocity() {
        let spec = GridSpec::cube(16, 1.0);
        let u = Vec3::new(1.0, 0.0, 0.0);
        let ball = |s| [GridBoundary::sphere(Vec3::splat(0.5), 0.2, s).moving(u)];
        let (front, back, ahead) = ([10, 8, 8], [6, 8, 8], [14, 8, 8]);
        let rest = Vec3::ZERO;
        // In front, a resting node is hit: it takes the sphere's normal velocity.
        assert!(close(grid_v(&ball(Surface::Slip), &spec, front, 0.0, rest), u));
        assert!(close(grid_v(&ball(Surface::Separate), &spec, front, 0.0, rest), u));
        assert_eq!(grid_v(&ball(Surface::Friction(0.3)), &spec, front, 0.0, rest), u);
        // Behind, the sphere moves away: separate leaves the node, slip drags it.
        assert_eq!(grid_v(&ball(Surface::Separate), &spec, back, 0.0, rest), rest);
        assert!(close(grid_v(&ball(Surface::Slip), &spec, back, 0.0, rest), u));
        assert!(close(grid_v(&ball(Surface::Sticky), &spec, back, 0.0, rest), u));
        // The sphere moves: at t = 0.3 its centre is at x = 0.8.
        assert_eq!(grid_v(&ball(Surface::Sticky), &spec, ahead, 0.0, rest), rest);
        assert!(close(grid_v(&ball(Surface::Sticky), &spec, ahead, 0.3, rest), u));
        assert_eq!(grid_v(&ball(Surface::Sticky), &spec, back, 0.3, rest), rest);
    }

    #[test]
    fn cuboid_sets_velocity_inside_the_moving_box() {
        let spec = GridSpec::cube(16, 1.0);
        let u = Vec3::new(0.0, 0.0, -1.0);
        let b = [GridBoundary::cuboid(Vec3::splat(0.5), Vec3::splat(0.1), u).during(0.1, 0.5)];
        let v = Vec3::new(0.3, 0.2, 0.1);
        assert_eq!(grid_v(&b, &spec, [8, 8, 8], 0.05, v), v);
        assert_eq!(grid_v(&b, &spec, [8, 8, 8], 0.1, v), u);
        assert_eq!(grid_v(&b, &spec, [10, 8, 8], 0.1, v), v);
        // At t = 0.35 the box centre is at z = 0.25.
        assert_eq!(grid_v(&b, &spec, [8, 8, 8], 0.35, v), v);
        assert_eq!(grid_v(&b, &spec, [8, 8, 4], 0.35, v), u);
        assert_eq!(grid_v(&b, &spec, [8, 8, 4], 0.5, v), v);
    }

    #[test]
    fn grid_conditions_do_nothing_outside_their_window() {
        let spec = GridSpec::cube(16, 1.0);
        let node = [8, 8, 8];
        let c = Vec3::splat(0.5);
        let all = [
            GridBoundary::half_space(c + 0.1 * Vec3::Z, Vec3::Z, Surface::Sticky),
            GridBoundary::sphere(c, 0.2, Surface::Sticky),
            GridBoundary::cuboid(c, Vec3::splat(0.2), Vec3::X),
            GridBoundary::sequential_release(Vec3::Z, 0.2, 0.8, 1, 0.0, 1.0),
        ];
        let v = Vec3::new(0.0, 0.0, -1.0);
        for b in all {
            let b = [b.during(0.2, 0.4)];
            for t in [0.0, 0.1999, 0.4, 0.7] {
                assert_eq!(grid_v(&b, &spec, node, t, v), v, "{b:?} at {t}");
                assert!(!b[0].is_active(t));
            }
            for t in [0.2, 0.3999] {
                assert_ne!(grid_v(&b, &spec, node, t, v), v, "{b:?} at {t}");
                assert!(b[0].is_active(t));
            }
        }
    }

    #[test]
    fn impulse_acts_for_exactly_its_substeps_despite_round_off() {
        for dt in [1e-4f32, 3e-5, 1.0 / 3000.0, 2e-3, 4.1e-4] {
            for first in [0usize, 7, 1234] {
                let start = first as f32 * dt;
                let b = ParticleBoundary::impulse(Vec3::ZERO, Vec3::ONE, Vec3::X, start, 10);
                // The solver accumulates time in f64 and passes it as f32.
                let mut time = 0.0f64;
                let mut active = vec![];
                for k in 0..first + 30 {
                    if b.is_active(time as f32, dt) {
                        active.push(k);
                    }
                    time += dt as f64;
                }
                let want: Vec<usize> = (first..first + 10).collect();
                assert_eq!(active, want, "dt {dt}, first {first}");
            }
        }
    }

    #[test]
    fn impulse_adds_force_over_mass_inside_its_box() {
        let b = [ParticleBoundary::impulse(
            Vec3::splat(0.5),
            Vec3::splat(0.1),
            Vec3::new(0.0, 0.0, 2e-3),
            0.0,
            3,
        )];
        let v0 = Vec3::new(0.1, 0.0, 0.0);
        let (v, c) = particle_v(&b, Vec3::splat(0.55), v0, 0.0, 1e-3);
        // m = ρ V = 1e-3: Δv = F/m dt = 2e-3.
        assert!(close(v, v0 + Vec3::new(0.0, 0.0, 2e-3)), "{v}");
        assert_eq!(c, Mat3::from_diagonal(Vec3::splat(3.0)));
        assert_eq!(particle_v(&b, Vec3::splat(0.65), v0, 0.0, 1e-3).0, v0);
        assert_eq!(particle_v(&b, Vec3::splat(0.55), v0, 3e-3, 1e-3).0, v0);
    }

    #[test]
    fn enforced_translation_follows_its_moving_box() {
        let u = Vec3::new(0.5, 0.0, 0.0);
        let b =
            [ParticleBoundary::translation(Vec3::splat(0.5), Vec3::splat(0.05), u)
                .during(1.0, 2.0)];
        let v0 = Vec3::new(0.0, 0.0, -1.0);
        let (v, c) = particle_v(&b, Vec3::splat(0.52), v0, 1.0, 1e-3);
        assert_eq!((v, c), (u, Mat3::ZERO));
        // At t = 1.2 the box centre is at x = 0.6.
        assert_eq!(particle_v(&b, Vec3::splat(0.52), v0, 1.2, 1e-3).0, v0);
        assert_eq!(particle_v(&b, Vec3::new(0.62, 0.52, 0.52), v0, 1.2, 1e-3).0, u);
        for t in [0.99, 2.0] {
            assert_eq!(particle_v(&b, Vec3::splat(0.52), v0, t, 1e-3).0, v0, "t = {t}");
        }
    }

    #[test]
    fn enforced_rotation_is_right_handed_about_the_axis() {
        let (w, s) = (2.0, 0.5);
        let b = [ParticleBoundary::rotation(
            Vec3::splat(0.5),
            Vec3::new(0.0, 0.0, 3.0),
            0.2,
            0.1,
            w,
            s,
        )];
        let v0 = Vec3::new(0.0, 0.0, -1.0);
        let (v, c) = particle_v(&b, Vec3::new(0.6, 0.5, 0.5), v0, 0.0, 1e-3);
        assert!(close(v, Vec3::new(0.0, 0.2, 0.5)), "{v}");
        let r = Vec3::new(0.03, -0.07, 0.02);
        assert!(close(c * r, w * Vec3::Z.cross(r)), "{c}");
        let (v, _) = particle_v(&b, Vec3::new(0.5, 0.45, 0.55), v0, 0.0, 1e-3);
        assert!(close(v, Vec3::new(0.1, 0.0, 0.5)), "{v}");
        assert_eq!(particle_v(&b, Vec3::new(0.75, 0.5, 0.5), v0, 0.0, 1e-3).0, v0);
        assert_eq!(particle_v(&b, Vec3::new(0.6, 0.5, 0.65), v0, 0.0, 1e-3).0, v0);
        // The cylinder translates with the particles: at t = 0.2 its centre is at z = 0.6.
        let (v, _) = particle_v(&b, Vec3::new(0.6, 0.5, 0.65), v0, 0.2, 1e-3);
        assert!(close(v, Vec3::new(0.0, 0.2, 0.5)), "{v}");
        let late = [b[0].during(0.5, 1.0)];
        assert_eq!(particle_v(&late, Vec3::new(0.6, 0.5, 0.5), v0, 0.4, 1e-3).0, v0);
    }

    #[test]
    fn sequential_release_holds_layers_and_frees_them_in_order() {
        let held = |b: &ParticleBoundary, z: f32, t: f32| {
            let v0 = Vec3::new(0.1, 0.2, -0.3);
            let (v, c) = particle_v(&[*b], Vec3::new(0.5, 0.5, z), v0, t, 1e-3);
            if v == v0 {
                false
            } else {
                assert_eq!((v, c), (Vec3::ZERO, Mat3::ZERO));
                true
            }
        };
        let up = ParticleBoundary::sequential_release(Vec3::Z, 0.2, 0.8, 3, 1.0, 1.6);
        let zs = [0.1, 0.3, 0.5, 0.7, 0.9];
        let schedule = [
            (0.99, [false; 5]),
            (1.0, [false, true, true, true, false]),
            (1.19, [false, true, true, true, false]),
            (1.2, [false, false, true, true, false]),
            (1.45, [false, false, false, true, false]),
            (1.6, [false; 5]),
        ];
        for (t, want) in schedule {
            let got: Vec<bool> = zs.iter().map(|&z| held(&up, z, t)).collect();
            assert_eq!(got, want, "t = {t}");
        }
        // Reversed, the top layer goes first.
        let down = ParticleBoundary::sequential_release(-Vec3::Z, -0.8, -0.2, 3, 1.0, 1.6);
        let got: Vec<bool> = zs.iter().map(|&z| held(&down, z, 1.25)).collect();
        assert_eq!(got, [false, true, true, false, false]);
        // The grid half holds nodes up to 1.5 dx·‖n‖₁ in front of the held layers.
        let spec = GridSpec::cube(32, 1.0);
        let g = [up.pinning_grid_boundary().unwrap()];
        let v = Vec3::new(0.0, 0.0, -1.0);
        let at = |k: usize, t: f32| grid_v(&g, &spec, [16, 16, k], t, v);
        // At t = 1.25 the held span starts at z = 0.4 = 12.8 dx and ends at 0.8 = 25.6 dx.
        assert_eq!(at(11, 1.25), v);
        assert_eq!(at(12, 1.25), Vec3::ZERO);
        assert_eq!(at(27, 1.25), Vec3::ZERO);
        assert_eq!(at(28, 1.25), v);
        assert_eq!(at(12, 1.65), v);
        assert!(
            ParticleBoundary::translation(Vec3::ZERO, Vec3::ONE, Vec3::X)
                .pinning_grid_boundary()
                .is_none()
        );
    }

    #[test]
    fn particle_conditions_do_nothing_outside_their_window() {
        let c = Vec3::splat(0.5);
        let all = [
            ParticleBoundary::translation(c, Vec3::splat(0.2), Vec3::X),
            ParticleBoundary::rotation(c + 0.05 * Vec3::X, Vec3::Z, 0.2, 0.2, 3.0, 1.0),
            ParticleBoundary::sequential_release(Vec3::Z, 0.2, 0.8, 1, 0.0, 1.0),
        ];
        let v0 = Vec3::new(0.0, 0.0, -1.0);
        for b in all {
            let b = [b.during(0.2, 0.4)];
            for t in [0.0, 0.1999, 0.4, 0.7] {
                assert_eq!(particle_v(&b, c, v0, t, 1e-3).0, v0, "{b:?} at {t}");
            }
            for t in [0.2, 0.3999] {
                assert_ne!(particle_v(&b, c, v0, t, 1e-3).0, v0, "{b:?} at {t}");
            }
        }
    }

    #[test]
    fn max_speeds_cover_colliders_and_enforced_motion() {
        let grid = [
            GridBoundary::Walls { thickness: 3, surface: Surface::Slip },
            GridBoundary::cuboid(Vec3::ZERO, Vec3::ONE, Vec3::new(3.0, 4.0, 0.0)),
            GridBoundary::sphere(Vec3::ZERO, 1.0, Surface::Slip).moving(Vec3::new(0.0, 2.0, 0.0)),
        ];
        let particles = [
            ParticleBoundary::rotation(Vec3::ZERO, Vec3::Z, 0.6, 1.0, 10.0, 4.5),
            ParticleBoundary::impulse(Vec3::ZERO, Vec3::ONE, Vec3::new(0.0, 0.0, 2.0), 0.0, 5),
        ];
        assert_eq!(max_boundary_speed(&grid, &[]), 5.0);
        assert!((max_boundary_speed(&grid, &particles) - 7.5).abs() < 1e-5);
        assert_eq!(max_boundary_speed(&[], &[]), 0.0);
        assert!((impulse_speed_gain(&particles, 0.5, 0.1) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn validation_rejects_what_apply_cannot_handle() {
        let ok = GridBoundary::half_space(Vec3::ZERO, Vec3::new(0.0, 3.0, 4.0), Surface::Slip);
        assert!(ok.validate().is_ok());
        let GridBoundary::HalfSpace { normal, .. } = ok else { unreachable!() };
        assert!((normal - Vec3::new(0.0, 0.6, 0.8)).length() < 1e-6);
        let bad_grid = [
            GridBoundary::half_space(Vec3::ZERO, Vec3::ZERO, Surface::Slip),
            GridBoundary::half_space(Vec3::ZERO, Vec3::Z, Surface::Friction(-0.1)),
            GridBoundary::HalfSpace {
                point: Vec3::ZERO,
                normal: Vec3::new(0.0, 0.0, 2.0),
                surface: Surface::Slip,
                velocity: Vec3::ZERO,
                start_time: 0.0,
                end_time: 1.0,
            },
            GridBoundary::sphere(Vec3::ZERO, -1.0, Surface::Slip),
            GridBoundary::cuboid(Vec3::ZERO, Vec3::new(1.0, 0.0, 1.0), Vec3::ZERO),
            GridBoundary::cuboid(Vec3::ZERO, Vec3::ONE, Vec3::ZERO).during(1.0, 0.5),
            GridBoundary::cuboid(Vec3::ZERO, Vec3::ONE, Vec3::ZERO).during(f32::NEG_INFINITY, 1.0),
            GridBoundary::sequential_release(Vec3::Z, 0.5, 0.5, 3, 0.0, 1.0),
            GridBoundary::sequential_release(Vec3::Z, 0.2, 0.5, 0, 0.0, 1.0),
        ];
        let grid_errors = bad_grid.map(|b| b.validate().unwrap_err());
        assert!(matches!(grid_errors[0], BoundaryError::NotUnit { what: "half space normal", .. }));
        assert_eq!(grid_errors[1], BoundaryError::Friction(-0.1));
        assert!(matches!(grid_errors[2], BoundaryError::NotUnit { .. }));
        assert!(matches!(grid_errors[3], BoundaryError::NotPositive { what: "sphere radius", .. }));
        assert!(matches!(grid_errors[4], BoundaryError::NotPositive { .. }));
        assert_eq!(grid_errors[5], BoundaryError::Window { start_time: 1.0, end_time: 0.5 });
        assert!(matches!(grid_errors[6], BoundaryError::Window { .. }));
        assert!(matches!(grid_errors[7], BoundaryError::ReleasePositions { .. }));
        assert_eq!(grid_errors[8], BoundaryError::NoLayers);
        let bad_particles = [
            ParticleBoundary::rotation(Vec3::ZERO, Vec3::ZERO, 1.0, 1.0, 1.0, 0.0),
            ParticleBoundary::rotation(Vec3::ZERO, Vec3::Z, 0.0, 1.0, 1.0, 0.0),
            ParticleBoundary::translation(Vec3::ZERO, -Vec3::ONE, Vec3::X),
            ParticleBoundary::impulse(Vec3::ZERO, Vec3::ONE, Vec3::NAN, 0.0, 1),
            ParticleBoundary::sequential_release(Vec3::X, 0.0, 1.0, 0, 0.0, 1.0),
        ];
        let particle_errors = bad_particles.map(|b| b.validate().unwrap_err());
        assert!(matches!(particle_errors[0], BoundaryError::NotUnit { what: "rotation axis", .. }));
        assert!(matches!(particle_errors[1], BoundaryError::NotPositive { .. }));
        assert!(matches!(particle_errors[2], BoundaryError::NotPositive { .. }));
        assert!(matches!(
            particle_errors[3],
            BoundaryError::NotFinite { what: "impulse force", .. }
        ));
        assert_eq!(particle_errors[4], BoundaryError::NoLayers);
        assert!(
            ParticleBoundary::sequential_release(Vec3::X, 0.0, 1.0, 4, 0.0, 1.0).validate().is_ok()
        );
    }

    // Small simulations through the reference solver.

    struct Sim {
        state: SimState,
        params: SimParams,
        grid: Grid,
    }

    impl Sim {
        fn new(n: usize, dt: f32, gravity: Vec3, particles: Particles, mat: Material) -> Self {
            let spec = GridSpec::cube(n, 1.0);
            let params = SimParams {
                grid: spec,
                dt,
                gravity,
                grid_velocity_damping: 1.0,
                rpic_damping: 0.0,
                materials: vec![mat],
                grid_boundaries: vec![],
                particle_boundaries: vec![],
            };
            let grid = Grid::new(&spec);
            Self { state: SimState { particles, time: 0.0, substep: 0 }, params, grid }
        }

        fn run(&mut self, steps: usize) {
            for _ in 0..steps {
                let stats = step_reference(&mut self.state, &self.params, &mut self.grid);
                assert_eq!(stats.clamped, 0, "a particle left the grid");
            }
        }

        /// Steps until the simulated time reaches `t`.
        fn run_to(&mut self, t: f64) {
            while self.state.time + 0.5 * self.params.dt as f64 <= t {
                self.run(1);
            }
        }

        fn p(&self) -> &Particles {
            &self.state.particles
        }

        fn mean(&self, f: impl Fn(Vec3, Vec3) -> f32) -> f32 {
            let p = self.p();
            let sum: f64 = p.x.iter().zip(&p.v).map(|(x, v)| f(*x, *v) as f64).sum();
            (sum / p.len() as f64) as f32
        }
    }

    fn jelly(e: f32) -> Material {
        Material::new(Model::FixedCorotated, e, 0.3, 1000.0)
    }

    /// A box of particles `h` apart whose lowest particle centre is `lo`.
    fn block(lo: Vec3, counts: [usize; 3], h: f32, v0: Vec3, mat: &Material) -> Particles {
        let mut p = Particles::default();
        for i in 0..counts[0] {
            for j in 0..counts[1] {
                for k in 0..counts[2] {
                    let x = lo + h * Vec3::new(i as f32, j as f32, k as f32);
                    p.push(x, v0, h * h * h, 0, mat);
                }
            }
        }
        p
    }

    /// A cube of m³ particles at 8 per cell dropped onto a floor half space at z = 0.2.
    fn drop_on_floor(surface: Surface, v0: Vec3) -> Sim {
        let dx = 1.0 / 32.0;
        let h = 0.5 * dx;
        let mat = jelly(1e5);
        let lo = Vec3::new(0.3, 0.45, 0.2 + 2.0 * dx);
        let mut sim =
            Sim::new(32, 1e-4, Vec3::new(0.0, 0.0, -G), block(lo, [8; 3], h, v0, &mat), mat);
        sim.params.grid_boundaries = vec![
            GridBoundary::Walls { thickness: 3, surface: Surface::Slip },
            GridBoundary::half_space(Vec3::new(0.0, 0.0, 0.2), Vec3::Z, surface),
        ];
        sim
    }

    #[test]
    fn sim_cube_bounces_on_a_slip_floor_and_keeps_sliding() {
        let mut sim = drop_on_floor(Surface::Slip, Vec3::new(1.0, 0.0, -2.0));
        let (mut lowest, mut fell, mut rose, mut vx_min) =
            (f32::INFINITY, false, false, f32::INFINITY);
        for _ in 0..1200 {
            sim.run(1);
            let vz = sim.mean(|_, v| v.z);
            fell |= vz < -1.0;
            rose |= fell && vz > 0.3;
            vx_min = vx_min.min(sim.mean(|_, v| v.x));
            lowest = lowest.min(sim.p().x.iter().map(|x| x.z).fold(f32::INFINITY, f32::min));
        }
        eprintln!("slip: lowest {lowest}, final vz {}, min vx {vx_min}", sim.mean(|_, v| v.z));
        assert!(rose, "the cube bounces");
        assert!(vx_min > 0.98, "slip keeps the tangential velocity: {vx_min}");
        // Nodes below z = 0.2 are the floor; particles stop within a stencil of it.
        assert!(lowest > 0.2 - 1e-3, "lowest {lowest}");
    }

    /// A block resting on a floor half space at z = 0.2, launched sideways at `v0`.
    fn slide_on_floor(surface: Surface, v0: f32, e: f32, counts: [usize; 3]) -> Sim {
        let dx = 1.0 / 32.0;
        let h = 0.5 * dx;
        let mat = jelly(e);
        // Particles below z = 7.5 dx = 0.234 reach the floor nodes (z < 0.2).
        let lo = Vec3::new(0.2, 0.45, 7.4 * dx);
        let p = block(lo, counts, h, Vec3::new(v0, 0.0, 0.0), &mat);
        let mut sim = Sim::new(32, 1e-4, Vec3::new(0.0, 0.0, -G), p, mat);
        sim.params.grid_boundaries = vec![
            GridBoundary::Walls { thickness: 3, surface: Surface::Slip },
            GridBoundary::half_space(Vec3::new(0.0, 0.0, 0.2), Vec3::Z, surface),
        ];
        sim
    }

    #[test]
    fn sim_coulomb_friction_stops_a_block_after_v0_squared_over_2_mu_g() {
        let (mu, v0) = (0.3, 1.0);
        let mut sim = slide_on_floor(Surface::Friction(mu), v0, 1e5, [8, 8, 4]);
        let x0 = sim.mean(|x, _| x.x);
        let want = v0 * v0 / (2.0 * mu * G);
        let t_want = v0 / (mu * G);
        let mut stop = None;
        while stop.is_none() && sim.state.time < 2.0 * t_want as f64 {
            sim.run(10);
            if sim.mean(|_, v| v.x) <= 0.0 {
                stop = Some((sim.state.time as f32, sim.mean(|x, _| x.x) - x0));
            }
        }
        let (t, d) = stop.expect("the block stops");
        eprintln!(
            "friction μ {mu}, v0 {v0}: stopped after {d:.4} m in {t:.3} s; v0²/(2μg) = {want:.4} m in {t_want:.3} s"
        );
        assert!((d / want - 1.0).abs() < 0.2, "distance {d} vs {want}");
        assert!((t / t_want - 1.0).abs() < 0.2, "time {t} vs {t_want}");
    }

    #[test]
    fn sim_block_stops_on_a_sticky_floor_and_slides_on_a_slip_floor() {
        let mut sticky = slide_on_floor(Surface::Sticky, 1.0, 1e5, [8, 8, 4]);
        let mut slip = slide_on_floor(Surface::Slip, 1.0, 1e5, [8, 8, 4]);
        let (x0, mut peak) = (sticky.mean(|x, _| x.x), 0.0f32);
        for _ in 0..50 {
            sticky.run(100);
            peak = peak.max(sticky.mean(|x, _| x.x) - x0);
        }
        slip.run(5000);
        let (vs, vl) = (sticky.mean(|_, v| v.x), slip.mean(|_, v| v.x));
        let (ds, dl) = (sticky.mean(|x, _| x.x) - x0, slip.mean(|x, _| x.x) - x0);
        eprintln!(
            "after 0.5 s: sticky vx {vs:.4}, moved {ds:.4} (peak {peak:.4}); slip vx {vl:.4}, moved {dl:.4}"
        );
        assert!(vs.abs() < 0.05, "sticky vx {vs}");
        assert!(peak < 0.1, "sticky travel {peak}");
        assert!((vl - 1.0).abs() < 0.01, "slip vx {vl}");
        assert!((dl - 0.5).abs() < 0.01, "slip travel {dl}");
    }

    /// A resting cube of 8³ particles (4 cells a side) centred at `c` on a 32³ grid.
    fn cube_at(c: Vec3, dt: f32, gravity: Vec3) -> Sim {
        let h = 0.5 / 32.0;
        let mat = jelly(1e5);
        let lo = c - Vec3::splat(3.5 * h);
        Sim::new(32, dt, gravity, block(lo, [8; 3], h, Vec3::ZERO, &mat), mat)
    }

    fn max_displacement(a: &[Vec3], b: &[Vec3]) -> f32 {
        a.iter().zip(b).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max)
    }

    #[test]
    fn sim_cuboid_carries_particles_at_its_velocity() {
        let dx = 1.0 / 32.0;
        let c = Vec3::splat(0.4);
        let u = Vec3::new(0.5, 0.0, 0.0);
        let mut sim = cube_at(c, 2e-4, Vec3::new(0.0, 0.0, -G));
        // The box holds every node the cube reaches with 2 dx to spare, and moves 3.2 dx.
        let half = Vec3::splat(2.0 * dx + 2.0 * dx);
        sim.params.grid_boundaries = vec![GridBoundary::cuboid(c, half, u).during(0.01, 0.21)];
        let x0 = sim.p().x.clone();
        sim.run_to(0.01);
        // Before the window the cube falls freely.
        let fall = 0.5 * G * 0.01f32.powi(2);
        let dz = sim.mean(|x, _| x.z) - 0.4;
        assert!((dz + fall).abs() < 0.05 * fall, "free fall {dz} vs {}", -fall);
        let x1 = sim.p().x.clone();
        sim.run_to(0.21);
        let moved: Vec<Vec3> = sim.p().x.iter().zip(&x1).map(|(a, b)| *a - *b).collect();
        let worst = moved.iter().map(|d| (*d - 0.2 * u).length()).fold(0.0, f32::max);
        eprintln!("cuboid: worst deviation from u·t = {worst:.2e} over {}", (0.2 * u).length());
        assert!(worst < 1e-4, "worst {worst}");
        // Afterwards the cube flies on with the velocity it was given.
        sim.run_to(0.25);
        let vx = sim.mean(|_, v| v.x);
        assert!((vx - 0.5).abs() < 1e-3, "vx {vx}");
        assert!(max_displacement(&x0, &sim.p().x) > 0.1);
    }

    #[test]
    fn sim_enforced_translation_tracks_particles_in_its_moving_box() {
        let dx = 1.0 / 32.0;
        let c = Vec3::splat(0.4);
        let u = Vec3::new(0.5, 0.0, 0.0);
        let mut sim = cube_at(c, 2e-4, Vec3::new(0.0, 0.0, -G));
        // A box a quarter cell larger than the cube: a static one would lose it within 0.02 s.
        let half = Vec3::splat(2.0 * dx + 0.25 * dx);
        sim.params.particle_boundaries =
            vec![ParticleBoundary::translation(c, half, u).during(0.0, 0.1)];
        let x0 = sim.p().x.clone();
        sim.run_to(0.1);
        let dx_mean = sim.mean(|x, _| x.x) - 0.4;
        let dz_max = sim.p().x.iter().zip(&x0).map(|(a, b)| (a.z - b.z).abs()).fold(0.0, f32::max);
        eprintln!("translation: Δx {dx_mean:.5} (want 0.05), worst |Δz| {dz_max:.2e}");
        assert!((dx_mean - 0.05).abs() < 1e-3, "Δx {dx_mean}");
        // Only the per-substep g dt of the grid update leaks through: t·dt·g = 2e-4.
        assert!(dz_max < 5e-4, "Δz {dz_max}");
    }

    #[test]
    fn sim_enforced_rotation_spins_a_cylinder_at_omega() {
        let h = 0.5 / 32.0;
        let mat = jelly(1e5);
        let (center, r_max, half_h) = (Vec3::splat(0.5), 0.12, 0.04);
        let mut p = Particles::default();
        let n = (r_max / h) as i32;
        for i in -n..=n {
            for j in -n..=n {
                for k in -2..2 {
                    let off = h * Vec3::new(i as f32, j as f32, k as f32 + 0.5);
                    if off.truncate().length() < r_max && off.z.abs() < half_h {
                        p.push(center + off, Vec3::ZERO, h * h * h, 0, &mat);
                    }
                }
            }
        }
        let (w, s, t) = (5.0, 0.5, 0.2);
        let mut sim = Sim::new(32, 2e-4, Vec3::new(0.0, 0.0, -G), p, mat);
        // The cylinder follows the particles along the axis: a fixed one would lose them, and
        // gravity would then show it.
        let b = ParticleBoundary::rotation(center, Vec3::Z, r_max + 0.01, half_h + 0.005, w, s);
        sim.params.particle_boundaries = vec![b.during(0.0, t)];
        let x0 = sim.p().x.clone();
        sim.run_to(t as f64);
        let (mut angle, mut count, mut speed_ratio, mut ring) = (0.0, 0, 0.0, 0);
        for (a, (b, v)) in x0.iter().zip(sim.p().x.iter().zip(&sim.p().v)) {
            let (ra, rb) = ((*a - center).truncate(), (*b - center).truncate());
            if ra.length() > 0.03 {
                angle += ra.angle_to(rb);
                count += 1;
            }
            if (0.08..0.1).contains(&rb.length()) {
                let tangential = Vec3::Z.cross(rb.extend(0.0)).normalize();
                speed_ratio += v.dot(tangential) / (w * rb.length());
                ring += 1;
            }
        }
        let (angle, speed_ratio) = (angle / count as f32, speed_ratio / ring as f32);
        let dz = sim.mean(|x, _| x.z) - 0.5;
        eprintln!(
            "rotation: Δθ {angle:.4} (want {}), v_t/(ωr) {speed_ratio:.4}, Δz {dz:.4} (want {})",
            w * t,
            s * t
        );
        assert!((angle / (w * t) - 1.0).abs() < 0.02, "angle {angle}");
        assert!((speed_ratio - 1.0).abs() < 0.02, "speed ratio {speed_ratio}");
        // Each substep's grid update leaks g dt into the particles: t·dt·g = 0.4% of s·t here.
        assert!((dz / (s * t) - 1.0).abs() < 0.01, "Δz {dz}");
    }

    #[test]
    fn sim_sequential_release_holds_layers_still_and_drops_them_in_order() {
        let dx = 1.0 / 32.0;
        let h = 0.5 * dx;
        let mat = jelly(1e5);
        // One clump 2 dx thick near the bottom of each of three 0.2-thick layers, 4 dx below the
        // next layer, so a released clump is out of reach of the nodes still held above it.
        let mut p = Particles::default();
        for zc in [0.25, 0.45, 0.65] {
            let lo = Vec3::new(0.5, 0.5, zc) - Vec3::new(3.5 * h, 3.5 * h, 1.5 * h);
            let b = block(lo, [8, 8, 4], h, Vec3::ZERO, &mat);
            for i in 0..b.len() {
                p.push(b.x[i], b.v[i], b.volume0[i], 0, &mat);
            }
        }
        let layer = |i: usize| i / 256;
        let mut sim = Sim::new(32, 1e-4, Vec3::new(0.0, 0.0, -G), p, mat);
        let release = ParticleBoundary::sequential_release(Vec3::Z, 0.2, 0.8, 3, 0.0, 0.15);
        sim.params.particle_boundaries = vec![release];
        sim.params.grid_boundaries = vec![release.pinning_grid_boundary().unwrap()];
        let x0 = sim.p().x.clone();
        // Layer k is released at 0.05 (k + 1).
        let drop = |sim: &Sim, k: usize| {
            let p = sim.p();
            let moved: Vec<f32> =
                (0..p.len()).filter(|&i| layer(i) == k).map(|i| x0[i].z - p.x[i].z).collect();
            let held = (0..p.len())
                .filter(|&i| layer(i) == k)
                .all(|i| p.x[i] == x0[i] && p.v[i] == Vec3::ZERO);
            (moved.iter().sum::<f32>() / moved.len() as f32, held)
        };
        let fall = |since: f32, t: f32| 0.5 * G * (t - since).max(0.0).powi(2);
        for t in [0.04, 0.075, 0.125, 0.16] {
            sim.run_to(t as f64);
            for k in 0..3 {
                let (d, held) = drop(&sim, k);
                let release_at = 0.05 * (k + 1) as f32;
                let want = fall(release_at, t);
                eprintln!(
                    "t {t}: layer {k} dropped {d:.5} (free fall {want:.5}), exactly still {held}"
                );
                if t < release_at {
                    assert!(held, "layer {k} moved before its release at t = {t}");
                } else {
                    assert!((d / want - 1.0).abs() < 0.05, "layer {k} at t = {t}: {d} vs {want}");
                }
            }
        }
    }

    #[test]
    fn sim_impulse_adds_force_dt_substeps_of_momentum_per_particle() {
        let dt = 1e-4;
        let c = Vec3::splat(0.5);
        let mut sim = cube_at(c, dt, Vec3::ZERO);
        let force = Vec3::new(0.01, 0.0, 0.02);
        // The lower half of the cube, by position.
        let (center, half) = (c - Vec3::new(0.0, 0.0, 0.05), Vec3::new(0.2, 0.2, 0.05));
        let b = ParticleBoundary::impulse(center, half, force, 7.0 * dt, 10);
        sim.params.particle_boundaries = vec![b];
        let inside = sim.p().x.iter().filter(|x| x.z < 0.5).count();
        assert_eq!(inside, 256);
        sim.run(7);
        assert_eq!(sim.p().momentum(), [0.0; 3]);
        sim.run(40);
        let p = sim.p().momentum();
        let want = force.as_dvec3() * (inside as f64 * dt as f64 * 10.0);
        eprintln!("impulse: Δp {p:?}, want {want}");
        // Components without force stay at zero up to f32 round-off of the sums.
        let scale = want.length();
        for (got, want) in p.iter().zip(want.to_array()) {
            assert!((got - want).abs() < 1e-4 * want.abs() + 1e-5 * scale, "{got} vs {want}");
        }
    }

    #[test]
    fn sim_moving_half_space_pushes_a_block_ahead_of_it() {
        let dx = 1.0 / 32.0;
        let c = Vec3::splat(0.5);
        let mut sim = cube_at(c, 1e-4, Vec3::ZERO);
        let left = sim.p().x.iter().map(|x| x.x).fold(f32::INFINITY, f32::min);
        let u = Vec3::new(0.5, 0.0, 0.0);
        let start = Vec3::new(left - 2.0 * dx, 0.0, 0.0);
        sim.params.grid_boundaries =
            vec![GridBoundary::half_space(start, Vec3::X, Surface::Slip).moving(u)];
        sim.run_to(0.3);
        let plane = start.x + 0.5 * 0.3;
        let min_x = sim.p().x.iter().map(|x| x.x).fold(f32::INFINITY, f32::min);
        let vx = sim.mean(|_, v| v.x);
        eprintln!("piston at {plane:.4}: block's trailing particle at {min_x:.4}, mean vx {vx:.4}");
        assert!(min_x > plane - dx, "{min_x} behind the piston at {plane}");
        assert!(vx > 0.4, "vx {vx}");
    }

    #[test]
    fn sim_cube_does_not_fall_through_a_sphere() {
        let dx = 1.0 / 32.0;
        let (center, radius) = (Vec3::new(0.5, 0.5, 0.3), 0.1);
        let mut sim = cube_at(Vec3::new(0.5, 0.5, 0.4 + 4.0 * dx), 1e-4, Vec3::new(0.0, 0.0, -G));
        sim.params.grid_boundaries = vec![GridBoundary::sphere(center, radius, Surface::Separate)];
        let mut closest = f32::INFINITY;
        for _ in 0..40 {
            sim.run(50);
            let d = sim.p().x.iter().map(|x| (*x - center).length()).fold(f32::INFINITY, f32::min);
            closest = closest.min(d);
        }
        eprintln!("sphere r {radius}: closest particle {closest:.4}");
        // Free fall for 0.2 s would take the cube 0.2 m down, through the sphere.
        assert!(closest > radius - 1.5 * dx, "closest {closest}");
    }
}
