//! From a validated, resolved job spec and a loaded scene to a ready simulation: preparation (rotate,
//! select, normalise), internal filling, particles with their volumes and materials, boundary
//! conditions in simulation space, and a clock that respects the CFL bound.
//!
//! Pure: the caller has read every file.

use glam::{Mat3, Vec3};

use super::boundary::{self, GridBoundary, ParticleBoundary, Surface};
use super::clock::{self, CflBound, Clock, ClockError};
use super::grid::GridSpec;
use super::material::{Material, Model};
use super::solver::{SimParams, SimState};
use super::{Particles, PlasticState};
use crate::scene::fill::{self, AxisDirection, FillError, FillOptions, Filled, GridResolution};
use crate::scene::prepare::{self, Preparation, PrepareError, Prepared, SimTransform, Target};
use crate::scene::{Aabb, Covariance, GaussianScene};
use crate::spec::JobSpec;
use crate::spec::physics::{
    Axis, BoundaryKind, BoundarySpec, Kinematics, MaterialModel, MaterialSpec, SimulationSection,
    SpaceFrame, SurfaceKind, TimeStep,
};
use crate::spec::resolve::model_defaults;

/// A simulation ready to run, with what the renderer needs to map particles back to Gaussians.
#[derive(Debug, Clone)]
pub struct Simulation {
    pub state: SimState,
    pub params: SimParams,
    pub clock: Clock,
    pub cfl: CflBound,
    pub kinematics: Kinematics,
    pub transform: SimTransform,
    /// Rest covariances A⁰ in simulation space, indexed by particle id.
    pub rest_covariances: Vec<Covariance>,
    /// For particle id i: the scene Gaussian whose colour and opacity it renders with.
    pub source_gaussian: Vec<usize>,
    /// Particle ids below this are the scene's simulated Gaussians; the rest were filled in.
    pub gaussian_particles: usize,
    /// Whether filled particles are rendered.
    pub render_filled: bool,
    /// Scene Gaussians rendered as they are.
    pub static_gaussians: Vec<usize>,
    /// Gaussians dropped by the opacity threshold.
    pub dropped: usize,
}

