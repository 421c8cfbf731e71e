//! The MPM solver on the GPU: [`GpuSimulation`], the CPU solver's substep
//! ([`crate::physics::solver::step_reference`]) as WGSL kernels behind the same
//! [`SimulationBackend`] seam.
//!
//! A substep is, in one command buffer with the rest of its frame:
//! 1. `keys_of_cells` (per particle): particle conditions, the clamp into the safe region, the
//!    key of the stencil base cell, and the box of base cells in use;
//! 2. a stable radix sort of (cell, particle) pairs ([`RadixSort`]), and each cell's range of
//!    the sorted list (`ranges_of_cells`);
//! 3. `transfer_of_particles` (in cell order): return mapping, stress and the P2G terms;
//! 4. `size_grid_pass`, then `update_nodes` dispatched indirectly over the nodes that box
//!    reaches: P2G as a gather over the 27 cells whose particles reach the node (nine runs of
//!    three consecutive cells), then the grid update with every grid condition;
//! 5. `gather_particles`: G2P, F, advection, clamping and the frame's checks;
//! 6. `advance_kinematics` (incremental mode only), and the substep counter.
//!
//! After a frame's substeps the particle arrays are put in cell order (`keys_of_positions`, the
//! sort, `gather_rows` over each array): a scene's particles come in any order, and the next
//! frame's passes read neighbours from neighbouring addresses.
//!
//! **Determinism.** WGSL has no float atomics; P2G here uses none: each node sums its
//! contributions itself in a fixed order (cell by cell, particles within a cell in index
//! order, the order the stable sort leaves them in). Nothing else depends on the order threads
//! run in (the only atomics are integer counters and a max), so the same state on the same
//! adapter gives the same bits. The particle arrays are reordered only at the ends of frames,
//! where checkpoints are taken, and a state already in cell order keeps it (the sort is
//! stable): a state read back after a frame and loaded again continues bit for bit.
//!
//! **Agreement with the CPU.** Same formulas, f32 throughout (the CPU takes the fixed-corotated
//! principal stress, the fluid's pressure, snow's hardening and the Herschel–Bulkley root in
//! f64), summation in another order, and WGSL's own `exp`/`log`/`pow` and division (a few ulp,
//! possibly fused multiply–adds). Where a result is a small difference of such values (log
//! strains near 1, J^(−γ) − 1), the kernels compute it from series that need no `log` or `pow`
//! near 1, so a hardware GPU's looser functions do not show in it. The two agree to round-off
//! per substep; `tests` bounds the drift, on lavapipe and with a hardware GPU's rounding.
//!
//! **Stencils.** The transfer pass measures a particle's offsets from the cell of its sorted
//! key, the cell the grid pass gathers it from, rather than computing the base again: a driver
//! may round x/dx differently in two kernels.
//!
//! A frame is one submission; only the checks' five counters come back at its end. The
//! state comes back for checkpoints and the deformed Gaussians ([`SimulationBackend`]).

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::context::{Gpu, GpuError, Readback, all_ok, grid_2d};
use super::sort::{RadixSort, SortScratch};
use super::stamps::{FrameStamps, MAX_STAMPS, Stamps};
use crate::backend::{BackendError, BackendInfo};
use crate::math::Covariance;
use crate::physics::boundary::{GridBoundary, ParticleBoundary, Surface};
use crate::physics::material::{Material, Model, PlasticState, drucker_prager_alpha};
use crate::physics::{
    DeformedGaussians, DeviceSeconds, FrameError, FrameOutput, FrameStats, IncrementalState,
    Kinematics, Particles, SimState, Simulation, SimulationBackend, Unstable,
};

const COMMON: &str = include_str!("../../shaders/mpm_common.wgsl");
const KEYS: &str = include_str!("../../shaders/mpm_keys.wgsl");
const RANGES: &str = include_str!("../../shaders/mpm_ranges.wgsl");
const TRANSFER: &str = include_str!("../../shaders/mpm_transfer.wgsl");
const BOX: &str = include_str!("../../shaders/mpm_box.wgsl");
const GRID: &str = include_str!("../../shaders/mpm_grid.wgsl");
const G2P: &str = include_str!("../../shaders/mpm_g2p.wgsl");
const KINEMATICS: &str = include_str!("../../shaders/mpm_kinematics.wgsl");
const CLOCK: &str = include_str!("../../shaders/mpm_clock.wgsl");
const DEFORM: &str = include_str!("../../shaders/mpm_deform.wgsl");
const ORDER: &str = include_str!("../../shaders/mpm_order.wgsl");

/// Threads a workgroup in every MPM kernel.
const WORKGROUP: u32 = 64;
/// The stats words (`STAT_*` in the shader) and the frame buffer's header (`FRAME_*`).
const STATS: usize = 5;
const FRAME_HEADER: usize = 2;
const NONE: u32 = u32::MAX;

/// The shader's `Params`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: [u32; 3],
    count: u32,
    origin: [f32; 3],
    dx: f32,
    gravity: [f32; 3],
    dt: f32,
    safe_lo: [f32; 3],
    inv_dx: f32,
    safe_hi: [f32; 3],
    damping: f32,
    rpic: f32,
    grid_boundaries: u32,
    particle_boundaries: u32,
    row_threads: u32,
}

/// Bytes a particle takes on the device: `pos`, `vel`, C, F, `aux` (the shader's arrays), P2G
/// terms (64), sort keys, values and scratch (16).
pub const PARTICLE_BYTES: u64 = 16 + 16 + 48 + 48 + 16 + 64 + 16;
/// The most bytes a particle (or a Gaussian) takes in any one array: every array the shaders
/// bind is split so, and one binding holds the binding limit over this many particles.
const ARRAY_BYTES: u64 = 16;
/// Bytes a grid node takes: velocity and mass (16), its cell's particle range (8).
pub const NODE_BYTES: u64 = 24;

/// The particle arrays as the shader's buffers hold them: C and F by columns, one array each.
#[derive(Default)]
struct GpuParticles {
    pos: Vec<[f32; 4]>,
    vel: Vec<[f32; 4]>,
    c: [Vec<[f32; 4]>; 3],
    f: [Vec<[f32; 4]>; 3],
    aux: Vec<[u32; 4]>,
}

/// The shader's `Material`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuMaterial {
    model: u32,
    mu: f32,
    lambda: f32,
    density: f32,
    p: [f32; 4],
}

/// The shader's `Boundary`: a grid or particle condition, its fields by kind.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuBoundary {
    kind: u32,
    surface: u32,
    count: u32,
    friction: f32,
    a: [f32; 4],
    b: [f32; 4],
    c: [f32; 4],
    d: [f32; 4],
}

