//! The physics sections of a job spec: `[material]` (with `[[material.region]]`), `[simulation]`,
//! `[[boundary]]`, and the preparation keys of `[scene]` (`[scene.fill]`).
//!
//! Variant-specific parameters are optional fields checked by `validate` against the chosen model or
//! boundary kind, rather than internally tagged enums, so every error keeps its line and column.

use std::fmt;

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// How a position or size in the spec is to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SpaceFrame {
    /// Simulation space: the grid domain `[0, domain_size]³` (PhysGaussian's coordinates).
    #[default]
    Sim,
    /// World coordinates of the scene file, before any `[scene]` rotation.
    World,
    /// Fractions of the simulated object's bounding box: [0, 0, 0] is its minimum corner.
    Bounds,
}

/// Constitutive models (PhysGaussian's names in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MaterialModel {
    /// Fixed-corotated elasticity (`jelly`).
    Elastic,
    /// Compressible neo-Hookean elasticity.
    NeoHookean,
    /// von Mises plasticity with optional linear hardening (`metal`).
    Metal,
    /// Drucker–Prager plasticity with volume correction (`sand`).
    Sand,
    /// Herschel–Bulkley viscoplasticity (`foam`).
    Foam,
    /// Herschel–Bulkley viscoplasticity, a pasty default (same model as `foam`).
    Paste,
    /// Stomakhin et al. snow.
    Snow,
    /// von Mises with softening and fracture (`plasticine`).
    Plasticine,
    /// Weakly compressible fluid.
    Fluid,
}

impl MaterialModel {
    pub fn name(self) -> &'static str {
        match self {
            Self::Elastic => "elastic",
            Self::NeoHookean => "neo_hookean",
            Self::Metal => "metal",
            Self::Sand => "sand",
            Self::Foam => "foam",
            Self::Paste => "paste",
            Self::Snow => "snow",
            Self::Plasticine => "plasticine",
            Self::Fluid => "fluid",
        }
    }

    /// The model-specific keys this model reads.
    pub fn parameters(self) -> &'static [&'static str] {
        match self {
            Self::Elastic | Self::NeoHookean => &[],
            Self::Metal => &["yield_stress", "hardening"],
            Self::Sand => &["friction_angle_deg", "cohesion"],
            Self::Foam | Self::Paste => &["yield_stress", "viscosity", "flow_index"],
            Self::Snow => &["critical_compression", "critical_stretch", "hardening"],
            Self::Plasticine => &["yield_stress", "softening"],
            Self::Fluid => &["bulk_modulus", "gamma"],
        }
    }
}