/// Why a simulation cannot be set up. All are problems of the spec against this scene (exit 2).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    #[error("preparing the scene: {0}")]
    Prepare(#[from] PrepareError),
    #[error("filling the object's interior: {0}")]
    Fill(#[from] FillError),
    #[error("{0}")]
    Clock(#[from] ClockError),
    #[error("`boundary[{index}]`: {problem}")]
    Boundary { index: usize, problem: super::boundary::BoundaryError },
    #[error("`material.region[{index}]` contains no particle; check its position and `frame`")]
    EmptyRegion { index: usize },
}

/// Substeps of PhysGaussian's cuboid `reset`.
pub const RESET_SUBSTEPS: u32 = 15;

/// The rotations that turn `up` into +z, as `(axis, degrees)` pairs for [`Preparation`].
pub fn up_axis_rotations(up: Axis) -> Vec<(usize, f32)> {
    match up {
        Axis::Z => vec![],
        Axis::NegZ => vec![(0, 180.0)],
        Axis::Y => vec![(0, 90.0)],
        Axis::NegY => vec![(0, -90.0)],
        Axis::X => vec![(1, -90.0)],
        Axis::NegX => vec![(1, 90.0)],
    }
}

/// The preparation the spec asks for.
pub fn preparation(spec: &JobSpec) -> Preparation {
    let s = &spec.scene;
    let sim = spec.simulation.clone().unwrap_or_default();
    let mut rotations = up_axis_rotations(s.up_axis);
    rotations.extend(s.rotations.iter().map(|r| (r.axis as usize, r.degrees)));
    let domain = Vec3::splat(sim.domain_size);
    let target = match s.scale {
        Some(scale) => Target::Scale { scale, center: 0.5 * domain },
        None => {
            Target::NormaliseTo { domain_min: Vec3::ZERO, domain_max: domain, margin: s.margin }
        }
    };
    let sim_region = s
        .sim_region
        .map(|b| Aabb { min: Vec3::new(b[0], b[2], b[4]), max: Vec3::new(b[1], b[3], b[5]) });
    Preparation { opacity_threshold: s.opacity_threshold, rotations, sim_region, target }
}

fn fill_options(spec: &JobSpec) -> FillOptions {
    let f = &spec.scene.fill;
    let dir = |i: i32| AxisDirection::from_official(i as i64);
    FillOptions {
        grid_resolution: GridResolution::CellsPerAxis(f.grid_resolution),
        boundary: f
            .boundary
            .map(|b| Aabb { min: Vec3::new(b[0], b[2], b[4]), max: Vec3::new(b[1], b[3], b[5]) }),
        density_threshold: f.density_threshold,
        search_threshold: f.search_threshold,
        exclude_direction: dir(f.search_exclude_direction),
        ray_cast_direction: dir(f.ray_cast_direction),
        particles_per_cell: f.particles_per_cell,
        max_particles: f.max_particles as usize,
        visible: f.visible,
        ..FillOptions::default()
    }
}

/// The physics material of a resolved `[material]` section or region.
pub fn material_of(m: &MaterialSpec) -> Material {
    let model_name = m.model.unwrap_or(MaterialModel::Elastic);
    let value = |v: Option<f32>, d: f32| v.unwrap_or(d);
    let model = match model_defaults(model_name) {
        Model::VonMises { yield_stress, hardening } => Model::VonMises {
            yield_stress: value(m.yield_stress, yield_stress),
            hardening: value(m.hardening, hardening),
        },
        Model::DruckerPrager { friction_angle_deg, cohesion } => Model::DruckerPrager {
            friction_angle_deg: value(m.friction_angle_deg, friction_angle_deg),
            cohesion: value(m.cohesion, cohesion),
        },
        Model::HerschelBulkley { yield_stress, viscosity, flow_index } => Model::HerschelBulkley {
            yield_stress: value(m.yield_stress, yield_stress),
            viscosity: value(m.viscosity, viscosity),
            flow_index: value(m.flow_index, flow_index),
        },
        Model::Snow { critical_compression, critical_stretch, hardening } => Model::Snow {
            critical_compression: value(m.critical_compression, critical_compression),
            critical_stretch: value(m.critical_stretch, critical_stretch),
            hardening: value(m.hardening, hardening),
        },
        Model::Plasticine { yield_stress, softening } => Model::Plasticine {
            yield_stress: value(m.yield_stress, yield_stress),
            softening: value(m.softening, softening),
        },
        Model::Fluid { bulk_modulus, gamma } => Model::Fluid {
            bulk_modulus: value(m.bulk_modulus, bulk_modulus),
            gamma: value(m.gamma, gamma),
        },
        elastic => elastic,
    };
    use crate::spec::resolve::{DEFAULT_DENSITY, DEFAULT_POISSON_RATIO, DEFAULT_YOUNGS_MODULUS};
    Material::new(
        model,
        value(m.youngs_modulus, DEFAULT_YOUNGS_MODULUS),
        value(m.poisson_ratio, DEFAULT_POISSON_RATIO),
        value(m.density, DEFAULT_DENSITY),
    )
}

/// Reads positions, lengths and directions of the spec in simulation space.
struct Frames<'a> {
    transform: &'a SimTransform,
    /// The simulated object's bounds in simulation space.
    bounds: Aabb,
}

impl Frames<'_> {
    fn point(&self, frame: SpaceFrame, p: [f32; 3]) -> Vec3 {
        let p = Vec3::from(p);
        match frame {
            SpaceFrame::Sim => p,
            SpaceFrame::World => self.transform.point_to_sim(p),
            SpaceFrame::Bounds => self.bounds.min + p * self.bounds.size(),
        }
    }

    /// Half extents of a box; in world frame the box's axes follow the rotation (approximated by
    /// the absolute rotation, which is exact for axis-permuting rotations).
    fn extents(&self, frame: SpaceFrame, h: [f32; 3]) -> Vec3 {
        let h = Vec3::from(h);
        match frame {
            SpaceFrame::Sim => h,
            SpaceFrame::World => {
                let q = self.transform.rotation;
                let abs = Mat3::from_cols(q.x_axis.abs(), q.y_axis.abs(), q.z_axis.abs());
                self.transform.scale * (abs * h)
            }
            SpaceFrame::Bounds => h * self.bounds.size(),
        }
    }

    fn length(&self, frame: SpaceFrame, l: f32) -> f32 {
        match frame {
            SpaceFrame::Sim => l,
            SpaceFrame::World => self.transform.scale * l,
            SpaceFrame::Bounds => l * self.bounds.size().max_element(),
        }
    }

    /// Unit directions (normals, axes).
    fn direction(&self, frame: SpaceFrame, d: [f32; 3]) -> Vec3 {
        let d = Vec3::from(d);
        let d = if frame == SpaceFrame::World { self.transform.direction_to_sim(d) } else { d };
        d.normalize_or_zero()
    }

    /// A coordinate `d` along the direction `n` of the frame, as a coordinate along the simulation
    /// space direction.
    fn along(&self, frame: SpaceFrame, n: [f32; 3], d: f32) -> f32 {
        let n_frame = Vec3::from(n).normalize_or_zero();
        let n_sim = self.direction(frame, n);
        match frame {
            SpaceFrame::Sim => d,
            SpaceFrame::World => n_sim.dot(self.transform.point_to_sim(d * n_frame)),
            SpaceFrame::Bounds => {
                n_sim.dot(self.bounds.min + d * n_frame.abs() * self.bounds.size())
            }
        }
    }

    /// Velocities scale with lengths.
    fn velocity(&self, frame: SpaceFrame, v: [f32; 3]) -> Vec3 {
        let v = Vec3::from(v);
        match frame {
            SpaceFrame::Sim | SpaceFrame::Bounds => v,
            SpaceFrame::World => self.transform.scale * self.transform.direction_to_sim(v),
        }
    }
}