/// The incremental kinematics in the shader's four arrays (`k0`..`k3`): R's columns with the
/// covariance's xx, xy, xz, then its yy, yz, zz.
type GpuKin = [Vec<[f32; 4]>; 4];

/// Storage buffers the solver's widest kernel binds (`mpm_deform`).
const STORAGE_BUFFERS: u32 = 17;

/// What to do when the solver's buffer `what` exceeds the adapter's binding `limit`: the grid's
/// arrays grow with the resolution, every other with the particles (or Gaussians), 16 bytes
/// each at most.
fn too_large(what: &str, limit: u64) -> String {
    if what == "mpm grid" || what == "mpm cell ranges" {
        let nodes = limit / ARRAY_BYTES;
        format!(
            "this adapter's bindings hold at most {nodes} grid nodes (about {}³): lower \
             simulation.grid_resolution, or use the CPU backend",
            (nodes as f64).cbrt() as u64
        )
    } else {
        format!(
            "this adapter's bindings hold at most {} particles ({ARRAY_BYTES} bytes each in the \
             widest array): simulate fewer (fewer Gaussians or a sparser interior fill), or use \
             the CPU backend",
            limit / ARRAY_BYTES
        )
    }
}

/// The deform kernel's `DeformParams`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DeformParams {
    count: u32,
    gaussians: u32,
    incremental: u32,
    row_threads: u32,
}

/// A deformed Gaussian on its way to the host: position, covariance (xx, xy, xz | yy, yz, zz)
/// and harmonics rotation (three columns), in six arrays of three f32 each.
const DEFORMED_ARRAYS: usize = 6;
const DEFORMED_BYTES: u64 = 12;

/// Matrices as the shader's three arrays of columns.
fn columns_to_gpu(m: &[Mat3]) -> [Vec<[f32; 4]>; 3] {
    [0, 1, 2].map(|k| m.iter().map(|m| vec4(m.col(k), 0.0)).collect())
}

fn xyz(v: &[f32; 4]) -> Vec3 {
    Vec3::new(v[0], v[1], v[2])
}

fn columns_from_gpu(c: &[Vec<[f32; 4]>; 3]) -> Vec<Mat3> {
    let [x, y, z] = c;
    x.iter().zip(y).zip(z).map(|((x, y), z)| Mat3::from_cols(xyz(x), xyz(y), xyz(z))).collect()
}

fn vec4(v: Vec3, w: f32) -> [f32; 4] {
    v.extend(w).to_array()
}

fn material_to_gpu(m: &Material) -> GpuMaterial {
    let (model, p) = match m.model {
        Model::FixedCorotated => (0, [0.0; 4]),
        Model::NeoHookean => (1, [0.0; 4]),
        Model::VonMises { yield_stress, hardening } => (2, [yield_stress, hardening, 0.0, 0.0]),
        Model::DruckerPrager { friction_angle_deg, cohesion } => {
            (3, [drucker_prager_alpha(friction_angle_deg), cohesion, 0.0, 0.0])
        }
        Model::HerschelBulkley { yield_stress, viscosity, flow_index } => {
            (4, [yield_stress, viscosity, flow_index, 0.0])
        }
        Model::Snow { critical_compression, critical_stretch, hardening } => {
            (5, [critical_compression, critical_stretch, hardening, 0.0])
        }
        Model::Plasticine { yield_stress, softening } => (6, [yield_stress, softening, 0.0, 0.0]),
        Model::Fluid { bulk_modulus, gamma } => (7, [bulk_modulus, gamma, 0.0, 0.0]),
    };
    GpuMaterial { model, mu: m.mu, lambda: m.lambda, density: m.density, p }
}

/// The shader's model code of every material, when they share one.
fn one_model(materials: &[Material]) -> Option<u32> {
    let mut models = materials.iter().map(|m| material_to_gpu(m).model);
    let first = models.next()?;
    models.all(|m| m == first).then_some(first)
}

fn surface_to_gpu(s: Surface) -> (u32, f32) {
    match s {
        Surface::Sticky => (0, 0.0),
        Surface::Slip => (1, 0.0),
        Surface::Separate => (2, 0.0),
        Surface::Friction(mu) => (3, mu),
    }
}

fn grid_boundary_to_gpu(b: &GridBoundary) -> GpuBoundary {
    let window = finite_window;
    match *b {
        GridBoundary::Walls { thickness, surface } => {
            let (surface, friction) = surface_to_gpu(surface);
            let count = thickness.min(u32::MAX as usize) as u32;
            GpuBoundary { kind: 0, surface, count, friction, ..Default::default() }
        }
        GridBoundary::HalfSpace { point, normal, surface, velocity, start_time, end_time } => {
            let (surface, friction) = surface_to_gpu(surface);
            GpuBoundary {
                kind: 1,
                surface,
                friction,
                a: vec4(point, 0.0),
                b: vec4(normal, 0.0),
                c: vec4(velocity, 0.0),
                d: window(start_time, end_time),
                ..Default::default()
            }
        }
        GridBoundary::Sphere { center, radius, surface, velocity, start_time, end_time } => {
            let (surface, friction) = surface_to_gpu(surface);
            GpuBoundary {
                kind: 2,
                surface,
                friction,
                a: vec4(center, radius),
                c: vec4(velocity, 0.0),
                d: window(start_time, end_time),
                ..Default::default()
            }
        }
        GridBoundary::Cuboid { center, half_size, velocity, start_time, end_time } => GpuBoundary {
            kind: 3,
            a: vec4(center, 0.0),
            b: vec4(half_size, 0.0),
            c: vec4(velocity, 0.0),
            d: window(start_time, end_time),
            ..Default::default()
        },
        GridBoundary::SequentialRelease {
            normal,
            start_position,
            end_position,
            layers,
            start_time,
            end_time,
        } => release_to_gpu(normal, (start_position, end_position), layers, (start_time, end_time)),
    }
}