/// `[material]` and each `[[material.region]]`: a model, its elastic constants, density and model
/// parameters. The section needs `model`; a region is a box (`half_size`) or a sphere (`radius`)
/// around `center` whose unset keys fall back to the section's. Later regions win where they overlap.
///
/// One struct serves both so the keys are declared once; `validate` refuses the region-only keys at
/// the top and `region` inside a region.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// The constitutive model: `elastic`, `neo_hookean`, `metal`, `sand`, `foam`, `paste`,
    /// `snow`, `plasticine` or `fluid` (required in `[material]`; a region defaults to the
    /// section's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<MaterialModel>,
    /// Young's modulus E, Pa, > 0 (default 1e5; a region: the section's).
    #[serde(alias = "E", skip_serializing_if = "Option::is_none")]
    pub youngs_modulus: Option<f32>,
    /// Poisson's ratio ν, dimensionless, 0 ≤ ν < 0.5 (default 0.3; a region: the section's).
    #[serde(alias = "nu", skip_serializing_if = "Option::is_none")]
    pub poisson_ratio: Option<f32>,
    /// Density ρ, kg/m³, > 0 (default 1000; a region: the section's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub density: Option<f32>,
    /// Initial yield stress τ_Y, Pa, ≥ 0 (metal, foam, paste, plasticine; default: the model's,
    /// or the section's for a region of the same model).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yield_stress: Option<f32>,
    /// Linear hardening ξ, dimensionless (metal), or snow's hardening exponent (default: the
    /// model's).
    #[serde(alias = "xi", skip_serializing_if = "Option::is_none")]
    pub hardening: Option<f32>,
    /// Drucker–Prager friction angle, degrees, in [0, 90) (sand; default: the model's).
    #[serde(alias = "friction_angle", skip_serializing_if = "Option::is_none")]
    pub friction_angle_deg: Option<f32>,
    /// Cohesion, dimensionless, ≥ 0 (sand; 0 is dry sand; default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cohesion: Option<f32>,
    /// Plastic viscosity η, Pa·s, ≥ 0 (foam, paste; default: the model's).
    #[serde(alias = "plastic_viscosity", skip_serializing_if = "Option::is_none")]
    pub viscosity: Option<f32>,
    /// Herschel–Bulkley flow index n > 0: 1 is Bingham, < 1 shear-thinning, > 1
    /// shear-thickening (foam, paste; default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flow_index: Option<f32>,
    /// Yield-stress loss per unit plastic strain, ≥ 0 (plasticine; default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub softening: Option<f32>,
    /// Snow's critical compression θ_c, in (0, 1) (default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critical_compression: Option<f32>,
    /// Snow's critical stretch θ_s, in (0, 1) (default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critical_stretch: Option<f32>,
    /// Fluid bulk modulus K, Pa, > 0 (default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bulk_modulus: Option<f32>,
    /// Fluid pressure exponent γ ≥ 1 (Tait's equation; default: the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f32>,
    /// Region only: its centre, in `frame` coordinates (required).
    #[serde(alias = "point", skip_serializing_if = "Option::is_none")]
    pub center: Option<[f32; 3]>,
    /// Region only: half extents of a box, each > 0 (no default: a region needs this or `radius`).
    #[serde(alias = "size", skip_serializing_if = "Option::is_none")]
    pub half_size: Option<[f32; 3]>,
    /// Region only: radius of a sphere, > 0 (no default: a region needs this or `half_size`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radius: Option<f32>,
    /// Region only: coordinates of `center`, `half_size`, `radius` (default `sim`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame: Option<SpaceFrame>,
    /// Region only: the velocity its particles' centre of mass starts with, m/s in simulation
    /// space whatever `frame`, finite. A region that sets this or `angular_velocity` starts as a
    /// body of its own, instead of with `[scene]`'s motion: a particle at x starts with
    /// `velocity` + ω × (x − c), c the centre of mass of the region's particles; the key it
    /// leaves unset takes `[scene]`'s value (default: a region that sets neither moves with the
    /// whole selection).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f32; 3]>,
    /// Region only: the spin its particles start with about their centre of mass, rad/s in
    /// simulation space whatever `frame`, as an axis scaled by the rate (right-handed), finite
    /// (default: `scene.angular_velocity` when the region sets `velocity`; see `velocity`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub angular_velocity: Option<[f32; 3]>,
    /// Section only: regions with their own material; later regions win where they overlap
    /// (default none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub region: Vec<MaterialSpec>,
}

/// Names of the model-specific keys of [`MaterialSpec`], in the order of
/// [`MaterialSpec::model_values`] and [`MaterialSpec::model_slots`].
pub const MODEL_KEYS: [&str; 11] = [
    "yield_stress",
    "hardening",
    "friction_angle_deg",
    "cohesion",
    "viscosity",
    "flow_index",
    "softening",
    "critical_compression",
    "critical_stretch",
    "bulk_modulus",
    "gamma",
];

impl MaterialSpec {
    /// The model-specific values, in the order of [`MODEL_KEYS`].
    pub fn model_values(&self) -> [Option<f32>; 11] {
        [
            self.yield_stress,
            self.hardening,
            self.friction_angle_deg,
            self.cohesion,
            self.viscosity,
            self.flow_index,
            self.softening,
            self.critical_compression,
            self.critical_stretch,
            self.bulk_modulus,
            self.gamma,
        ]
    }

    /// The model-specific slots, in the order of [`MODEL_KEYS`].
    pub fn model_slots(&mut self) -> [&mut Option<f32>; 11] {
        [
            &mut self.yield_stress,
            &mut self.hardening,
            &mut self.friction_angle_deg,
            &mut self.cohesion,
            &mut self.viscosity,
            &mut self.flow_index,
            &mut self.softening,
            &mut self.critical_compression,
            &mut self.critical_stretch,
            &mut self.bulk_modulus,
            &mut self.gamma,
        ]
    }