/// Sets up the simulation of `scene` as `spec` describes. `spec.material` must be present.
pub fn build(spec: &JobSpec, scene: &GaussianScene) -> Result<Simulation, SetupError> {
    let sim = spec.simulation.clone().unwrap_or_default();
    let material_spec = spec.material.clone().unwrap_or_default();
    let prepared: Prepared = prepare::prepare(scene, &preparation(spec))?;
    let mut positions = prepared.positions.clone();
    let mut rest_covariances = prepared.covariances.clone();
    let mut source_gaussian = prepared.simulated.clone();
    let gaussian_particles = positions.len();
    let filled: Option<Filled> = if spec.scene.fill.enabled {
        let opacities: Vec<f32> = prepared.simulated.iter().map(|&i| scene.opacity(i)).collect();
        let filled = fill::fill(
            &prepared.positions,
            &prepared.covariances,
            &opacities,
            &fill_options(spec),
        )?;
        positions.extend_from_slice(&filled.positions);
        rest_covariances.extend(std::iter::repeat_n(filled.covariance(), filled.positions.len()));
        source_gaussian.extend(filled.nearest.iter().map(|&k| prepared.simulated[k]));
        Some(filled)
    } else {
        None
    };
    let grid = GridSpec::cube(sim.grid_resolution as usize, sim.domain_size);
    let bounds = bounds_of(&positions);
    let frames = Frames { transform: &prepared.transform, bounds };

    // Materials: 0 is the section's, region k is k + 1; later regions win.
    let mut materials = vec![material_of(&material_spec)];
    materials.extend(material_spec.region.iter().map(material_of));
    let mut material_ids = vec![0u32; positions.len()];
    for (k, region) in material_spec.region.iter().enumerate() {
        let frame = region.frame.unwrap_or_default();
        let center = frames.point(frame, region.center.unwrap_or_default());
        let inside: Box<dyn Fn(Vec3) -> bool> = match (region.half_size, region.radius) {
            (Some(h), _) => {
                let h = frames.extents(frame, h);
                Box::new(move |x: Vec3| ((x - center).abs() - h).max_element() <= 0.0)
            }
            (None, r) => {
                let r = frames.length(frame, r.unwrap_or(0.0));
                Box::new(move |x: Vec3| (x - center).length_squared() <= r * r)
            }
        };
        let mut any = false;
        for (id, x) in material_ids.iter_mut().zip(&positions) {
            if inside(*x) {
                *id = k as u32 + 1;
                any = true;
            }
        }
        if !any {
            return Err(SetupError::EmptyRegion { index: k });
        }
    }

    let volumes = particle_volumes(&grid, &positions, filled.as_ref(), gaussian_particles);
    let mut particles = Particles::default();
    let (lo, hi) = grid.safe_bounds(0.0);
    for (i, &x) in positions.iter().enumerate() {
        let mat = &materials[material_ids[i] as usize];
        particles.push(x.clamp(lo, hi), Vec3::ZERO, volumes[i], material_ids[i], mat);
    }
    for (p, &id) in particles.plastic.iter_mut().zip(&material_ids) {
        *p = PlasticState::initial(&materials[id as usize]);
    }

    let (grid_boundaries, particle_boundaries) = boundaries(spec, &sim, &frames)?;
    let wave_speed = materials.iter().map(Material::wave_speed).fold(0.0f32, f32::max);
    let min_mass = particles.mass.iter().copied().fold(f32::INFINITY, f32::min);
    let prescribed = boundary::max_boundary_speed(&grid_boundaries, &particle_boundaries);
    let cfl = CflBound { dx: grid.dx, wave_speed, max_speed: prescribed, cfl: sim.cfl };
    let frame_dt = sim.frame_dt.unwrap_or(1.0 / spec.output.fps);
    let requested = match sim.substep_dt {
        TimeStep::Seconds(dt) => Some(dt),
        TimeStep::Auto => None,
    };
    let mut clock = clock::plan(frame_dt, requested, &cfl)?;
    // An impulse adds speed the bound above does not know of: shrink the step until it fits.
    let gain = boundary::impulse_speed_gain(&particle_boundaries, min_mass, clock.substep_dt);
    if gain > 0.0 && requested.is_none() {
        let cfl2 = CflBound { max_speed: prescribed + gain, ..cfl };
        clock = clock::plan(frame_dt, None, &cfl2)?;
    }

    let mut grid_boundaries = grid_boundaries;
    for b in
        spec.boundary.iter().filter(|b| b.kind == BoundaryKind::Cuboid && b.reset == Some(true))
    {
        // PhysGaussian's reset: the whole grid at rest for 15 substeps after the cuboid stops.
        let end = b.end_time.unwrap_or(f32::INFINITY);
        let everywhere = Vec3::splat(sim.domain_size);
        grid_boundaries.push(
            GridBoundary::cuboid(0.5 * everywhere, everywhere, Vec3::ZERO)
                .during(end, end + RESET_SUBSTEPS as f32 * clock.substep_dt),
        );
    }
    let params = SimParams {
        grid,
        dt: clock.substep_dt,
        gravity: Vec3::from(sim.gravity),
        grid_velocity_damping: sim.grid_velocity_damping,
        rpic_damping: sim.rpic_damping,
        materials,
        grid_boundaries,
        particle_boundaries,
    };
    Ok(Simulation {
        state: SimState { particles, time: 0.0, substep: 0 },
        params,
        clock,
        cfl,
        kinematics: sim.kinematics,
        transform: prepared.transform,
        rest_covariances,
        source_gaussian,
        gaussian_particles,
        render_filled: spec.scene.fill.visible,
        static_gaussians: prepared.static_,
        dropped: prepared.dropped,
    })
}