fn particle_boundary_to_gpu(b: &ParticleBoundary) -> GpuBoundary {
    let window = finite_window;
    match *b {
        ParticleBoundary::Impulse { center, half_size, force, start_time, substeps } => {
            GpuBoundary {
                kind: 0,
                count: substeps,
                a: vec4(center, 0.0),
                b: vec4(half_size, 0.0),
                c: vec4(force, 0.0),
                d: window(start_time, 0.0),
                ..Default::default()
            }
        }
        ParticleBoundary::Kick { center, half_size, acceleration, start_time, substeps } => {
            GpuBoundary {
                kind: 1,
                count: substeps,
                a: vec4(center, 0.0),
                b: vec4(half_size, 0.0),
                c: vec4(acceleration, 0.0),
                d: window(start_time, 0.0),
                ..Default::default()
            }
        }
        ParticleBoundary::EnforceTranslation {
            center,
            half_size,
            velocity,
            start_time,
            end_time,
        } => GpuBoundary {
            kind: 2,
            a: vec4(center, 0.0),
            b: vec4(half_size, 0.0),
            c: vec4(velocity, 0.0),
            d: window(start_time, end_time),
            ..Default::default()
        },
        ParticleBoundary::EnforceRotation {
            point,
            axis,
            radius,
            half_height,
            angular_speed,
            translation_speed,
            start_time,
            end_time,
        } => GpuBoundary {
            kind: 3,
            a: vec4(point, 0.0),
            b: vec4(axis, 0.0),
            c: [radius, half_height, angular_speed, translation_speed],
            d: window(start_time, end_time),
            ..Default::default()
        },
        ParticleBoundary::SequentialRelease {
            normal,
            start_position,
            end_position,
            layers,
            start_time,
            end_time,
        } => release_to_gpu(normal, (start_position, end_position), layers, (start_time, end_time)),
    }
}

/// A sequential release, grid or particle half (the same fields, kind 4 in both lists).
fn release_to_gpu(normal: Vec3, span: (f32, f32), layers: u32, window: (f32, f32)) -> GpuBoundary {
    GpuBoundary {
        kind: 4,
        count: layers,
        a: [span.0, span.1, 0.0, 0.0],
        b: vec4(normal, 0.0),
        d: finite_window(window.0, window.1),
        ..Default::default()
    }
}

/// An active window with infinite ends made the largest finite floats: WGSL compilers may
/// assume no value is infinite.
fn finite_window(start: f32, end: f32) -> [f32; 4] {
    [start.clamp(-f32::MAX, f32::MAX), end.clamp(-f32::MAX, f32::MAX), 0.0, 0.0]
}

fn particles_to_gpu(p: &Particles) -> GpuParticles {
    let n = p.len();
    GpuParticles {
        pos: (0..n).map(|i| vec4(p.x[i], p.mass[i])).collect(),
        vel: (0..n).map(|i| vec4(p.v[i], p.volume0[i])).collect(),
        c: columns_to_gpu(&p.c),
        f: columns_to_gpu(&p.f),
        aux: (0..n)
            .map(|i| {
                let s = p.plastic[i];
                [s.yield_stress.to_bits(), s.log_jp.to_bits(), p.material[i], p.id[i]]
            })
            .collect(),
    }
}

fn particles_from_gpu(g: &GpuParticles) -> Particles {
    Particles {
        x: g.pos.iter().map(xyz).collect(),
        v: g.vel.iter().map(xyz).collect(),
        c: columns_from_gpu(&g.c),
        f: columns_from_gpu(&g.f),
        plastic: g
            .aux
            .iter()
            .map(|a| PlasticState {
                yield_stress: f32::from_bits(a[0]),
                log_jp: f32::from_bits(a[1]),
            })
            .collect(),
        volume0: g.vel.iter().map(|v| v[3]).collect(),
        mass: g.pos.iter().map(|v| v[3]).collect(),
        material: g.aux.iter().map(|a| a[2]).collect(),
        id: g.aux.iter().map(|a| a[3]).collect(),
    }
}

fn kin_to_gpu(inc: &IncrementalState) -> GpuKin {
    let [r0, r1, r2] = columns_to_gpu(&inc.rotations);
    let a = &inc.covariances;
    let with = |r: Vec<[f32; 4]>, k: usize| -> Vec<[f32; 4]> {
        r.iter().zip(a).map(|(r, a)| [r[0], r[1], r[2], a.0[k]]).collect()
    };
    let last = a.iter().map(|a| [a.0[3], a.0[4], a.0[5], 0.0]).collect();
    [with(r0, 0), with(r1, 1), with(r2, 2), last]
}

fn kin_from_gpu(k: &GpuKin, len: usize) -> IncrementalState {
    let [k0, k1, k2, k3] = k.each_ref().map(|k| &k[..len.min(k.len())]);
    IncrementalState {
        covariances: (0..k0.len())
            .map(|i| Covariance::new(k0[i][3], k1[i][3], k2[i][3], k3[i][0], k3[i][1], k3[i][2]))
            .collect(),
        rotations: (0..k0.len())
            .map(|i| Mat3::from_cols(xyz(&k0[i]), xyz(&k1[i]), xyz(&k2[i])))
            .collect(),
    }
}

/// The kernels, compiled once.
struct Kernels {
    keys: wgpu::ComputePipeline,
    ranges: wgpu::ComputePipeline,
    transfer: wgpu::ComputePipeline,
    node_box: wgpu::ComputePipeline,
    grid: wgpu::ComputePipeline,
    g2p: wgpu::ComputePipeline,
    kinematics: wgpu::ComputePipeline,
    clock: wgpu::ComputePipeline,
    deform: wgpu::ComputePipeline,
    order_keys: wgpu::ComputePipeline,
    gather: wgpu::ComputePipeline,
    sort: RadixSort,
}

impl Kernels {
    /// The kernels, each the shared functions and its own source, through `edit` (which tests
    /// use to give them a hardware GPU's rounding). With `only_model` (the shader's model code
    /// of every material), the transfer kernel is compiled for that model alone.
    fn new(gpu: &Gpu, edit: &dyn Fn(&str) -> String, only_model: Option<u32>) -> Self {
        let source = |source: &str| edit(&format!("{COMMON}\n{source}"));
        let k = |label: &str, text: &str, entry: &str| gpu.pipeline(label, &source(text), entry);
        let model = only_model.map(|m| ("ONLY_MODEL", f64::from(m)));
        Self {
            keys: k("mpm keys", KEYS, "keys_of_cells"),
            ranges: k("mpm ranges", RANGES, "ranges_of_cells"),
            transfer: gpu.pipeline_with(
                "mpm transfer",
                &source(TRANSFER),
                "transfer_of_particles",
                model.as_slice(),
            ),
            node_box: k("mpm box", BOX, "size_grid_pass"),
            grid: k("mpm grid", GRID, "update_nodes"),
            g2p: k("mpm g2p", G2P, "gather_particles"),
            kinematics: k("mpm kinematics", KINEMATICS, "advance_kinematics"),
            clock: k("mpm clock", CLOCK, "next_substep"),
            deform: k("mpm deform", DEFORM, "deform_gaussians"),
            order_keys: k("mpm order keys", ORDER, "keys_of_positions"),
            gather: k("mpm gather", ORDER, "gather_rows"),
            sort: RadixSort::new(gpu),
        }
    }
}