    /// The model-specific keys that are set, with their values.
    pub fn model_keys(&self) -> Vec<(&'static str, f32)> {
        MODEL_KEYS
            .into_iter()
            .zip(self.model_values())
            .filter_map(|(k, v)| v.map(|v| (k, v)))
            .collect()
    }
}

/// A time step: seconds, or `"auto"` (from the CFL bound).
#[derive(Debug, Clone, Copy, PartialEq, JsonSchema)]
#[schemars(untagged)]
pub enum TimeStep {
    Seconds(f64),
    #[schemars(with = "AutoLiteral")]
    Auto,
}

#[derive(JsonSchema)]
#[allow(dead_code)]
enum AutoLiteral {
    #[serde(rename = "auto")]
    Auto,
}

impl Serialize for TimeStep {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            TimeStep::Seconds(v) => s.serialize_f64(*v),
            TimeStep::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> Deserialize<'de> for TimeStep {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = TimeStep;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number of seconds or \"auto\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<TimeStep, E> {
                Ok(TimeStep::Seconds(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<TimeStep, E> {
                Ok(TimeStep::Seconds(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<TimeStep, E> {
                Ok(TimeStep::Seconds(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<TimeStep, E> {
                if v == "auto" {
                    Ok(TimeStep::Auto)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// How Gaussian covariances follow the deformation (paper Sec. 3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Kinematics {
    /// a = F A⁰ Fᵀ from the total deformation gradient (Eq. 8).
    #[default]
    TotalF,
    /// The rate form a ← a + dt (∇v a + a ∇vᵀ) (Eq. 10).
    Incremental,
}

/// `[simulation]`: the grid, the clock and global forces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSection {
    /// Where the simulation runs: `auto` (default) or `cpu`; both simulate on the CPU today, and
    /// `gpu` is refused until the GPU solver exists.
    pub backend: super::Backend,
    /// Grid nodes per axis (PhysGaussian's `n_grid`), 8..=1024 (default 64).
    #[serde(alias = "n_grid")]
    pub grid_resolution: u32,
    /// The domain is `[0, domain_size]³`, m, > 0 (PhysGaussian's `grid_lim`; default 2).
    #[serde(alias = "grid_lim")]
    pub domain_size: f32,
    /// Substep length, s, > 0 and within the CFL bound, or "auto" (default): the largest step
    /// the CFL bound allows that divides the frame time.
    pub substep_dt: TimeStep,
    /// Simulated time per output frame, s, > 0 (default: 1 / output.fps, real time).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_dt: Option<f64>,
    /// Gravity in simulation space, m/s², finite (default [0, 0, −9.8]).
    #[serde(alias = "g")]
    pub gravity: [f32; 3],
    /// Grid velocities are multiplied by this each substep, in (0, 1]; 1 (default) turns
    /// damping off.
    pub grid_velocity_damping: f32,
    /// RPIC damping r in [0, 1], or −1 for PIC (default 0: APIC).
    pub rpic_damping: f32,
    /// How covariances follow the deformation: `total_f` (Eq. 8, default) or `incremental`
    /// (Eq. 10).
    pub kinematics: Kinematics,
    /// CFL number c in dt ≤ c·dx / (max speed + wave speed), in (0, 1] (default 0.4).
    pub cfl: f32,
    /// Walls this many nodes thick at every face of the domain, 0..=grid_resolution / 4
    /// (default 3; 0: none). They remove outward velocity only; a `walls` boundary replaces
    /// them with its own thickness and surface. Grid nodes sit at i·dx for i < grid_resolution
    /// (dx = domain_size / grid_resolution), as in PhysGaussian's code, so the walls are centred
    /// at (domain_size − dx) / 2 on each axis, half a cell below the domain's centre where
    /// `scale`/`margin` place the object: at 64 nodes on 2 m, 1.6 cm.
    pub walls: u32,
    /// Write a full solver checkpoint every this many frames, 1..=100000 (default 10); the
    /// simulate stage resumes from the newest one, and frames in between go to one segment file.
    pub checkpoint_every: u32,
    /// Keep only this many newest checkpoints (default 0: all); the newest is never deleted.
    pub keep_checkpoints: u32,
}

impl Default for SimulationSection {
    fn default() -> Self {
        Self {
            backend: super::Backend::default(),
            grid_resolution: 64,
            domain_size: 2.0,
            substep_dt: TimeStep::Auto,
            frame_dt: None,
            gravity: [0.0, 0.0, -9.8],
            grid_velocity_damping: 1.0,
            rpic_damping: 0.0,
            kinematics: Kinematics::TotalF,
            cfl: 0.4,
            walls: 3,
            checkpoint_every: 10,
            keep_checkpoints: 0,
        }
    }
}

/// Kinds of `[[boundary]]` (PhysGaussian's names in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BoundaryKind {
    /// Walls at every face of the domain (`bounding_box`): `thickness`, `surface`.
    Walls,
    /// A plane collider (`surface_collider`): `center` (or `point`), `normal`, `surface`, `friction`,
    /// `velocity`.
    Surface,
    /// A sphere collider: `center`, `radius`, `surface`, `friction`, `velocity`.
    Sphere,
    /// Grid nodes in a moving box take its velocity (`cuboid`): `center`, `half_size`, `velocity`.
    Cuboid,
    /// A push on the particles in a box (`particle_impulse`): `center`, `half_size`, `force` or
    /// `delta_v`, `substeps`.
    Impulse,
    /// Particles in a box move at a set velocity (`enforce_particle_translation`).
    Translate,
    /// Particles in a cylinder spin about its axis (`enforce_particle_velocity_rotation`):
    /// `center`, `normal`, `radius`, `half_height`, `angular_speed`, `translation_speed`.
    Rotate,
    /// Particles are held in layers along `normal` and released in order
    /// (`release_particles_sequentially`): `start_position`, `end_position`, `layers`.
    Release,
}

impl BoundaryKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Walls => "walls",
            Self::Surface => "surface",
            Self::Sphere => "sphere",
            Self::Cuboid => "cuboid",
            Self::Impulse => "impulse",
            Self::Translate => "translate",
            Self::Rotate => "rotate",
            Self::Release => "release",
        }
    }

    /// Keys this kind requires and keys it accepts besides them (`kind`, `frame` and the time
    /// window are always accepted).
    pub fn keys(self) -> (&'static [&'static str], &'static [&'static str]) {
        match self {
            Self::Walls => (&[], &["thickness", "surface", "friction"]),
            Self::Surface => (&["center", "normal"], &["surface", "friction", "velocity"]),
            Self::Sphere => (&["center", "radius"], &["surface", "friction", "velocity"]),
            Self::Cuboid => (&["center", "half_size"], &["velocity", "reset"]),
            // Exactly one of `force` and `delta_v`; `validate` checks the pair.
            Self::Impulse => (&["center", "half_size"], &["force", "delta_v", "substeps"]),
            Self::Translate => (&["center", "half_size", "velocity"], &[]),
            Self::Rotate => (
                &["center", "normal", "radius", "half_height"],
                &["angular_speed", "translation_speed"],
            ),
            Self::Release => (&["normal", "start_position", "end_position", "layers"], &[]),
        }
    }
}

/// How a collider treats motion into it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceKind {
    /// Takes the collider's velocity.
    Sticky,
    /// Removes the normal velocity into the surface; free tangential motion.
    #[default]
    Slip,
    /// Slip while moving in; free when moving away.
    Separate,
    /// Coulomb friction with coefficient `friction`; free when moving away.
    Friction,
}

/// One `[[boundary]]` entry. Which keys apply depends on `kind` (see [`BoundaryKind`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BoundarySpec {
    /// What the boundary is: `walls`, `surface`, `sphere`, `cuboid`, `impulse`, `translate`,
    /// `rotate` or `release` (required; each kind's keys are listed with it).
    pub kind: BoundaryKind,
    /// Coordinates of positions and sizes: `sim` (default), `world` or `bounds`.
    #[serde(default)]
    pub frame: SpaceFrame,
    /// Active from this simulated time, s, ≥ 0 (default 0).
    #[serde(default)]
    pub start_time: f32,
    /// Active until this simulated time, s, after `start_time` (default: forever).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_time: Option<f32>,
    /// `walls`: thickness in grid nodes at every face, 1..=64 (default 3).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thickness: Option<u32>,
    /// `walls`, `surface`, `sphere`: `sticky`, `slip`, `separate` or `friction` (default
    /// `separate` for `walls`, as `simulation.walls` gives them: only motion into a wall is
    /// removed; `slip` for the others).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub surface: Option<SurfaceKind>,
    /// Coulomb friction coefficient μ ≥ 0, dimensionless; required with `surface = "friction"`
    /// and read only then.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction: Option<f32>,
    /// A point on the plane (`surface`), or the centre of the sphere, box or cylinder, in
    /// `frame` coordinates (m in simulation space); required by every kind but `walls` and
    /// `release`.
    #[serde(alias = "point", skip_serializing_if = "Option::is_none")]
    pub center: Option<[f32; 3]>,
    /// `surface`: the plane's normal, pointing to the free side; `rotate`: the cylinder's axis;
    /// `release`: the direction layers are released along. Any non-zero length (required by
    /// those kinds).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f32; 3]>,
    /// `cuboid`, `impulse`, `translate`: half extents of the box, each > 0, in `frame` units
    /// (required by those kinds).
    #[serde(alias = "size", skip_serializing_if = "Option::is_none")]
    pub half_size: Option<[f32; 3]>,
    /// `sphere`: its radius; `rotate`: the cylinder's radius; > 0, in `frame` units (required).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radius: Option<f32>,
    /// `rotate`: half the cylinder's height along `normal`, > 0, in `frame` units (required).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub half_height: Option<f32>,
    /// Velocity, m/s in simulation space (`frame = "world"`: world units per second): the
    /// collider's motion (`surface`, `sphere`, `cuboid`, default [0, 0, 0]), or the velocity
    /// `translate` imposes on its particles (required there).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f32; 3]>,
    /// `impulse`: force on each particle in the box, N, as a vector (PhysGaussian's `force`; the
    /// velocity it gives a particle, force / mass · substep_dt · substeps, depends on the
    /// particle's mass and on the step). Give this or `delta_v` (no default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub force: Option<[f32; 3]>,
    /// `impulse`: the velocity change the impulse gives each particle in the box, m/s in
    /// simulation space (`frame = "world"`: world units per second), as a vector, spread over
    /// `substeps` substeps: every particle gains the same velocity, whatever its mass and the
    /// step. Give this or `force` (no default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delta_v: Option<[f32; 3]>,
    /// `impulse`: substeps the force lasts from `start_time` (PhysGaussian's `num_dt`),
    /// 1..=100000000 (default 1).
    #[serde(alias = "num_dt", skip_serializing_if = "Option::is_none")]
    pub substeps: Option<u32>,
    /// `rotate`: angular speed about `normal`, rad/s, right-handed (default 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub angular_speed: Option<f32>,
    /// `rotate`: speed of the cylinder along `normal`, in `frame` units per second (default 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub translation_speed: Option<f32>,
    /// `release`: coordinate along `normal` where the first layer starts, in `frame` units
    /// (required).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_position: Option<f32>,
    /// `release`: coordinate along `normal` where the last layer ends, in `frame` units
    /// (required; ≠ `start_position`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_position: Option<f32>,
    /// `release`: number of layers released one after another between `start_time` and
    /// `end_time`, 1..=100000 (required).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub layers: Option<u32>,
    /// `cuboid`: PhysGaussian's `reset`: every grid velocity is zeroed for 15 substeps after
    /// `end_time`, so the pushed material stops with the cuboid (default false).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reset: Option<bool>,
}

impl BoundarySpec {
    /// The optional keys that are set, by name.
    pub fn set_keys(&self) -> Vec<&'static str> {
        let mut keys = Vec::new();
        let mut note = |k: &'static str, set: bool| {
            if set {
                keys.push(k);
            }
        };
        note("thickness", self.thickness.is_some());
        note("surface", self.surface.is_some());
        note("friction", self.friction.is_some());
        note("center", self.center.is_some());
        note("normal", self.normal.is_some());
        note("half_size", self.half_size.is_some());
        note("radius", self.radius.is_some());
        note("half_height", self.half_height.is_some());
        note("velocity", self.velocity.is_some());
        note("force", self.force.is_some());
        note("delta_v", self.delta_v.is_some());
        note("substeps", self.substeps.is_some());
        note("angular_speed", self.angular_speed.is_some());
        note("translation_speed", self.translation_speed.is_some());
        note("start_position", self.start_position.is_some());
        note("end_position", self.end_position.is_some());
        note("layers", self.layers.is_some());
        note("reset", self.reset.is_some());
        keys
    }
}

