//! The physics of a validated spec with every default applied and no optional values left:
//! what the job layer turns into a simulation. Made by [`super::resolve::physics`], the one place
//! that reads the optional keys of `[material]`, `[simulation]` and `[[boundary]]`.
//!
//! Positions, sizes and directions are still in the spec's frames (`frame = "sim" | "world" |
//! "bounds"`): mapping them into simulation space needs the prepared scene, which is the job's.

use crate::physics::boundary::Surface;
use crate::physics::material::Material;

use super::physics::{Kinematics, SpaceFrame, TimeStep};
use super::{Backend, FillSection};

/// The resolved physics sections of a spec that has `[material]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Physics {
    /// Index 0 is `[material]`'s, index k + 1 is `material.region[k]`'s.
    pub materials: Vec<Material>,
    pub regions: Vec<Region>,
    pub simulation: Simulation,
    /// `[[boundary]]` entries in order.
    pub boundaries: Vec<Boundary>,
    pub fill: FillSection,
}

/// A `[[material.region]]`: where its material applies, and how its particles start to move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub frame: SpaceFrame,
    pub center: [f32; 3],
    pub shape: RegionShape,
    /// `None`: the region's particles move with the whole selection (`[scene]`'s motion).
    pub motion: Option<RegionMotion>,
}

/// A region's own initial motion, in simulation space: its particles start with
/// `velocity` + `angular_velocity` × (x − c), c their centre of mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionMotion {
    /// m/s.
    pub velocity: [f32; 3],
    /// rad/s, an axis scaled by the rate.
    pub angular_velocity: [f32; 3],
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RegionShape {
    Box { half_size: [f32; 3] },
    Sphere { radius: f32 },
}

/// `[simulation]` with the frame time known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Simulation {
    pub backend: Backend,
    pub grid_resolution: u32,
    pub domain_size: f32,
    pub substep_dt: TimeStep,
    /// Simulated seconds per output frame.
    pub frame_dt: f64,
    pub gravity: [f32; 3],
    pub grid_velocity_damping: f32,
    pub rpic_damping: f32,
    pub kinematics: Kinematics,
    pub cfl: f32,
    /// Implicit walls this many nodes thick (0: none; an explicit `walls` boundary replaces them).
    pub walls: u32,
    pub checkpoint_every: u32,
    pub keep_checkpoints: u32,
}

/// One `[[boundary]]`: its frame, time window and kind-specific values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Boundary {
    pub frame: SpaceFrame,
    pub start_time: f32,
    /// `f32::INFINITY` when the boundary never ends.
    pub end_time: f32,
    pub kind: BoundaryKind,
}

/// How an impulse is sized.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Push {
    /// PhysGaussian's force on each particle, N.
    Force([f32; 3]),
    /// The velocity change of the box's particles, m/s; the job turns it into a force at set-up.
    DeltaV([f32; 3]),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoundaryKind {
    Walls {
        thickness: u32,
        surface: Surface,
    },
    Surface {
        center: [f32; 3],
        normal: [f32; 3],
        surface: Surface,
        velocity: [f32; 3],
    },
    Sphere {
        center: [f32; 3],
        radius: f32,
        surface: Surface,
        velocity: [f32; 3],
    },
    Cuboid {
        center: [f32; 3],
        half_size: [f32; 3],
        velocity: [f32; 3],
        reset: bool,
    },
    Impulse {
        center: [f32; 3],
        half_size: [f32; 3],
        push: Push,
        substeps: u32,
    },
    Translate {
        center: [f32; 3],
        half_size: [f32; 3],
        velocity: [f32; 3],
    },
    Rotate {
        center: [f32; 3],
        normal: [f32; 3],
        radius: f32,
        half_height: f32,
        angular_speed: f32,
        translation_speed: f32,
    },
    Release {
        normal: [f32; 3],
        start_position: f32,
        end_position: f32,
        layers: u32,
    },
}