/// The particle arrays on the device, 16 bytes a particle each.
struct ParticleBuffers {
    pos: wgpu::Buffer,
    vel: wgpu::Buffer,
    c: [wgpu::Buffer; 3],
    f: [wgpu::Buffer; 3],
    aux: wgpu::Buffer,
}

impl ParticleBuffers {
    /// Every array: `pos`, `vel`, C's columns, F's columns, `aux`.
    fn all(&self) -> [&wgpu::Buffer; 9] {
        let ([c0, c1, c2], [f0, f1, f2]) = (&self.c, &self.f);
        [&self.pos, &self.vel, c0, c1, c2, f0, f1, f2, &self.aux]
    }
}

/// The device buffers of one simulation and the bind groups over them.
struct Buffers {
    count: u32,
    particles: ParticleBuffers,
    kin: [wgpu::Buffer; 4],
    /// Rest covariances by Gaussian id (xx, xy, xz | yy, yz, zz), and the deformed Gaussians
    /// by id as the host reads them ([`DEFORMED_ARRAYS`]).
    rest: [wgpu::Buffer; 2],
    deformed: [wgpu::Buffer; DEFORMED_ARRAYS],
    /// Gaussians with a rest covariance (ids `0..gaussians`).
    gaussians: u32,
    keys: wgpu::Buffer,
    values: wgpu::Buffer,
    pair_count: wgpu::Buffer,
    cells: wgpu::Buffer,
    /// The box of base cells in use this substep (`reach` in the shaders), cleared before each,
    /// and the grid pass's indirect dispatch over the nodes it reaches.
    reach: wgpu::Buffer,
    grid_dispatch: wgpu::Buffer,
    frame: wgpu::Buffer,
    stats: wgpu::Buffer,
    scratch: SortScratch,
    /// The P2G records; the first also holds an array being reordered between frames.
    transfer: [wgpu::Buffer; 4],
    /// Workgroups (x, y) of the per-particle kernels (the grid pass sizes its own).
    particle_groups: (u32, u32),
    bind: Binds,
}

struct Binds {
    keys: wgpu::BindGroup,
    ranges: wgpu::BindGroup,
    node_box: wgpu::BindGroup,
    transfer: wgpu::BindGroup,
    grid: wgpu::BindGroup,
    g2p: wgpu::BindGroup,
    kinematics: wgpu::BindGroup,
    clock: wgpu::BindGroup,
    order_keys: wgpu::BindGroup,
    /// Each particle array gathered in cell order into the first transfer array (free between
    /// frames), in the order of [`ParticleBuffers::all`].
    gather: [wgpu::BindGroup; 9],
}

/// A simulation on a GPU: the state lives on the device between frames.
pub struct GpuSimulation {
    gpu: Gpu,
    kernels: Kernels,
    buffers: Buffers,
    /// Parameters, clock and rest covariances; its particle arrays are left empty (the state
    /// is on the device).
    sim: Simulation,
    incremental: bool,
    /// Bits of the sort key: ⌈log2 nodes⌉.
    key_bits: u32,
    time: f64,
    substep: u64,
    /// Three timestamps a frame (its start, its Gaussians computed, their copies done), in a
    /// set for each of the two frames in flight; `None` without timestamps.
    frame_stamps: Option<[FrameStamps; 2]>,
    /// What those timestamps add up to.
    device_seconds: std::sync::Mutex<DeviceSeconds>,
}

impl std::fmt::Debug for GpuSimulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuSimulation")
            .field("adapter", &self.gpu.report.describe())
            .field("particles", &self.buffers.count)
            .finish()
    }
}

impl GpuSimulation {
    /// Loads `sim` (at rest, or as set up) onto `gpu`. Fails when a buffer would exceed the
    /// adapter's limits or the grid has more nodes than a u32 counts.
    pub fn new(gpu: Gpu, sim: Simulation) -> Result<Self, GpuError> {
        Self::with_kernels_edited(gpu, sim, &str::to_owned, true)
    }

    /// [`GpuSimulation::new`] with each kernel's source through `edit` first, and the transfer
    /// kernel compiled for the job's one model when it has one and `specialise` holds.
    fn with_kernels_edited(
        gpu: Gpu,
        mut sim: Simulation,
        edit: &dyn Fn(&str) -> String,
        specialise: bool,
    ) -> Result<Self, GpuError> {
        let nodes = sim.params.grid.node_count() as u64;
        gpu.require_storage_buffers("the GPU solver", STORAGE_BUFFERS)?;
        if nodes >= u64::from(u32::MAX) / 2 {
            return Err(GpuError::over_limit(
                "grid nodes",
                nodes * 16,
                u64::from(u32::MAX) / 2 * 16,
                "lower simulation.grid_resolution, or use the CPU backend",
            ));
        }
        let only_model = one_model(&sim.params.materials).filter(|_| specialise);
        let kernels = Kernels::new(&gpu, edit, only_model);
        let incremental = sim.kinematics == Kinematics::Incremental;
        let kin = sim.incremental_state();
        let buffers = Buffers::new(&gpu, &kernels, &sim, &sim.state.particles, kin.as_ref())
            .map_err(|e| e.with_fix(too_large))?;
        let key_bits = 32 - (nodes.max(2) as u32 - 1).leading_zeros();
        let (time, substep) = (sim.state.time, sim.state.substep);
        // The state lives on the device from here on; a host copy would only double the memory.
        sim.state.particles = Particles::default();
        gpu.check()?;
        let frame_stamps = gpu.frame_stamps().zip(gpu.frame_stamps()).map(|(a, b)| [a, b]);
        let device_seconds = Default::default();
        Ok(Self {
            gpu,
            kernels,
            buffers,
            sim,
            incremental,
            key_bits,
            time,
            substep,
            frame_stamps,
            device_seconds,
        })
    }

    fn read_particles(&self) -> Result<(Particles, Option<IncrementalState>), GpuError> {
        let b = &self.buffers;
        let n = u64::from(b.count) * ARRAY_BYTES;
        let mut parts: Vec<(&wgpu::Buffer, u64)> =
            b.particles.all().into_iter().map(|b| (b, n)).collect();
        if self.incremental {
            parts.extend(b.kin.iter().map(|k| (k, k.size())));
        }
        let bytes = self.gpu.submit_and_read(self.gpu.encoder(), &parts)?;
        let vec4s = |k: usize| -> Vec<[f32; 4]> { bytemuck::pod_collect_to_vec(&bytes[k]) };
        let g = GpuParticles {
            pos: vec4s(0),
            vel: vec4s(1),
            c: [vec4s(2), vec4s(3), vec4s(4)],
            f: [vec4s(5), vec4s(6), vec4s(7)],
            aux: bytemuck::pod_collect_to_vec(&bytes[8]),
        };
        let kin = (bytes.len() > 9).then(|| {
            let kin = [vec4s(9), vec4s(10), vec4s(11), vec4s(12)];
            kin_from_gpu(&kin, self.sim.rest_covariances.len())
        });
        Ok((particles_from_gpu(&g), kin))
    }