/// A signed coordinate axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub enum Axis {
    #[serde(rename = "x")]
    X,
    #[serde(rename = "y")]
    Y,
    #[default]
    #[serde(rename = "z")]
    Z,
    #[serde(rename = "-x")]
    NegX,
    #[serde(rename = "-y")]
    NegY,
    #[serde(rename = "-z")]
    NegZ,
}

impl Axis {
    pub fn vector(self) -> [f32; 3] {
        match self {
            Axis::X => [1.0, 0.0, 0.0],
            Axis::Y => [0.0, 1.0, 0.0],
            Axis::Z => [0.0, 0.0, 1.0],
            Axis::NegX => [-1.0, 0.0, 0.0],
            Axis::NegY => [0.0, -1.0, 0.0],
            Axis::NegZ => [0.0, 0.0, -1.0],
        }
    }
}

/// A rotation of the scene before simulation (PhysGaussian's `rotation_degree`/`rotation_axis`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RotationSpec {
    /// The axis turned about: 0 = x, 1 = y, 2 = z (required).
    pub axis: u32,
    /// The angle, degrees, right-handed about `axis` (required).
    pub degrees: f32,
}

/// `[scene.fill]`: internal filling of solid objects (paper Sec. 3.7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct FillSection {
    /// Fill the simulated object's interior with particles (default false).
    pub enabled: bool,
    /// Cells per axis of the filling grid over the object's bounds, 4..=1024 (default 64).
    #[serde(alias = "n_grid")]
    pub grid_resolution: u32,
    /// Opacity-field level above which a cell holding too few Gaussian centres is topped up to
    /// `particles_per_cell` (PhysGaussian's dense-cell pass); dimensionless, > 0 (default 5).
    pub density_threshold: f32,
    /// The surface level σ_th of the ray tests (PhysGaussian's `search_threshold`);
    /// dimensionless, > 0 (default 3).
    pub search_threshold: f32,
    /// The axis direction condition 1 ignores, usually an open side: 0 +x, 1 −x, 2 +y, 3 −y,
    /// 4 +z, 5 −z, or −1 for none (PhysGaussian's numbering; default 5).
    pub search_exclude_direction: i32,
    /// The axis direction of condition 2's parity ray, numbered as above (−1: none; default 4).
    pub ray_cast_direction: i32,
    /// Most particles the fill may add, 1..=100000000 (default 2000000); more is an error.
    pub max_particles: u64,
    /// Particles placed in each interior cell, 1..=64 (default 1).
    #[serde(alias = "max_partciels_per_cell", alias = "max_particles_per_cell")]
    pub particles_per_cell: u32,
    /// Limit filling to this box [xmin, xmax, ymin, ymax, zmin, zmax] of simulation space, m
    /// (default: the object's bounds).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub boundary: Option<[f32; 6]>,
    /// Render filled particles (they take the nearest Gaussian's colour), or keep them invisible
    /// (default false).
    #[serde(alias = "visualize")]
    pub visible: bool,
}

impl Default for FillSection {
    fn default() -> Self {
        Self {
            enabled: false,
            grid_resolution: 64,
            density_threshold: 5.0,
            search_threshold: 3.0,
            search_exclude_direction: 5,
            ray_cast_direction: 4,
            max_particles: 2_000_000,
            particles_per_cell: 1,
            boundary: None,
            visible: false,
        }
    }
}
