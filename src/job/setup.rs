//! From a validated, resolved job spec and a loaded scene to a ready simulation: preparation
//! (rotate, select, normalise), internal filling, particles with their volumes and materials,
//! boundary conditions in simulation space, a clock that respects the CFL bound, and the map
//! from particles back to the scene's Gaussians that the render stage reads.
//!
//! Pure: the caller has read every file. This is where spec vocabulary becomes physics types;
//! physics itself knows nothing of specs.

use glam::{Mat3, Vec3};

use crate::checkpoint::GaussianMap;
use crate::exit::{Exit, ExitClass};
use crate::math::Covariance;
use crate::physics::boundary::{self, GridBoundary, ParticleBoundary};
use crate::physics::clock::{self, CflBound, ClockError};
use crate::physics::grid::GridSpec;
use crate::physics::material::Material;
use crate::physics::{Kinematics, Particles, PlasticState, SimParams, SimState, Simulation};
use crate::scene::fill::{self, AxisDirection, FillError, FillOptions, GridResolution};
use crate::scene::prepare::{self, Preparation, PrepareError, Prepared, SimTransform, Target};
use crate::scene::{Aabb, GaussianScene};
use crate::spec::physics::{Axis, SpaceFrame, TimeStep};
use crate::spec::resolved::{BoundaryKind, Physics, Push, RegionShape};
use crate::spec::{FillSection, SceneSection, physics as spec_physics};

/// A simulation ready to run, and how its particles map back to the scene's Gaussians.
#[derive(Debug, Clone)]
pub struct SimulationSetup {
    pub simulation: Simulation,
    /// What the render stage needs instead of setting the simulation up again.
    pub map: GaussianMap,
    /// Particle ids below this are the scene's simulated Gaussians; the rest were filled in.
    pub gaussian_particles: usize,
    /// How an impulse shrank the automatic substep, when it did.
    pub impulse_step: Option<ImpulseStep>,
    /// Particles that started outside the grid's usable region and were moved onto its edge
    /// (an object placed or scaled past the domain).
    pub moved_inside: usize,
}

/// An impulse that made the automatic substep shorter than the CFL bound alone: the bound knows
/// the wave speed and the prescribed speeds, not the speed an impulse adds, so the clock is
/// planned again with that speed added.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpulseStep {
    /// The `[[boundary]]` entry whose impulse adds the most speed.
    pub boundary: usize,
    /// The largest velocity change it gives one particle, m/s.
    pub gain: f32,
    /// Whether it is given as `force`: its gain is then force / mass of the lightest particle ·
    /// substep · substeps, and grows as particles get lighter (smaller cells, more particles per
    /// cell, a lower density).
    pub force: bool,
    /// The substep without the impulse, s.
    pub without: f32,
    /// The substep with it, s.
    pub with: f32,
}

impl SimulationSetup {
    /// Particles the job renders (ids `0..rendered`): the Gaussians, and the filled ones when
    /// they are visible.
    pub fn rendered(&self) -> usize {
        self.map.sources.len()
    }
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
    Boundary { index: usize, problem: boundary::BoundaryError },
    #[error("`material.region[{index}]` contains no particle; check its position and `frame`")]
    EmptyRegion { index: usize },
    #[error("{}", placed_outside_message(.center, .size, .lo, .hi, .allowed))]
    PlacedOutside {
        center: [f32; 3],
        /// The object's extent, m.
        size: [f32; 3],
        /// The grid's usable region.
        lo: [f32; 3],
        hi: [f32; 3],
        /// Where the centre may go, when the object fits at all.
        allowed: Option<[[f32; 3]; 2]>,
    },
}

fn placed_outside_message(
    center: &[f32; 3],
    size: &[f32; 3],
    lo: &[f32; 3],
    hi: &[f32; 3],
    allowed: &Option<[[f32; 3]; 2]>,
) -> String {
    let v = |a: &[f32; 3]| format!("[{:.3}, {:.3}, {:.3}]", a[0], a[1], a[2]);
    let head = format!(
        "`scene.center` = {center:?} puts part of the object outside the simulation domain: it \
         is {} m across, and particles must stay within {} .. {} (the domain less half a cell \
         at the low faces and 1.5 cells at the high ones)",
        v(size),
        v(lo),
        v(hi)
    );
    match allowed {
        Some([from, to]) => format!(
            "{head}; move `scene.center` into {} .. {}, or make the object smaller \
             (`scene.scale`, `scene.margin`)",
            v(from),
            v(to)
        ),
        None => format!(
            "{head}, which is less than the object's size; make it smaller (`scene.scale`, \
             `scene.margin`) or raise `simulation.domain_size`"
        ),
    }
}