    /// Queues frame `frame`'s substeps and then, for `gaussians > 0`, the deformed Gaussians of
    /// ids `0..gaussians`, with a copy of the frame's stats and those Gaussians for the host.
    fn submit_frame(&mut self, frame: u32, gaussians: usize) -> Result<PendingFrame, FrameError> {
        self.submit_frame_stamped(frame, gaussians, None)
    }

    /// [`GpuSimulation::submit_frame`], with timestamps between the stages of each substep
    /// (as many substeps as `stamps` has room for) when `stamps` is given; those stages then
    /// run in passes of their own, which computes the same bits.
    fn submit_frame_stamped(
        &mut self,
        frame: u32,
        gaussians: usize,
        stamps: Option<&Stamps>,
    ) -> Result<PendingFrame, FrameError> {
        let substeps = self.sim.clock.substeps_per_frame;
        let dt = self.sim.params.dt;
        let mut words = vec![0u32, substeps];
        let mut time = self.time;
        for _ in 0..substeps {
            words.push((time as f32).to_bits());
            time += dt as f64;
        }
        let b = &self.buffers;
        let queue = &self.gpu.queue;
        queue.write_buffer(&b.frame, 0, bytemuck::cast_slice(&words));
        queue.write_buffer(&b.stats, 0, bytemuck::cast_slice(&[0u32, 0, 0, NONE, NONE]));
        let mut encoder = self.gpu.encoder();
        // The frame's own timestamps, unless the stages are being timed: the two frames in
        // flight have consecutive numbers, so each has a set of its own.
        let frame_set = match (&self.frame_stamps, stamps) {
            (Some(sets), None) => {
                let k = (frame % 2) as usize;
                Some((k, &sets[k]))
            }
            _ => None,
        };
        if let Some((_, set)) = frame_set {
            set.start(&mut encoder);
        }
        let later = self.later_stages();
        let per = later.len() as u32 + 3;
        for substep in 0..substeps {
            // Stamps before the keys and after every stage, while the set has room.
            let stamped = stamps.filter(|s| (substep + 1) * per <= s.count());
            let mark = |encoder: &mut wgpu::CommandEncoder, k: u32| {
                if let Some(s) = stamped {
                    s.write(encoder, substep * per + k);
                }
            };
            mark(&mut encoder, 0);
            encoder.clear_buffer(&b.reach, 0, None);
            {
                let mut pass = encoder.begin_compute_pass(&Default::default());
                self.encode_substep(&mut pass, Stage::Keys);
            }
            mark(&mut encoder, 1);
            self.kernels
                .sort
                .encode(
                    &self.gpu,
                    &mut encoder,
                    &b.keys,
                    &b.values,
                    &b.pair_count,
                    self.key_bits,
                    &b.scratch,
                )
                .map_err(BackendError::from)?;
            mark(&mut encoder, 2);
            encoder.clear_buffer(&b.cells, 0, None);
            if stamped.is_some() {
                for (k, &stage) in later.iter().enumerate() {
                    let mut pass = encoder.begin_compute_pass(&Default::default());
                    self.encode_substep(&mut pass, stage);
                    drop(pass);
                    mark(&mut encoder, 3 + k as u32);
                }
            } else {
                let mut pass = encoder.begin_compute_pass(&Default::default());
                for &stage in &later {
                    self.encode_substep(&mut pass, stage);
                }
            }
        }
        self.encode_cell_order(&mut encoder).map_err(BackendError::from)?;
        let gaussians = if gaussians > 0 { self.encode_deform(&mut encoder, gaussians) } else { 0 };
        let mut parts = vec![(&b.stats, STATS as u64 * 4)];
        if gaussians > 0 {
            parts.extend(self.deformed_parts(gaussians));
        }
        if let Some(s) = stamps {
            s.resolve(&mut encoder);
            parts.push(s.part());
        }
        if let Some((_, set)) = frame_set {
            set.work_done(&mut encoder);
        }
        let readback = self.gpu.submit_with_readback_stamped(
            encoder,
            &parts,
            frame_set.map(|(_, set)| set.after_copies()),
        );
        let stamped = frame_set.map(|(k, _)| k);
        let first = self.substep;
        let pending = PendingFrame { frame, first, time, gaussians, readback, stamped };
        self.time = time;
        self.substep += u64::from(substeps);
        Ok(pending)
    }

    /// Waits for a submitted frame, checks it and copies its Gaussians (if it read any) into
    /// `out`.
    fn finish_frame(
        &self,
        pending: PendingFrame,
        out: Option<&mut DeformedGaussians>,
    ) -> Result<FrameStats, FrameError> {
        self.finish_frame_with(pending, out, None)
    }

    /// [`GpuSimulation::finish_frame`], copying the frame's timestamps (its last readback part)
    /// into `ticks` when asked.
    fn finish_frame_with(
        &self,
        pending: PendingFrame,
        out: Option<&mut DeformedGaussians>,
        ticks: Option<&mut Vec<u8>>,
    ) -> Result<FrameStats, FrameError> {
        let PendingFrame { frame, first, gaussians, readback, stamped, .. } = pending;
        let (s, frame_ticks) = readback
            .wait_with(&self.gpu, |parts| {
                if let Some(out) = out {
                    copy_deformed(&parts[1..], gaussians, out);
                }
                let mut parts = parts.to_vec();
                let frame_ticks = stamped.and_then(|_| parts.pop()).map(<[u8]>::to_vec);
                if let (Some(ticks), Some(last)) = (ticks, parts.last()) {
                    ticks.extend_from_slice(last);
                }
                (bytemuck::pod_collect_to_vec::<u8, u32>(parts[0]), frame_ticks)
            })
            .map_err(BackendError::from)?;
        if let (Some(k), Some(ticks), Some(sets)) = (stamped, frame_ticks, &self.frame_stamps) {
            let mut d = self.device_seconds.lock().unwrap_or_else(|p| p.into_inner());
            sets[k].add_times(&ticks, &mut d);
            d.frames += 1;
        }
        let substeps = self.sim.clock.substeps_per_frame;
        let max_speed = f32::from_bits(s[2]);
        let (non_finite, runaway) = (s[3], s[4]);
        if non_finite != NONE && non_finite <= runaway {
            let count = (s[1] as usize).max(1);
            let substep = first + u64::from(non_finite) + 1;
            return Err(Unstable::NonFinite { frame, substep, count }.into());
        }
        if runaway != NONE {
            let substep = first + u64::from(runaway) + 1;
            let dx = self.sim.params.grid.dx;
            let dt = self.sim.params.dt;
            return Err(Unstable::Runaway { frame, substep, speed: max_speed, dx, dt }.into());
        }
        Ok(FrameStats { substeps, clamped: s[0] as usize, max_speed })
    }