fn bounds_of(points: &[Vec3]) -> Aabb {
    let first = points.first().copied().unwrap_or(Vec3::ZERO);
    let (min, max) = points.iter().fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    Aabb { min, max }
}

/// V⁰ = cell volume / particles in the cell (paper Sec. 3.3); filled particles share cells too.
fn particle_volumes(
    grid: &GridSpec,
    positions: &[Vec3],
    _filled: Option<&Filled>,
    _n: usize,
) -> Vec<f32> {
    use std::collections::HashMap;
    let cell = |x: Vec3| ((x - grid.origin) / grid.dx).floor().as_ivec3();
    let mut counts: HashMap<glam::IVec3, u32> = HashMap::new();
    for &x in positions {
        *counts.entry(cell(x)).or_default() += 1;
    }
    let cell_volume = grid.dx.powi(3);
    positions.iter().map(|&x| cell_volume / counts[&cell(x)] as f32).collect()
}

fn surface_of(b: &BoundarySpec) -> Surface {
    match b.surface.unwrap_or_default() {
        SurfaceKind::Sticky => Surface::Sticky,
        SurfaceKind::Slip => Surface::Slip,
        SurfaceKind::Separate => Surface::Separate,
        SurfaceKind::Friction => Surface::Friction(b.friction.unwrap_or(0.0)),
    }
}