impl ExitClass for SetupError {
    fn exit(&self) -> Exit {
        Exit::InvalidSpec
    }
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

/// The preparation `[scene]` asks for, in a domain of `domain_size`.
pub fn preparation(s: &SceneSection, domain_size: f32) -> Preparation {
    let mut rotations = up_axis_rotations(s.up_axis);
    rotations.extend(s.rotations.iter().map(|r| (r.axis as usize, r.degrees)));
    let domain = Vec3::splat(domain_size);
    let center = s.center.map_or(0.5 * domain, Vec3::from);
    let target = match s.scale {
        Some(scale) => Target::Scale { scale, center },
        None => Target::NormaliseTo {
            domain_min: Vec3::ZERO,
            domain_max: domain,
            margin: s.margin,
            center,
        },
    };
    let sim_region = s.sim_region.map(aabb);
    Preparation { opacity_threshold: s.opacity_threshold, rotations, sim_region, target }
}

/// `[xmin, xmax, ymin, ymax, zmin, zmax]` as a box.
fn aabb(b: [f32; 6]) -> Aabb {
    Aabb { min: Vec3::new(b[0], b[2], b[4]), max: Vec3::new(b[1], b[3], b[5]) }
}

fn fill_options(f: &FillSection) -> FillOptions {
    let dir = |i: i32| AxisDirection::from_official(i as i64);
    FillOptions {
        grid_resolution: GridResolution::CellsPerAxis(f.grid_resolution),
        boundary: f.boundary.map(aabb),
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

fn kinematics(k: spec_physics::Kinematics) -> Kinematics {
    match k {
        spec_physics::Kinematics::TotalF => Kinematics::TotalF,
        spec_physics::Kinematics::Incremental => Kinematics::Incremental,
    }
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

/// Sets up the simulation of `scene` as the resolved physics `p` and `[scene]` describe.
pub fn build(
    scene_section: &SceneSection,
    p: &Physics,
    scene: &GaussianScene,
) -> Result<SimulationSetup, SetupError> {
    let sim = &p.simulation;
    let prepared: Prepared = prepare::prepare(scene, &preparation(scene_section, sim.domain_size))?;
    let mut positions = prepared.positions.clone();
    let mut rest_covariances = prepared.covariances.clone();
    let mut source_gaussian = prepared.simulated.clone();
    let gaussian_particles = positions.len();
    if p.fill.enabled {
        let opacities: Vec<f32> = prepared.simulated.iter().map(|&i| scene.opacity(i)).collect();
        let filled = fill::fill(
            &prepared.positions,
            &prepared.covariances,
            &opacities,
            &fill_options(&p.fill),
        )?;
        // What the fill found is the first thing to look at when a capture fills badly.
        tracing::info!(
            "fill: {} particles added ({} topping up dense cells, {} inside the surface)",
            filled.positions.len(),
            filled.dense,
            filled.interior
        );
        positions.extend_from_slice(&filled.positions);
        rest_covariances.extend(std::iter::repeat_n(filled.covariance(), filled.positions.len()));
        source_gaussian.extend(filled.nearest.iter().map(|&k| prepared.simulated[k]));
    }
    let grid = GridSpec::cube(sim.grid_resolution as usize, sim.domain_size);
    let bounds = bounds_of(&positions);
    let frames = Frames { transform: &prepared.transform, bounds };

    // Materials: 0 is the section's, region k is k + 1; later regions win.
    let materials = p.materials.clone();
    let mut material_ids = vec![0u32; positions.len()];
    for (k, region) in p.regions.iter().enumerate() {
        let frame = region.frame;
        let center = frames.point(frame, region.center);
        let inside: Box<dyn Fn(Vec3) -> bool> = match region.shape {
            RegionShape::Box { half_size } => {
                let h = frames.extents(frame, half_size);
                Box::new(move |x: Vec3| ((x - center).abs() - h).max_element() <= 0.0)
            }
            RegionShape::Sphere { radius } => {
                let r = frames.length(frame, radius);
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

    let volumes = particle_volumes(&grid, &positions);
    // A filled particle is drawn as a ball of its own volume V⁰ (paper Sec. 3.7),
    // r = (3 V⁰ / 4π)^(1/3): the simulation grid's share, not the fill grid's cell.
    for (cov, &v) in
        rest_covariances[gaussian_particles..].iter_mut().zip(&volumes[gaussian_particles..])
    {
        *cov = Covariance::isotropic(filled_radius(v));
    }
    let mut particles = Particles::default();
    let (lo, hi) = grid.safe_bounds(0.0);
    if let Some(center) = scene_section.center {
        check_placement(Vec3::from(center), bounds, lo, hi)?;
    }
    let motions = initial_motions(scene_section, p, &positions, &volumes, &material_ids);
    let mut moved_inside = 0;
    for (i, &x) in positions.iter().enumerate() {
        let id = material_ids[i];
        let mat = &materials[id as usize];
        let inside = x.clamp(lo, hi);
        moved_inside += usize::from(inside != x);
        particles.push(inside, motions[id as usize].velocity(x), volumes[i], id, mat);
    }
    if moved_inside > 0 {
        tracing::warn!("{}", moved_inside_note(moved_inside, particles.len()));
    }
    // A spinning body's velocity field has the gradient [ω]×: APIC carries it in C, so the
    // first transfer moves the spin, not only each particle's centre velocity.
    for (c, &id) in particles.c.iter_mut().zip(&material_ids) {
        let motion = &motions[id as usize];
        if motion.angular != Vec3::ZERO {
            *c = motion.gradient();
        }
    }
    for (p, &id) in particles.plastic.iter_mut().zip(&material_ids) {
        *p = PlasticState::initial(&materials[id as usize]);
    }

    let (grid_boundaries, mut particle_boundaries, impulses) = boundaries(p, &frames)?;
    let wave_speed = materials.iter().map(Material::wave_speed).fold(0.0f32, f32::max);
    let min_mass = particles.mass.iter().copied().fold(f32::INFINITY, f32::min);
    // Initial speeds count like prescribed ones: the first substeps move at them.
    let prescribed = boundary::max_boundary_speed(&grid_boundaries, &particle_boundaries)
        .max(particles.v.iter().map(|v| v.length()).fold(0.0, f32::max));
    let cfl = CflBound { dx: grid.dx, wave_speed, max_speed: prescribed, cfl: sim.cfl };
    let frame_dt = sim.frame_dt;
    let requested = match sim.substep_dt {
        TimeStep::Seconds(dt) => Some(dt),
        TimeStep::Auto => None,
    };
    let mut clock = clock::plan(frame_dt, requested, &cfl)?;
    // An impulse adds speed the bound above does not know of: shrink the step until it fits. A
    // force gives the lightest particle force / mass · dt · substeps, which shrinks with the
    // step; a `delta_v` gives every particle in its box exactly |delta_v|, whatever the step.
    let gain_of = |i: &ImpulseEntry, dt: f32| match i.delta_v {
        Some(dv) => dv.length(),
        None => boundary::impulse_speed_gain(
            &particle_boundaries[i.particle..=i.particle],
            min_mass,
            dt,
        ),
    };
    let gains: Vec<f32> = impulses.iter().map(|i| gain_of(i, clock.substep_dt)).collect();
    let strongest = (0..gains.len()).max_by(|&a, &b| gains[a].total_cmp(&gains[b]));
    let mut impulse_step = None;
    if let Some(k) = strongest.filter(|&k| gains[k] > 0.0 && requested.is_none()) {
        let without = clock.substep_dt;
        let cfl2 = CflBound { max_speed: prescribed + gains[k], ..cfl };
        clock = clock::plan(frame_dt, None, &cfl2)?;
        if clock.substep_dt < without {
            let i = &impulses[k];
            impulse_step = Some(ImpulseStep {
                boundary: i.boundary,
                gain: gains[k],
                force: i.delta_v.is_none(),
                without,
                with: clock.substep_dt,
            });
        }
    }
    // A `delta_v` is spread over its substeps now that their length is known.
    for i in &impulses {
        let Some(dv) = i.delta_v else { continue };
        if let ParticleBoundary::Kick { acceleration, substeps, .. } =
            &mut particle_boundaries[i.particle]
        {
            *acceleration = dv / (clock.substep_dt * (*substeps).max(1) as f32);
        }
        if let Err(problem) = particle_boundaries[i.particle].validate() {
            return Err(SetupError::Boundary { index: i.boundary, problem });
        }
    }

    let mut grid_boundaries = grid_boundaries;
    for b in &p.boundaries {
        if let BoundaryKind::Cuboid { reset: true, .. } = b.kind {
            // PhysGaussian's reset: the whole grid at rest for 15 substeps after the cuboid stops.
            let end = b.end_time;
            let everywhere = Vec3::splat(sim.domain_size);
            grid_boundaries.push(
                GridBoundary::cuboid(0.5 * everywhere, everywhere, Vec3::ZERO)
                    .during(end, end + RESET_SUBSTEPS as f32 * clock.substep_dt),
            );
        }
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
    let rendered = if p.fill.visible { source_gaussian.len() } else { gaussian_particles };
    let map = GaussianMap {
        scene_gaussians: scene.len() as u64,
        particles: source_gaussian.len() as u64,
        dropped: prepared.dropped as u64,
        static_gaussians: prepared.static_.iter().map(|&g| g as u32).collect(),
        sources: source_gaussian[..rendered].iter().map(|&g| g as u32).collect(),
        transform: prepared.transform,
    };
    let simulation = Simulation {
        state: SimState { particles, time: 0.0, substep: 0 },
        params,
        clock,
        cfl,
        kinematics: kinematics(sim.kinematics),
        rest_covariances,
    };
    Ok(SimulationSetup { simulation, map, gaussian_particles, impulse_step, moved_inside })
}

/// An impulse among the particle boundaries, for the clock and for sizing a `delta_v`.
struct ImpulseEntry {
    /// Its index in `[[boundary]]`.
    boundary: usize,
    /// Its index among the particle boundaries.
    particle: usize,
    /// The velocity change in simulation space, for an impulse given as `delta_v`.
    delta_v: Option<Vec3>,
}

fn bounds_of(points: &[Vec3]) -> Aabb {
    let first = points.first().copied().unwrap_or(Vec3::ZERO);
    let (min, max) = points.iter().fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    Aabb { min, max }
}

/// What to say when `moved` of `total` particles started outside the grid's usable region.
pub fn moved_inside_note(moved: usize, total: usize) -> String {
    format!(
        "{moved} of {total} particles start outside the grid's usable region and were moved onto \
         its edge: lower `scene.scale` (or raise `scene.margin`), move `scene.center`, or raise \
         `simulation.domain_size`"
    )
}

/// Why a selection placed with `scene.center` does not fit: an error, not the edge clamp, since
/// the job asked for that place. `bounds` are the particles' in simulation space, `lo`..`hi` the
/// grid's usable region.
fn check_placement(center: Vec3, bounds: Aabb, lo: Vec3, hi: Vec3) -> Result<(), SetupError> {
    if bounds.min.cmpge(lo).all() && bounds.max.cmple(hi).all() {
        return Ok(());
    }
    // The centre may move where the object's offsets from it stay inside lo..hi.
    let (from, to) = (lo - (bounds.min - center), hi - (bounds.max - center));
    Err(SetupError::PlacedOutside {
        center: center.to_array(),
        size: bounds.size().to_array(),
        lo: lo.to_array(),
        hi: hi.to_array(),
        allowed: from.cmple(to).all().then(|| [from.to_array(), to.to_array()]),
    })
}

/// The initial motion of each material id: 0 (no region) and every region without a motion of
/// its own move with `[scene]`'s, about the selection's bounding-box centre; a region with one
/// spins about the centre of mass of the particles it holds.
fn initial_motions(
    s: &SceneSection,
    p: &Physics,
    positions: &[Vec3],
    volumes: &[f32],
    material_ids: &[u32],
) -> Vec<InitialMotion> {
    let scene = InitialMotion {
        velocity: s.velocity.map_or(Vec3::ZERO, Vec3::from),
        angular: s.angular_velocity.map_or(Vec3::ZERO, Vec3::from),
        center: if positions.is_empty() { Vec3::ZERO } else { bounds_of(positions).center() },
    };
    // Σ V⁰ x and Σ V⁰ per id: a region has one density, so its masses go as its volumes.
    let mut moments = vec![(glam::DVec3::ZERO, 0.0f64); p.regions.len() + 1];
    for ((x, &v), &id) in positions.iter().zip(volumes).zip(material_ids) {
        let m = &mut moments[id as usize];
        m.0 += x.as_dvec3() * v as f64;
        m.1 += v as f64;
    }
    let mut motions = vec![scene];
    for (k, region) in p.regions.iter().enumerate() {
        motions.push(match region.motion {
            None => scene,
            Some(m) => {
                let (sum, volume) = moments[k + 1];
                InitialMotion {
                    velocity: Vec3::from(m.velocity),
                    angular: Vec3::from(m.angular_velocity),
                    center: (sum / volume.max(f64::MIN_POSITIVE)).as_vec3(),
                }
            }
        });
    }
    motions
}

/// A rigid velocity field: `velocity` plus the spin `angular` about `center`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct InitialMotion {
    velocity: Vec3,
    angular: Vec3,
    center: Vec3,
}

impl InitialMotion {
    fn velocity(&self, x: Vec3) -> Vec3 {
        self.velocity + self.angular.cross(x - self.center)
    }

    /// ∂v/∂x of the field: the cross-product matrix of ω.
    fn gradient(&self) -> Mat3 {
        let w = self.angular;
        Mat3::from_cols(
            Vec3::new(0.0, w.z, -w.y),
            Vec3::new(-w.z, 0.0, w.x),
            Vec3::new(w.y, -w.x, 0.0),
        )
    }
}

/// The radius of a ball of volume `v`.
fn filled_radius(v: f32) -> f32 {
    (3.0 * v / (4.0 * std::f32::consts::PI)).cbrt()
}

/// V⁰ = cell volume / particles in the cell (paper Sec. 3.3); filled particles share cells too.
fn particle_volumes(grid: &GridSpec, positions: &[Vec3]) -> Vec<f32> {
    use std::collections::HashMap;
    let cell = |x: Vec3| ((x - grid.origin) / grid.dx).floor().as_ivec3();
    let mut counts: HashMap<glam::IVec3, u32> = HashMap::new();
    for &x in positions {
        *counts.entry(cell(x)).or_default() += 1;
    }
    let cell_volume = grid.dx.powi(3);
    positions.iter().map(|&x| cell_volume / counts[&cell(x)] as f32).collect()
}

/// Grid boundaries, particle boundaries, and which of the particle boundaries are impulses.
type Boundaries = (Vec<GridBoundary>, Vec<ParticleBoundary>, Vec<ImpulseEntry>);

/// The grid and particle boundaries in simulation space, and which particle boundaries are
/// impulses. An impulse given as `delta_v` has a zero force until the clock is known.
fn boundaries(p: &Physics, frames: &Frames) -> Result<Boundaries, SetupError> {
    let mut grid = Vec::new();
    let mut particles = Vec::new();
    let mut impulses = Vec::new();
    let has_walls = p.boundaries.iter().any(|b| matches!(b.kind, BoundaryKind::Walls { .. }));
    if p.simulation.walls > 0 && !has_walls {
        // The official `bounding_box` removes only outward velocity.
        grid.push(GridBoundary::Walls {
            thickness: p.simulation.walls as usize,
            surface: boundary::Surface::Separate,
        });
    }
    for (index, b) in p.boundaries.iter().enumerate() {
        let f = b.frame;
        let (start, end) = (b.start_time, b.end_time);
        let at = |v: [f32; 3]| frames.point(f, v);
        let vel = |v: [f32; 3]| frames.velocity(f, v);
        let dir = |v: [f32; 3]| frames.direction(f, v);
        let ext = |v: [f32; 3]| frames.extents(f, v);
        let len = |l: f32| frames.length(f, l);
        let is_particle = match b.kind {
            BoundaryKind::Walls { thickness, surface } => {
                grid.push(GridBoundary::Walls { thickness: thickness as usize, surface });
                false
            }
            BoundaryKind::Surface { center, normal, surface, velocity } => {
                grid.push(
                    GridBoundary::half_space(at(center), dir(normal), surface)
                        .moving(vel(velocity))
                        .during(start, end),
                );
                false
            }
            BoundaryKind::Sphere { center, radius, surface, velocity } => {
                grid.push(
                    GridBoundary::sphere(at(center), len(radius), surface)
                        .moving(vel(velocity))
                        .during(start, end),
                );
                false
            }
            BoundaryKind::Cuboid { center, half_size, velocity, .. } => {
                grid.push(
                    GridBoundary::cuboid(at(center), ext(half_size), vel(velocity))
                        .during(start, end),
                );
                false
            }
            BoundaryKind::Impulse { center, half_size, push, substeps } => {
                let (force, delta_v) = match push {
                    Push::Force(force) => {
                        let force = Vec3::from(force);
                        let force = if f == SpaceFrame::World {
                            frames.transform.direction_to_sim(force)
                        } else {
                            force
                        };
                        (force, None)
                    }
                    Push::DeltaV(dv) => (Vec3::ZERO, Some(vel(dv))),
                };
                let (center, half_size) = (at(center), ext(half_size));
                impulses.push(ImpulseEntry { boundary: index, particle: particles.len(), delta_v });
                particles.push(match delta_v {
                    Some(_) => {
                        ParticleBoundary::kick(center, half_size, Vec3::ZERO, start, substeps)
                    }
                    None => ParticleBoundary::impulse(center, half_size, force, start, substeps),
                });
                true
            }
            BoundaryKind::Translate { center, half_size, velocity } => {
                particles.push(
                    ParticleBoundary::translation(at(center), ext(half_size), vel(velocity))
                        .during(start, end),
                );
                true
            }
            BoundaryKind::Rotate {
                center,
                normal,
                radius,
                half_height,
                angular_speed,
                translation_speed,
            } => {
                particles.push(
                    ParticleBoundary::rotation(
                        at(center),
                        dir(normal),
                        len(radius),
                        len(half_height),
                        angular_speed,
                        len(translation_speed),
                    )
                    .during(start, end),
                );
                true
            }
            BoundaryKind::Release { normal, start_position, end_position, layers } => {
                let along = |d: f32| frames.along(f, normal, d);
                let release = ParticleBoundary::sequential_release(
                    dir(normal),
                    along(start_position),
                    along(end_position),
                    layers,
                    start,
                    end,
                );
                if let Some(pin) = release.pinning_grid_boundary() {
                    grid.push(pin);
                }
                particles.push(release);
                true
            }
        };
        let checked = if is_particle {
            particles.last().map(ParticleBoundary::validate)
        } else {
            grid.last().map(GridBoundary::validate)
        };
        if let Some(Err(problem)) = checked {
            return Err(SetupError::Boundary { index, problem });
        }
    }
    Ok((grid, particles, impulses))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::fast::{self, Workspace};

    /// A ball at rest without gravity and an impulse on all of it, on a grid of `cells`.
    fn spec(push: &str, cells: u32) -> String {
        format!(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\ncount = 2000\n[material]\n\
             model = \"elastic\"\n[simulation]\ngrid_resolution = {cells}\ngravity = [0, 0, 0]\n\
             [[boundary]]\nkind = \"impulse\"\ncenter = [1, 1, 1]\nhalf_size = [1, 1, 1]\n\
             frame = \"sim\"\n{push}\nsubsteps = 3\n"
        )
    }

    fn set_up(text: &str) -> SimulationSetup {
        let spec = crate::spec::parse(text, "job.toml").unwrap();
        let inputs =
            super::super::JobInputs::from_spec(std::path::Path::new("job.toml"), spec).unwrap();
        build(&inputs.spec.scene, inputs.physics.as_ref().unwrap(), &inputs.scene).unwrap()
    }

    /// The mass-weighted mean velocity once the impulse's substeps are over.
    fn velocity_after_the_impulse(setup: &SimulationSetup) -> Vec3 {
        let sim = &setup.simulation;
        let mut state = sim.state.clone();
        let mut work = Workspace::new(&sim.params);
        for _ in 0..3 {
            fast::step(&mut state, &sim.params, &mut work);
        }
        let p = &state.particles;
        let mass: f64 = p.mass.iter().map(|&m| m as f64).sum();
        let momentum =
            p.v.iter()
                .zip(&p.mass)
                .fold(glam::DVec3::ZERO, |s, (v, &m)| s + v.as_dvec3() * m as f64);
        (momentum / mass).as_vec3()
    }

    #[test]
    fn a_delta_v_impulse_gives_that_velocity_whatever_the_step() {
        let want = Vec3::new(0.0, 0.0, 0.5);
        let mut steps = Vec::new();
        for cells in [24, 48] {
            let setup = set_up(&spec("delta_v = [0, 0, 0.5]", cells));
            let v = velocity_after_the_impulse(&setup);
            assert!((v - want).length() < 1e-3 * want.length(), "{cells} cells: {v}");
            steps.push(setup.simulation.clock.substep_dt);
        }
        // The two grids run different steps; the velocity change is the same.
        assert!(steps[0] > 1.5 * steps[1], "{steps:?}");
        // A force gives force / mass · step · substeps: what it does depends on the grid (the
        // step, and the particles' masses, which shrink with the cells).
        let forced: Vec<f32> = [24, 48]
            .map(|cells| {
                velocity_after_the_impulse(&set_up(&spec("force = [0, 0, 1e-6]", cells))).z
            })
            .to_vec();
        assert!(forced[1] > 1.5 * forced[0], "{forced:?}");
    }

    #[test]
    fn an_impulse_that_shrinks_the_step_is_reported() {
        // Without the impulse the bound gives the step; a large velocity change shrinks it.
        let calm = set_up(&spec("delta_v = [0, 0, 0.001]", 24));
        assert_eq!(calm.impulse_step, None);
        let strong = set_up(&spec("delta_v = [0, 0, 50]", 24));
        let step = strong.impulse_step.expect("the step shrank");
        assert_eq!(step.boundary, 0);
        assert!(!step.force);
        assert!(step.with < step.without, "{step:?}");
        assert_eq!(step.gain, 50.0);
        assert_eq!(strong.simulation.clock.substep_dt, step.with);
    }

    #[test]
    fn filled_particles_are_balls_of_their_own_volume() {
        // A hollow shell, so the fill has an interior to fill.
        let n = 3000;
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let positions: Vec<Vec3> = (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                let r = (1.0 - y * y).sqrt();
                let t = golden * i as f32;
                0.3 * Vec3::new(r * t.cos(), y, r * t.sin())
            })
            .collect();
        let scene = GaussianScene {
            positions,
            normals: None,
            sh_degree: 0,
            sh: vec![0.5; 3 * n],
            opacity_logits: vec![4.0; n],
            log_scales: vec![Vec3::splat(-3.5); n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
        };
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("shell.ply"), crate::scene::ply::write(&scene)).unwrap();
        let text = "[job]\nname = \"a\"\n[scene]\npath = \"shell.ply\"\n[scene.fill]\nenabled = true\n\
                    grid_resolution = 24\n[material]\nmodel = \"elastic\"\n[simulation]\n\
                    grid_resolution = 48\n";
        let spec = crate::spec::parse(text, "job.toml").unwrap();
        let inputs =
            super::super::JobInputs::from_spec(&dir.path().join("job.toml"), spec).unwrap();
        let setup =
            build(&inputs.spec.scene, inputs.physics.as_ref().unwrap(), &inputs.scene).unwrap();
        let sim = &setup.simulation;
        let first = setup.gaussian_particles;
        let filled = sim.rest_covariances.len() - first;
        assert!(filled > 100, "{filled} particles filled");
        // Paper Sec. 3.7: r = (3 V⁰ / 4π)^(1/3), V⁰ the particle's own share of its grid cell.
        for (cov, &v) in
            sim.rest_covariances[first..].iter().zip(&sim.state.particles.volume0[first..])
        {
            let [xx, xy, xz, yy, yz, zz] = cov.0;
            assert_eq!((xy, xz, yz), (0.0, 0.0, 0.0));
            assert!(xx == yy && yy == zz);
            let ball = 4.0 / 3.0 * std::f32::consts::PI * xx.powf(1.5);
            assert!((ball - v).abs() <= 1e-4 * v, "ball {ball} vs V⁰ {v}");
        }
    }

    /// A ball placed at `center` and thrown: `[scene]` keys after `builtin`.
    fn thrown(keys: &str) -> SimulationSetup {
        set_up(&format!(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\ncount = 3000\nmargin = 0.35\n{keys}\
             [material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 32\ngravity = [0, 0, 0]\n"
        ))
    }

    #[test]
    fn particles_scaled_past_the_grid_are_counted() {
        assert_eq!(thrown("").moved_inside, 0);
        // A ball wider than the domain, centred: its outer shell is moved onto the edge.
        let past = thrown("scale = 2.4\n");
        let n = past.simulation.state.particles.len();
        assert!(past.moved_inside > 0 && past.moved_inside < n, "{} of {n}", past.moved_inside);
        assert!(moved_inside_note(3, 10).contains("move `scene.center`"));
    }

    /// The set-up error of `text`.
    fn set_up_error(text: &str) -> SetupError {
        let spec = crate::spec::parse(text, "job.toml").unwrap();
        let inputs =
            super::super::JobInputs::from_spec(std::path::Path::new("job.toml"), spec).unwrap();
        build(&inputs.spec.scene, inputs.physics.as_ref().unwrap(), &inputs.scene).unwrap_err()
    }

    #[test]
    fn a_selection_placed_past_the_domain_is_refused_with_where_it_fits() {
        let ball = |keys: &str| {
            format!(
                "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\ncount = 3000\n{keys}\
                 [material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 32\n"
            )
        };
        // Half the ball (0.6 across) past the domain's low x face.
        let e = set_up_error(&ball("margin = 0.35\ncenter = [0.05, 1.0, 1.0]\n"));
        assert!(matches!(e, SetupError::PlacedOutside { allowed: Some(_), .. }), "{e:?}");
        assert_eq!(e.exit(), Exit::InvalidSpec);
        let text = e.to_string();
        assert!(text.starts_with("`scene.center` = [0.05, 1.0, 1.0] puts part of"), "{text}");
        // The ball's radius is 0.3 and the low faces keep half a cell (1/32 m) free.
        assert!(text.contains("move `scene.center` into [0.33"), "{text}");
        // Just inside is fine.
        let setup = set_up(&ball("margin = 0.35\ncenter = [0.34, 1.0, 1.0]\n"));
        assert_eq!(setup.moved_inside, 0);
        // An object wider than the domain fits nowhere.
        let e = set_up_error(&ball("scale = 2.4\ncenter = [1.0, 1.0, 1.0]\n"));
        assert!(matches!(e, SetupError::PlacedOutside { allowed: None, .. }), "{e:?}");
        assert!(e.to_string().contains("raise `simulation.domain_size`"), "{e}");
    }

    /// A ball (radius 0.3 at the domain's centre) thrown and spun by `[scene]`, with a metal
    /// sphere at its bottom that moves with it and its upper half as a region of its own.
    const REGIONS: &str = "velocity = [1.0, 0.0, 0.5]\nangular_velocity = [0.0, 0.0, 2.0]\n\
        [material]\nmodel = \"elastic\"\n\
        [[material.region]]\ncenter = [1.0, 1.0, 0.8]\nradius = 0.12\nmodel = \"metal\"\n\
        [[material.region]]\ncenter = [1.0, 1.0, 1.2]\nhalf_size = [0.5, 0.5, 0.2]\n\
        velocity = [-1.0, 0.0, 2.0]\nangular_velocity = [3.0, 0.0, 0.0]\n";

    fn thrown_with_regions(regions: &str) -> SimulationSetup {
        set_up(&format!(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\ncount = 3000\nmargin = 0.35\n\
             {regions}[simulation]\ngrid_resolution = 32\ngravity = [0, 0, 0]\n"
        ))
    }

    #[test]
    fn a_region_starts_with_its_own_motion_and_the_rest_with_the_scenes() {
        let setup = thrown_with_regions(REGIONS);
        let p = &setup.simulation.state.particles;
        let (v_s, w_s) = (Vec3::new(1.0, 0.0, 0.5), Vec3::new(0.0, 0.0, 2.0));
        let (v_r, w_r) = (Vec3::new(-1.0, 0.0, 2.0), Vec3::new(3.0, 0.0, 0.0));
        let c_s = bounds_of(&p.x).center();
        // The region spins about the centre of mass of its own particles.
        let own: Vec<usize> = (0..p.len()).filter(|&i| p.material[i] == 2).collect();
        let mass: f32 = own.iter().map(|&i| p.mass[i]).sum();
        let c_r = own.iter().fold(Vec3::ZERO, |s, &i| s + p.x[i] * p.mass[i]) / mass;
        assert!(c_r.z > 1.05 && (c_r.x - 1.0).abs() < 0.02, "{c_r}");
        let counts = [0, 1, 2].map(|m| p.material.iter().filter(|&&k| k == m).count());
        assert!(counts.iter().all(|&n| n > 50), "{counts:?}");
        let cross = |w: Vec3| Mat3::from_cols(w.cross(Vec3::X), w.cross(Vec3::Y), w.cross(Vec3::Z));
        for i in 0..p.len() {
            let (want, c) = match p.material[i] {
                2 => (v_r + w_r.cross(p.x[i] - c_r), cross(w_r)),
                // Outside any region, and in the region without a motion of its own.
                _ => (v_s + w_s.cross(p.x[i] - c_s), cross(w_s)),
            };
            assert!((p.v[i] - want).length() < 1e-5, "particle {i}: {} vs {want}", p.v[i]);
            assert!(p.c[i].abs_diff_eq(c, 1e-6), "particle {i}: {}", p.c[i]);
        }
        // The region's momentum is its mass times `velocity`: c is its centre of mass.
        let momentum = own.iter().fold(Vec3::ZERO, |s, &i| s + p.v[i] * p.mass[i]);
        assert!((momentum / mass - v_r).length() < 1e-4, "{}", momentum / mass);
    }

    #[test]
    fn a_region_that_sets_one_part_of_its_motion_takes_the_other_from_the_scene() {
        let setup = thrown_with_regions(
            "velocity = [1.0, 0.0, 0.5]\nangular_velocity = [0.0, 0.0, 2.0]\n\
             [material]\nmodel = \"elastic\"\n\
             [[material.region]]\ncenter = [1.0, 1.0, 1.2]\nhalf_size = [0.5, 0.5, 0.2]\n\
             velocity = [0.0, 0.0, 0.0]\n",
        );
        let p = &setup.simulation.state.particles;
        let w = Vec3::new(0.0, 0.0, 2.0);
        let own: Vec<usize> = (0..p.len()).filter(|&i| p.material[i] == 1).collect();
        let mass: f32 = own.iter().map(|&i| p.mass[i]).sum();
        let c_r = own.iter().fold(Vec3::ZERO, |s, &i| s + p.x[i] * p.mass[i]) / mass;
        for &i in &own {
            assert!((p.v[i] - w.cross(p.x[i] - c_r)).length() < 1e-5, "particle {i}");
        }
    }

    #[test]
    fn the_cfl_bound_counts_the_fastest_region() {
        let at_rest = thrown_with_regions("[material]\nmodel = \"elastic\"\n");
        // Only the upper half spins, at 40 rad/s about its centre of mass; the rest is at rest.
        let spun = thrown_with_regions(
            "[material]\nmodel = \"elastic\"\n\
             [[material.region]]\ncenter = [1.0, 1.0, 1.2]\nhalf_size = [0.5, 0.5, 0.2]\n\
             angular_velocity = [0.0, 0.0, 40.0]\n",
        );
        assert_eq!(at_rest.simulation.cfl.max_speed, 0.0);
        let p = &spun.simulation.state.particles;
        let own: Vec<usize> = (0..p.len()).filter(|&i| p.material[i] == 1).collect();
        let mass: f32 = own.iter().map(|&i| p.mass[i]).sum();
        let c_r = own.iter().fold(Vec3::ZERO, |s, &i| s + p.x[i] * p.mass[i]) / mass;
        // |ω| · r_max, r the distance from the spin axis through c.
        let r_max = own.iter().map(|&i| (p.x[i] - c_r).truncate().length()).fold(0.0f32, f32::max);
        let max_speed = spun.simulation.cfl.max_speed;
        assert!((max_speed - 40.0 * r_max).abs() < 1e-3 * max_speed, "{max_speed} vs {r_max}");
        assert!(r_max > 0.25, "{r_max}");
        // The step makes room for it.
        let (calm, fast) = (at_rest.simulation.clock, spun.simulation.clock);
        assert!(fast.substep_dt < calm.substep_dt, "{fast:?} vs {calm:?}");
        assert!(fast.substep_dt as f64 <= spun.simulation.cfl.max_dt() * (1.0 + 1e-6));
    }

    #[test]
    fn the_selection_is_placed_where_the_spec_says() {
        let centre_of = |s: &SimulationSetup| bounds_of(&s.simulation.state.particles.x).center();
        let default = thrown("");
        assert!((centre_of(&default) - Vec3::ONE).length() < 1e-5, "{}", centre_of(&default));
        let placed = thrown("center = [0.7, 1.2, 0.8]\n");
        let want = Vec3::new(0.7, 1.2, 0.8);
        assert!((centre_of(&placed) - want).length() < 1e-5, "{}", centre_of(&placed));
        // The size is the margin fit's either way.
        let size = |s: &SimulationSetup| bounds_of(&s.simulation.state.particles.x).size();
        assert!((size(&placed) - size(&default)).length() < 1e-5);
    }

    #[test]
    fn a_thrown_spinning_ball_starts_with_its_velocity_field_and_keeps_it() {
        let (v0, w) = (Vec3::new(1.0, 0.0, 0.5), Vec3::new(0.0, 0.0, 4.0));
        let setup = thrown("velocity = [1.0, 0.0, 0.5]\nangular_velocity = [0.0, 0.0, 4.0]\n");
        let sim = &setup.simulation;
        let p = &sim.state.particles;
        let c = bounds_of(&p.x).center();
        for (x, v) in p.x.iter().zip(&p.v) {
            assert!((*v - (v0 + w.cross(*x - c))).length() < 1e-5);
        }
        assert!(p.c.iter().all(|m| (*m * Vec3::X - w.cross(Vec3::X)).length() < 1e-6));
        // The CFL bound knows the fastest particle.
        let fastest = p.v.iter().map(|v| v.length()).fold(0.0, f32::max);
        assert!(sim.cfl.max_speed >= fastest && fastest > 1.0, "{:?}", sim.cfl);
        // Free flight for a while: the centre of mass moves at v0 and the spin stays ω.
        let mut state = sim.state.clone();
        let mut work = Workspace::new(&sim.params);
        let steps = 40;
        for _ in 0..steps {
            fast::step(&mut state, &sim.params, &mut work);
        }
        assert_eq!(sim.params.dt, sim.clock.substep_dt);
        let t = steps as f32 * sim.params.dt;
        let p = &state.particles;
        let mass: f32 = p.mass.iter().sum();
        let com = p.x.iter().zip(&p.mass).fold(Vec3::ZERO, |s, (x, &m)| s + *x * m) / mass;
        // Particles are sorted as they step: the initial state pairs its own masses.
        let p0 = &sim.state.particles;
        let com0 = p0.x.iter().zip(&p0.mass).fold(Vec3::ZERO, |s, (x, &m)| s + *x * m) / mass;
        assert!((com - com0 - v0 * t).length() < 1e-3, "{} vs {}", com - com0, v0 * t);
        // ω from L = Σ m r × v over I = Σ m |r⊥|² about the spin axis.
        let (l, i) = p.x.iter().zip(&p.v).zip(&p.mass).fold((0.0, 0.0), |(l, i), ((x, v), &m)| {
            let r = *x - com;
            (l + m * r.cross(*v - v0).z, i + m * (r.x * r.x + r.y * r.y))
        });
        assert!((l / i - w.z).abs() < 0.05 * w.z, "spin {} rad/s", l / i);
    }
}