    /// Encodes the particle arrays' reordering by cell (the module's outline says why).
    fn encode_cell_order(&self, encoder: &mut wgpu::CommandEncoder) -> Result<(), GpuError> {
        let (k, b) = (&self.kernels, &self.buffers);
        if b.count == 0 {
            return Ok(());
        }
        let dispatch = |encoder: &mut wgpu::CommandEncoder, pipeline, bind| {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, bind, &[]);
            pass.dispatch_workgroups(b.particle_groups.0, b.particle_groups.1, 1);
        };
        dispatch(encoder, &k.order_keys, &b.bind.order_keys);
        k.sort.encode(
            &self.gpu,
            encoder,
            &b.keys,
            &b.values,
            &b.pair_count,
            self.key_bits,
            &b.scratch,
        )?;
        let bytes = u64::from(b.count) * ARRAY_BYTES;
        for (array, bind) in b.particles.all().into_iter().zip(&b.bind.gather) {
            dispatch(encoder, &k.gather, bind);
            encoder.copy_buffer_to_buffer(&b.transfer[0], 0, array, 0, bytes);
        }
        Ok(())
    }

    /// Reorders the particle arrays by cell now, as the end of a frame does.
    #[cfg(test)]
    fn put_in_cell_order(&mut self) {
        let mut encoder = self.gpu.encoder();
        self.encode_cell_order(&mut encoder).unwrap();
        self.gpu.submit(encoder).unwrap();
    }

    /// Encodes the deformed Gaussians of ids `0..count` (at most the Gaussians there are) into
    /// the `deformed` buffers; returns the count encoded.
    fn encode_deform(&self, encoder: &mut wgpu::CommandEncoder, count: usize) -> usize {
        let b = &self.buffers;
        let gaussians = count.min(b.gaussians as usize) as u32;
        let params = DeformParams {
            count: b.count,
            gaussians,
            incremental: u32::from(self.incremental),
            row_threads: b.particle_groups.0 * WORKGROUP,
        };
        let params = self.gpu.uniform("mpm deform params", bytemuck::bytes_of(&params));
        let p = &b.particles;
        let [f0, f1, f2] = &p.f;
        let mut buffers = vec![&params, &p.pos, f0, f1, f2, &p.aux];
        buffers.extend(b.rest.iter().chain(&b.kin).chain(&b.deformed));
        let bind = self.gpu.bind(&self.kernels.deform, &buffers);
        let mut pass = encoder.begin_compute_pass(&Default::default());
        pass.set_pipeline(&self.kernels.deform);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(b.particle_groups.0, b.particle_groups.1, 1);
        gaussians as usize
    }

    /// The `deformed` buffers' first `count` Gaussians, as readback parts.
    fn deformed_parts(&self, count: usize) -> Vec<(&wgpu::Buffer, u64)> {
        self.buffers.deformed.iter().map(|b| (b, DEFORMED_BYTES * count as u64)).collect()
    }

    /// The stages of a substep after the sort, in order.
    fn later_stages(&self) -> Vec<Stage> {
        let mut stages = vec![Stage::Ranges, Stage::Transfer, Stage::Grid, Stage::G2p];
        if self.incremental {
            stages.push(Stage::Kinematics);
        }
        stages.push(Stage::Clock);
        stages
    }

    /// Runs frame `frame` as [`SimulationBackend::advance_frame`] does (the same state after
    /// it), timing each stage of its first substeps on the device; `None` where the device
    /// has no timestamps.
    pub fn profile_frame(&mut self, frame: u32) -> Result<Option<KernelTimes>, FrameError> {
        let later = self.later_stages();
        let per = later.len() as u32 + 3;
        let substeps = self.sim.clock.substeps_per_frame.min(MAX_STAMPS / per);
        let Some(stamps) = self.gpu.stamps(substeps * per) else {
            return Ok(None);
        };
        let pending = self.submit_frame_stamped(frame, 0, Some(&stamps))?;
        let mut ticks = Vec::new();
        self.finish_frame_with(pending, None, Some(&mut ticks))?;
        let ticks = Stamps::ticks(&ticks);
        let mut names = vec!["keys", "sort"];
        names.extend(later.iter().map(|s| s.name()));
        let stages = names
            .iter()
            .enumerate()
            .map(|(k, &name)| {
                let k = k as u32;
                let secs = (0..substeps)
                    .map(|s| stamps.seconds(&ticks, s * per + k, s * per + k + 1))
                    .sum::<f64>();
                (name, secs)
            })
            .collect();
        Ok(Some(KernelTimes { substeps, stages }))
    }

    fn encode_substep(&self, pass: &mut wgpu::ComputePass, what: Stage) {
        let (k, b) = (&self.kernels, &self.buffers);
        let (pipeline, bind, groups) = match what {
            Stage::Keys => (&k.keys, &b.bind.keys, b.particle_groups),
            Stage::Ranges => (&k.ranges, &b.bind.ranges, b.particle_groups),
            Stage::Transfer => (&k.transfer, &b.bind.transfer, b.particle_groups),
            Stage::Grid => {
                // Sized on the device from the box the keys pass recorded.
                pass.set_pipeline(&k.node_box);
                pass.set_bind_group(0, &b.bind.node_box, &[]);
                pass.dispatch_workgroups(1, 1, 1);
                pass.set_pipeline(&k.grid);
                pass.set_bind_group(0, &b.bind.grid, &[]);
                pass.dispatch_workgroups_indirect(&b.grid_dispatch, 0);
                return;
            }
            Stage::G2p => (&k.g2p, &b.bind.g2p, b.particle_groups),
            Stage::Kinematics => (&k.kinematics, &b.bind.kinematics, b.particle_groups),
            Stage::Clock => (&k.clock, &b.bind.clock, (1, 1)),
        };
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(groups.0, groups.1, 1);
    }
}