fn boundaries(
    spec: &JobSpec,
    sim: &SimulationSection,
    frames: &Frames,
) -> Result<(Vec<GridBoundary>, Vec<ParticleBoundary>), SetupError> {
    let mut grid = Vec::new();
    let mut particles = Vec::new();
    let has_walls = spec.boundary.iter().any(|b| b.kind == BoundaryKind::Walls);
    if sim.walls > 0 && !has_walls {
        // The official `bounding_box` removes only outward velocity.
        grid.push(GridBoundary::Walls {
            thickness: sim.walls as usize,
            surface: Surface::Separate,
        });
    }
    for (index, b) in spec.boundary.iter().enumerate() {
        let f = b.frame;
        let start = b.start_time;
        let end = b.end_time.unwrap_or(f32::INFINITY);
        let p = |v: Option<[f32; 3]>| frames.point(f, v.unwrap_or_default());
        let vel = |v: Option<[f32; 3]>| frames.velocity(f, v.unwrap_or_default());
        let dir = |v: Option<[f32; 3]>| frames.direction(f, v.unwrap_or([0.0, 0.0, 1.0]));
        let ext = |v: Option<[f32; 3]>| frames.extents(f, v.unwrap_or_default());
        let len = |v: Option<f32>| frames.length(f, v.unwrap_or_default());
        match b.kind {
            BoundaryKind::Walls => grid.push(GridBoundary::Walls {
                thickness: b.thickness.unwrap_or(3) as usize,
                surface: surface_of(b),
            }),
            BoundaryKind::Surface => grid.push(
                GridBoundary::half_space(p(b.center), dir(b.normal), surface_of(b))
                    .moving(vel(b.velocity))
                    .during(start, end),
            ),
            BoundaryKind::Sphere => grid.push(
                GridBoundary::sphere(p(b.center), len(b.radius), surface_of(b))
                    .moving(vel(b.velocity))
                    .during(start, end),
            ),
            BoundaryKind::Cuboid => grid.push(
                GridBoundary::cuboid(p(b.center), ext(b.half_size), vel(b.velocity))
                    .during(start, end),
            ),
            BoundaryKind::Impulse => {
                let force = Vec3::from(b.force.unwrap_or_default());
                let force = if f == SpaceFrame::World {
                    frames.transform.direction_to_sim(force)
                } else {
                    force
                };
                particles.push(ParticleBoundary::impulse(
                    p(b.center),
                    ext(b.half_size),
                    force,
                    start,
                    b.substeps.unwrap_or(1),
                ))
            }
            BoundaryKind::Translate => particles.push(
                ParticleBoundary::translation(p(b.center), ext(b.half_size), vel(b.velocity))
                    .during(start, end),
            ),
            BoundaryKind::Rotate => particles.push(
                ParticleBoundary::rotation(
                    p(b.center),
                    dir(b.normal),
                    len(b.radius),
                    len(b.half_height),
                    b.angular_speed.unwrap_or(0.0),
                    frames.length(f, b.translation_speed.unwrap_or(0.0)),
                )
                .during(start, end),
            ),
            BoundaryKind::Release => {
                let normal = dir(b.normal);
                let along = |d: Option<f32>| {
                    frames.along(f, b.normal.unwrap_or([0.0, 0.0, 1.0]), d.unwrap_or(0.0))
                };
                let release = ParticleBoundary::sequential_release(
                    normal,
                    along(b.start_position),
                    along(b.end_position),
                    b.layers.unwrap_or(1),
                    start,
                    end,
                );
                if let Some(pin) = release.pinning_grid_boundary() {
                    grid.push(pin);
                }
                particles.push(release);
            }
        }
        let checked = match b.kind {
            BoundaryKind::Impulse
            | BoundaryKind::Translate
            | BoundaryKind::Rotate
            | BoundaryKind::Release => particles.last().map(ParticleBoundary::validate),
            _ => grid.last().map(GridBoundary::validate),
        };
        if let Some(Err(problem)) = checked {
            return Err(SetupError::Boundary { index, problem });
        }
    }
    Ok((grid, particles))
}