/// A frame submitted to the device and not yet collected.
struct PendingFrame {
    frame: u32,
    /// The substep the frame starts at, and the time at its end.
    first: u64,
    time: f64,
    /// Deformed Gaussians read back with the stats (0: the stats only).
    gaussians: usize,
    readback: Readback,
    /// The set of `frame_stamps` whose timestamps came back last, if any.
    stamped: Option<usize>,
}

/// Copies the deformed Gaussians' positions, covariances and rotations (`parts`, as
/// [`GpuSimulation::deformed_parts`] lists them) into `out`.
fn copy_deformed(parts: &[&[u8]], count: usize, out: &mut DeformedGaussians) {
    out.resize(count);
    if count == 0 {
        return; // nothing was read back
    }
    let [x, a, b, r0, r1, r2] = [0, 1, 2, 3, 4, 5].map(|k| {
        let v: &[[f32; 3]] = bytemuck::cast_slice(parts[k]);
        v
    });
    bytemuck::cast_slice_mut::<Vec3, [f32; 3]>(&mut out.positions).copy_from_slice(x);
    // On the host's threads: for a million Gaussians this is tens of megabytes a frame, on the
    // thread that also hands the frame to the writers while the device computes the next.
    out.covariances.par_iter_mut().zip(a).zip(b).for_each(|((out, a), b)| {
        *out = Covariance::new(a[0], a[1], a[2], b[0], b[1], b[2]);
    });
    out.rotations.par_iter_mut().enumerate().for_each(|(i, out)| {
        *out = Mat3::from_cols(r0[i].into(), r1[i].into(), r2[i].into());
    });
}

/// Device seconds of each stage of a substep, summed over `substeps` substeps.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelTimes {
    pub substeps: u32,
    pub stages: Vec<(&'static str, f64)>,
}

#[derive(Debug, Clone, Copy)]
enum Stage {
    Keys,
    Ranges,
    Transfer,
    Grid,
    G2p,
    Kinematics,
    Clock,
}

impl Stage {
    fn name(self) -> &'static str {
        match self {
            Stage::Keys => "keys",
            Stage::Ranges => "ranges",
            Stage::Transfer => "transfer",
            Stage::Grid => "grid",
            Stage::G2p => "g2p",
            Stage::Kinematics => "kinematics",
            Stage::Clock => "clock",
        }
    }
}

impl Buffers {
    fn new(
        gpu: &Gpu,
        kernels: &Kernels,
        sim: &Simulation,
        particles: &Particles,
        kin: Option<&IncrementalState>,
    ) -> Result<Self, GpuError> {
        let params = &sim.params;
        let spec = &params.grid;
        let count = u32::try_from(particles.len()).map_err(|_| {
            GpuError::over_limit(
                "particles",
                particles.len() as u64 * PARTICLE_BYTES,
                u64::from(u32::MAX),
                "simulate fewer particles, or use the CPU backend",
            )
        })?;
        let nodes = spec.node_count() as u32;
        let max = gpu.limits().max_compute_workgroups_per_dimension;
        let particle_groups = grid_2d(count, WORKGROUP, max);
        // The grid pass's rows are at most as wide as the whole grid's would be.
        let node_groups = grid_2d(nodes, WORKGROUP, max);
        let (lo, hi) = spec.safe_bounds(0.0);
        let hi = hi - Vec3::splat(1e-4 * spec.dx);
        let n = spec.n.map(|n| n as u32);
        let base = Params {
            n,
            count,
            origin: spec.origin.to_array(),
            dx: spec.dx,
            gravity: params.gravity.to_array(),
            dt: params.dt,
            safe_lo: lo.to_array(),
            inv_dx: spec.inv_dx(),
            safe_hi: hi.to_array(),
            damping: params.grid_velocity_damping,
            rpic: params.rpic_damping,
            grid_boundaries: params.grid_boundaries.len() as u32,
            particle_boundaries: params.particle_boundaries.len() as u32,
            row_threads: particle_groups.0 * WORKGROUP,
        };
        let particle_params = gpu.uniform("mpm particle params", bytemuck::bytes_of(&base));
        let node_params = gpu.uniform(
            "mpm node params",
            bytemuck::bytes_of(&Params { row_threads: node_groups.0 * WORKGROUP, ..base }),
        );
        let materials: Vec<GpuMaterial> = params.materials.iter().map(material_to_gpu).collect();
        let grid_b: Vec<GpuBoundary> =
            params.grid_boundaries.iter().map(grid_boundary_to_gpu).collect();
        let particle_b: Vec<GpuBoundary> =
            params.particle_boundaries.iter().map(particle_boundary_to_gpu).collect();
        let nonempty =
            |v: Vec<GpuBoundary>| if v.is_empty() { vec![GpuBoundary::default()] } else { v };
        let materials = gpu.upload("mpm materials", bytemuck::cast_slice(&materials))?;
        let grid_b = gpu.upload("mpm grid conditions", bytemuck::cast_slice(&nonempty(grid_b)))?;
        let particle_b =
            gpu.upload("mpm particle conditions", bytemuck::cast_slice(&nonempty(particle_b)))?;
        let g = particles_to_gpu(particles);
        let array = |what: &str, data: &[u8], per: u64| {
            if data.is_empty() { gpu.storage(what, per) } else { gpu.upload(what, data) }
        };
        let columns = |what: &str, c: &[Vec<[f32; 4]>; 3]| {
            all_ok([0, 1, 2].map(|k| array(what, bytemuck::cast_slice(&c[k]), ARRAY_BYTES)))
        };
        let particles_buf = ParticleBuffers {
            pos: array("mpm positions", bytemuck::cast_slice(&g.pos), ARRAY_BYTES)?,
            vel: array("mpm velocities", bytemuck::cast_slice(&g.vel), ARRAY_BYTES)?,
            c: columns("mpm affine matrices", &g.c)?,
            f: columns("mpm deformation gradients", &g.f)?,
            aux: array("mpm plastic state", bytemuck::cast_slice(&g.aux), ARRAY_BYTES)?,
        };
        drop(g);
        let kin_data = kin.map(kin_to_gpu).unwrap_or_default();
        let kin_buf =
            all_ok([0, 1, 2, 3].map(|k| {
                array("mpm kinematics", bytemuck::cast_slice(&kin_data[k]), ARRAY_BYTES)
            }))?;
        let gaussians = sim.rest_covariances.len() as u32;
        let rest = all_ok([0, 3].map(|first| {
            let half: Vec<f32> = sim
                .rest_covariances
                .iter()
                .flat_map(|a| [a.0[first], a.0[first + 1], a.0[first + 2]])
                .collect();
            array("mpm rest covariances", bytemuck::cast_slice(&half), DEFORMED_BYTES)
        }))?;
        let deformed_bytes = u64::from(gaussians.max(1)) * DEFORMED_BYTES;
        let deformed = all_ok(
            [
                "deformed positions",
                "deformed covariances",
                "deformed covariances",
                "deformed rotations",
                "deformed rotations",
                "deformed rotations",
            ]
            .map(|what| gpu.storage(what, deformed_bytes)),
        )?;
        let pair_bytes = u64::from(count) * 4;
        let keys = gpu.storage("mpm cell keys", pair_bytes)?;
        let values = gpu.storage("mpm cell values", pair_bytes)?;
        let pair_count = gpu.upload("mpm pair count", bytemuck::bytes_of(&count))?;
        let transfer =
            all_ok([(); 4].map(|_| gpu.storage("mpm transfer", u64::from(count) * ARRAY_BYTES)))?;
        let cells = gpu.storage("mpm cell ranges", u64::from(nodes) * 8)?;
        let reach = gpu.storage("mpm cells reached", 6 * 4)?;
        let grid_dispatch = gpu.indirect_args("mpm grid dispatch");
        let node_box = gpu.storage("mpm nodes reached", 8 * 4)?;
        let grid = gpu.storage("mpm grid", u64::from(nodes) * 16)?;
        let frame_words = FRAME_HEADER + sim.clock.substeps_per_frame as usize;
        let frame = gpu.storage("mpm frame clock", frame_words as u64 * 4)?;
        let stats = gpu.storage("mpm frame stats", STATS as u64 * 4)?;
        let scratch = kernels.sort.scratch(gpu, count.max(1))?;
        let k = kernels;
        let ParticleBuffers { pos, vel, c, f, aux } = &particles_buf;
        let ([c0, c1, c2], [f0, f1, f2], [t0, t1, t2, t3]) = (c, f, &transfer);
        let [k0, k1, k2, k3] = &kin_buf;
        let pp = &particle_params;
        let bind = Binds {
            keys: gpu.bind(
                &k.keys,
                &[pp, &frame, &particle_b, pos, vel, c0, c1, c2, &keys, &values, &stats, &reach],
            ),
            ranges: gpu.bind(&k.ranges, &[pp, &keys, &cells]),
            node_box: gpu.bind(&k.node_box, &[&node_params, &reach, &grid_dispatch, &node_box]),
            transfer: gpu.bind(
                &k.transfer,
                &[
                    pp, &materials, &values, pos, vel, c0, c1, c2, f0, f1, f2, aux, t0, t1, t2, t3,
                    &keys,
                ],
            ),
            grid: gpu.bind(
                &k.grid,
                &[&node_params, &frame, &grid_b, &cells, t0, t1, t2, t3, &grid, &node_box],
            ),
            g2p: gpu.bind(&k.g2p, &[pp, &frame, &grid, pos, vel, c0, c1, c2, f0, f1, f2, &stats]),
            kinematics: gpu.bind(&k.kinematics, &[pp, c0, c1, c2, aux, k0, k1, k2, k3]),
            clock: gpu.bind(&k.clock, &[&frame]),
            order_keys: gpu.bind(&k.order_keys, &[pp, pos, &keys, &values]),
            gather: particles_buf.all().map(|array| gpu.bind(&k.gather, &[pp, &values, array, t0])),
        };
        Ok(Self {
            count,
            particles: particles_buf,
            kin: kin_buf,
            rest,
            deformed,
            gaussians,
            keys,
            values,
            pair_count,
            cells,
            reach,
            grid_dispatch,
            frame,
            stats,
            scratch,
            transfer,
            particle_groups,
            bind,
        })
    }
}

impl SimulationBackend for GpuSimulation {
    fn info(&self) -> BackendInfo {
        self.gpu.info()
    }

    fn load_state(
        &mut self,
        state: SimState,
        incremental: Option<IncrementalState>,
    ) -> Result<(), BackendError> {
        let kin = incremental.or_else(|| self.sim.incremental_state());
        self.buffers = Buffers::new(
            &self.gpu,
            &self.kernels,
            &self.sim,
            &state.particles,
            kin.as_ref().filter(|_| self.incremental),
        )?;
        self.time = state.time;
        self.substep = state.substep;
        self.gpu.check()?;
        Ok(())
    }

    fn advance_frame(&mut self, frame: u32) -> Result<FrameStats, FrameError> {
        let pending = self.submit_frame(frame, 0)?;
        self.finish_frame(pending, None)
    }

    fn run_frames(
        &mut self,
        frames: std::ops::Range<u32>,
        count: usize,
        each: &mut dyn FnMut(FrameOutput<'_>) -> bool,
    ) -> Result<u32, FrameError> {
        // Two frames queued at a time: while the host waits for one and hands it over, the
        // device computes the next.
        let mut queued = std::collections::VecDeque::with_capacity(2);
        let mut gaussians = DeformedGaussians::default();
        let (mut next, mut done, mut stopping) = (frames.start, 0, false);
        loop {
            while !stopping && queued.len() < 2 && next < frames.end {
                queued.push_back(self.submit_frame(next, count)?);
                next += 1;
            }
            let Some(pending) = queued.pop_front() else { break };
            let (frame, time) = (pending.frame, pending.time);
            let stats = self.finish_frame(pending, Some(&mut gaussians))?;
            done += 1;
            let go = each(FrameOutput { frame, time, stats, gaussians: &gaussians });
            stopping |= !go;
        }
        Ok(done)
    }

    fn checkpoint_state(&self) -> Result<(SimState, Option<IncrementalState>), BackendError> {
        let (particles, kin) = self.read_particles()?;
        Ok((SimState { particles, time: self.time, substep: self.substep }, kin))
    }

    fn deformed_gaussians(
        &self,
        count: usize,
        out: &mut DeformedGaussians,
    ) -> Result<(), BackendError> {
        let mut encoder = self.gpu.encoder();
        let count = self.encode_deform(&mut encoder, count);
        let readback = self.gpu.submit_with_readback(encoder, &self.deformed_parts(count));
        readback.wait_with(&self.gpu, |parts| copy_deformed(parts, count, out))?;
        Ok(())
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn substep(&self) -> u64 {
        self.substep
    }

    fn particle_count(&self) -> usize {
        self.buffers.count as usize
    }

    fn device_seconds(&self) -> Option<DeviceSeconds> {
        self.frame_stamps.as_ref()?;
        Some(*self.device_seconds.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

#[cfg(test)]
mod tests;
