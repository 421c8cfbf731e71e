//! The GPU solver against the CPU solver on lavapipe: every material, every boundary kind,
//! the incremental kinematics, determinism and resuming.
//!
//! Tolerance. The two backends evaluate the same formulas in f32 in different orders (and the
//! CPU some steps in f64), so each substep differs by round-off, ~1e-7 relative; an explicit
//! elastic solver carries such differences along without amplifying them much over the short
//! runs here (tens of substeps, a fraction of the material's wave-crossing time). The bounds
//! below (positions to 1e-5 dx, F to 1e-4, C to 5e-4 of its largest entry, velocities to 1e-4
//! of the largest speed, yield stresses to 1e-3 of 2μ) are 5–55× what lavapipe measures
//! (`cargo test --lib gpu::mpm -- --nocapture` prints each gap: ≤ 1.8e-6 dx, 1.7e-6, 2.4e-5
//! with PIC, 2.5e-6, 4.9e-5 of 2μ for plasticine), and 5–50× what it measures with the error
//! Vulkan allows a hardware GPU's exp, log, pow, sqrt and division, and its multiply-adds fused
//! (`with_hardware_rounding`: 1.8e-6 dx, 1.7e-6, 2.3e-5, 2.3e-6, 4.8e-5). They are far
//! below anything physical: a mistake in a kernel (a wrong weight, a missed condition, a
//! sign) shows at 1e-2 or more.

use glam::{Mat3, Vec3, Vec4};

use super::{
    BOX, CLOCK, COMMON, DEFORM, G2P, GRID, GpuSimulation, KEYS, KINEMATICS, ORDER, RANGES,
    STORAGE_BUFFERS, TRANSFER, one_model,
};
use crate::gpu::hardware_rounding::with_hardware_rounding;
use crate::gpu::{Lcg, run_test_kernel, test_gpu, test_gpu_with_binding_limit, test_kernel};
use crate::physics::boundary::{GridBoundary, ParticleBoundary, Surface};
use crate::physics::clock::{CflBound, Clock};
use crate::physics::material::{Material, Model, PlasticState};
use crate::physics::{
    CpuSimulation, DeformedGaussians, FrameError, FrameStats, GridSpec, Kinematics, Particles,
    SimParams, SimState, Simulation, SimulationBackend, Unstable,
};
use crate::scene::Covariance;

const N_GRID: usize = 20;
const SUBSTEPS: u32 = 10;

/// A ball of particles at 8 per cell, spinning, squeezed and falling towards the floor, so F
/// leaves the identity from the first substep and plastic models yield.
fn ball(
    model: Model,
    boundaries: Vec<GridBoundary>,
    particles: Vec<ParticleBoundary>,
) -> Simulation {
    let grid = GridSpec::cube(N_GRID, 1.0);
    let mat = Material::new(model, 2e4, 0.3, 1000.0);
    let dx = grid.dx;
    let h = 0.5 * dx;
    let centre = Vec3::new(0.5, 0.47, 0.33);
    let radius = 0.16;
    let mut p = Particles::default();
    let mut lcg = Lcg(0x9e37_79b9);
    let steps = (2.0 * radius / h) as i32;
    for i in 0..steps {
        for j in 0..steps {
            for k in 0..steps {
                let r = Vec3::new(i as f32, j as f32, k as f32) * h - Vec3::splat(radius);
                if r.length() > radius {
                    continue;
                }
                // A deterministic jitter so no two particles sit on a lattice.
                let jitter = lcg.unit() - 0.5;
                let x = centre + r + Vec3::splat(0.2 * h * jitter);
                let shear = Vec3::new(r.y, r.x, 0.0) * 15.0;
                let v = Vec3::new(0.0, 0.0, -1.5) + Vec3::new(0.3, 1.0, 2.0).cross(r) * 6.0 + shear
                    - 10.0 * r;
                p.push(x, v, h * h * h, 0, &mat);
            }
        }
    }
    let n = p.len();
    let params = SimParams {
        grid,
        dt: 2e-4,
        gravity: Vec3::new(0.0, 0.0, -9.8),
        grid_velocity_damping: 0.999,
        rpic_damping: 0.0,
        materials: vec![mat],
        grid_boundaries: boundaries,
        particle_boundaries: particles,
    };
    let dt = params.dt;
    Simulation {
        state: SimState { particles: p, time: 0.0, substep: 0 },
        clock: Clock {
            substep_dt: dt,
            substeps_per_frame: SUBSTEPS,
            frame_dt: SUBSTEPS as f64 * dt as f64,
        },
        cfl: CflBound { dx, wave_speed: 5.0, max_speed: 3.0, cfl: 0.4 },
        params,
        kinematics: Kinematics::TotalF,
        rest_covariances: (0..n)
            .map(|i| Covariance::isotropic(1e-3 * (1.0 + (i % 7) as f32)))
            .collect(),
    }
}

fn walls() -> Vec<GridBoundary> {
    vec![GridBoundary::Walls { thickness: 3, surface: Surface::Separate }]
}

fn by_id(p: &Particles) -> Vec<usize> {
    let mut order = vec![0; p.len()];
    for (i, &id) in p.id.iter().enumerate() {
        order[id as usize] = i;
    }
    order
}

fn max_abs_mat(m: &Mat3) -> f32 {
    m.to_cols_array().iter().fold(0.0f32, |a, x| a.max(x.abs()))
}

/// Largest differences (positions / dx, F, C / scale, velocities / max speed) between the two
/// states, particle by particle (matched by id).
#[derive(Debug, Default)]
struct Gap {
    x: f32,
    f: f32,
    c: f32,
    v: f32,
    plastic: f32,
}

fn gap(cpu: &SimState, gpu: &SimState, dx: f32, stress: f32) -> Gap {
    let (a, b) = (&cpu.particles, &gpu.particles);
    assert_eq!(a.len(), b.len());
    let (ia, ib) = (by_id(a), by_id(b));
    let vmax = a.v.iter().fold(1e-6f32, |m, v| m.max(v.length()));
    let cmax = a.c.iter().fold(1e-6f32, |m, c| m.max(max_abs_mat(c)));
    let mut g = Gap::default();
    for id in 0..a.len() {
        let (i, j) = (ia[id], ib[id]);
        g.x = g.x.max((a.x[i] - b.x[j]).abs().max_element() / dx);
        g.f = g.f.max(max_abs_mat(&(a.f[i] - b.f[j])));
        g.c = g.c.max(max_abs_mat(&(a.c[i] - b.c[j])) / cmax);
        g.v = g.v.max((a.v[i] - b.v[j]).abs().max_element() / vmax);
        let (pa, pb) = (a.plastic[i], b.plastic[j]);
        // Δγ's round-off reaches the yield stress times the hardening or softening modulus:
        // measure it against the material's stiffness.
        let scale = pa.yield_stress.abs().max(stress);
        g.plastic = g
            .plastic
            .max((pa.yield_stress - pb.yield_stress).abs() / scale)
            .max((pa.log_jp - pb.log_jp).abs());
    }
    g
}

fn run_both(sim: Simulation, frames: u32) -> (Gap, SimState, SimState) {
    run_both_with(sim, frames, &str::to_owned)
}

/// [`run_both`] with each GPU kernel's source through `edit` first.
fn run_both_with(
    sim: Simulation,
    frames: u32,
    edit: &dyn Fn(&str) -> String,
) -> (Gap, SimState, SimState) {
    let dx = sim.params.grid.dx;
    let stress = 2.0 * sim.params.materials[0].mu;
    let mut cpu = CpuSimulation::new(sim.clone());
    let mut gpu = GpuSimulation::with_kernels_edited(test_gpu(), sim, edit, true).unwrap();
    for frame in 1..=frames {
        let a = cpu.advance_frame(frame).unwrap();
        let b = gpu.advance_frame(frame).unwrap();
        assert_eq!(a.substeps, b.substeps);
        assert_eq!(a.clamped, b.clamped, "clamps in frame {frame}");
        let rel = (a.max_speed - b.max_speed).abs() / a.max_speed.max(1e-6);
        assert!(rel < 1e-3, "max speed {} vs {}", a.max_speed, b.max_speed);
    }
    assert_eq!(cpu.substep(), gpu.substep());
    assert_eq!(cpu.time(), gpu.time());
    let a = cpu.checkpoint_state().unwrap().0;
    let b = gpu.checkpoint_state().unwrap().0;
    (gap(&a, &b, dx, stress), a, b)
}

/// The bounds every GPU run is held to; see the module's notes.
const BOUNDS: Gap = Gap { x: 1e-5, f: 1e-4, c: 5e-4, v: 1e-4, plastic: 1e-3 };

/// The bounds of the run with a hardware GPU's rounding on lavapipe, 2–5× its gaps (positions:
/// 3 ulp, 1.2e-6 dx each in most of these scenes, where it measures 1.5): each of the kernels'
/// guards against that rounding but the fluid's (tested on its own), taken out, fails one.
const ROUNDED_BOUNDS: Gap = Gap { x: 4e-6, f: 8e-6, c: 5e-5, v: 4.5e-6, plastic: 1e-4 };

fn assert_close(what: &str, g: &Gap) {
    assert_within(what, g, &BOUNDS);
}

fn assert_within(what: &str, g: &Gap, bound: &Gap) {
    println!("{what}: {g:?}");
    assert!(g.x < bound.x, "{what}: positions differ by {} dx", g.x);
    assert!(g.f < bound.f, "{what}: F differs by {}", g.f);
    assert!(g.c < bound.c, "{what}: C differs by {} of its scale", g.c);
    assert!(g.v < bound.v, "{what}: velocities differ by {} of the largest", g.v);
    assert!(g.plastic < bound.plastic, "{what}: plastic state differs by {}", g.plastic);
}

/// The state moved: the test compares a simulation, not two copies of the initial state.
fn assert_deformed(what: &str, start: &Simulation, end: &SimState) {
    let fmax =
        end.particles.f.iter().fold(0.0f32, |m, f| m.max(max_abs_mat(&(*f - Mat3::IDENTITY))));
    assert!(fmax > 1e-3, "{what}: F stayed at the identity ({fmax})");
    let moved = start.state.particles.x.len();
    assert!(moved > 100, "{what}: {moved} particles");
}

/// Every material, each a ball against walls.
fn material_cases() -> Vec<(&'static str, Simulation)> {
    let models = [
        ("fixed corotated", Model::FixedCorotated),
        ("neo-Hookean", Model::NeoHookean),
        ("von Mises", Model::VonMises { yield_stress: 300.0, hardening: 0.5 }),
        ("Drucker-Prager", Model::DruckerPrager { friction_angle_deg: 30.0, cohesion: 0.0 }),
        (
            "Drucker-Prager cohesive",
            Model::DruckerPrager { friction_angle_deg: 25.0, cohesion: 0.01 },
        ),
        ("foam", Model::FOAM),
        ("paste", Model::PASTE),
        ("snow", Model::SNOW),
        ("plasticine", Model::Plasticine { yield_stress: 200.0, softening: 2e5 }),
        ("fluid", Model::WATER),
    ];
    models.into_iter().map(|(name, model)| (name, ball(model, walls(), vec![]))).collect()
}

/// Every kind of grid and particle boundary, each on a fixed-corotated ball within walls.
fn boundary_cases() -> Vec<(&'static str, Simulation)> {
    let c = Vec3::new(0.5, 0.47, 0.33);
    let grid: Vec<(&str, Vec<GridBoundary>)> = vec![
        ("sticky walls", vec![GridBoundary::Walls { thickness: 3, surface: Surface::Sticky }]),
        ("slip walls", vec![GridBoundary::Walls { thickness: 3, surface: Surface::Slip }]),
        (
            "friction walls",
            vec![GridBoundary::Walls { thickness: 3, surface: Surface::Friction(0.3) }],
        ),
        (
            "moving half space",
            vec![
                GridBoundary::half_space(
                    Vec3::new(0.0, 0.0, 0.22),
                    Vec3::new(0.0, 0.3, 1.0),
                    Surface::Friction(0.5),
                )
                .moving(Vec3::new(0.2, 0.0, 0.5)),
            ],
        ),
        (
            "sphere",
            vec![
                GridBoundary::sphere(c + Vec3::new(0.0, 0.0, -0.15), 0.08, Surface::Slip)
                    .during(0.0, 0.004),
            ],
        ),
        (
            "cuboid",
            vec![GridBoundary::cuboid(
                c + Vec3::new(0.1, 0.0, 0.0),
                Vec3::splat(0.06),
                Vec3::new(0.0, -1.0, 0.0),
            )],
        ),
        (
            "sequential release",
            vec![GridBoundary::sequential_release(Vec3::Z, 0.2, 0.4, 4, 0.0, 0.005)],
        ),
    ];
    let box_ = (c + Vec3::new(0.05, 0.0, 0.0), Vec3::new(0.08, 0.2, 0.2));
    let particles: Vec<(&str, ParticleBoundary)> = vec![
        ("impulse", ParticleBoundary::impulse(box_.0, box_.1, Vec3::new(0.0, 1e-3, 0.0), 0.0, 8)),
        ("kick", ParticleBoundary::kick(box_.0, box_.1, Vec3::new(300.0, 0.0, 0.0), 0.002, 5)),
        ("translation", ParticleBoundary::translation(box_.0, box_.1, Vec3::new(0.0, 0.5, 0.0))),
        ("rotation", ParticleBoundary::rotation(c, Vec3::new(0.0, 1.0, 1.0), 0.1, 0.05, 20.0, 0.3)),
        (
            "particle sequential release",
            ParticleBoundary::sequential_release(Vec3::Z, 0.2, 0.4, 4, 0.0, 0.005),
        ),
    ];
    let on_grid = grid.into_iter().map(|(name, b)| {
        let mut all = walls();
        all.extend(b);
        (name, ball(Model::FixedCorotated, all, vec![]))
    });
    let on_particles = particles
        .into_iter()
        .map(|(name, b)| (name, ball(Model::FixedCorotated, walls(), vec![b])));
    on_grid.chain(on_particles).collect()
}

/// RPIC damping, and PIC (−1).
fn rpic_cases() -> Vec<(&'static str, Simulation)> {
    [("rpic 0.5", 0.5), ("rpic -1", -1.0)]
        .into_iter()
        .map(|(name, r)| {
            let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
            sim.params.rpic_damping = r;
            (name, sim)
        })
        .collect()
}

/// Each case run three frames on both backends: it deformed, and the two agree.
fn assert_cases_agree(cases: Vec<(&str, Simulation)>) {
    for (name, sim) in cases {
        let (g, cpu, _) = run_both(sim.clone(), 3);
        assert_deformed(name, &sim, &cpu);
        assert_close(name, &g);
    }
}

#[test]
fn every_material_agrees_with_the_cpu() {
    assert_cases_agree(material_cases());
}

/// A ball of three models in turn (elastic, von Mises, snow), as a scene of several material
/// regions is: the transfer kernel that picks each particle's model is the one that runs.
fn ball_of_three_models() -> Simulation {
    let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
    let models = [
        Model::FixedCorotated,
        Model::VonMises { yield_stress: 300.0, hardening: 0.5 },
        Model::SNOW,
    ];
    sim.params.materials = models.map(|m| Material::new(m, 2e4, 0.3, 1000.0)).to_vec();
    let p = &mut sim.state.particles;
    for i in 0..p.len() {
        let k = i % models.len();
        p.material[i] = k as u32;
        p.plastic[i] = PlasticState::initial(&sim.params.materials[k]);
    }
    sim
}

#[test]
fn a_scene_of_several_models_agrees_with_the_cpu() {
    let sim = ball_of_three_models();
    assert_eq!(one_model(&sim.params.materials), None);
    assert_cases_agree(vec![("three models", sim)]);
}

/// The transfer kernel compiled for a job's one model leaves out the others' code, and nothing
/// of what it computes: every material's run is the general kernel's, bit for bit.
#[test]
fn the_kernel_compiled_for_one_model_computes_the_general_kernels_bits() {
    for (name, sim) in material_cases() {
        assert!(one_model(&sim.params.materials).is_some(), "{name}");
        let run = |specialise: bool| {
            let edit = &str::to_owned;
            let mut g =
                GpuSimulation::with_kernels_edited(test_gpu(), sim.clone(), edit, specialise)
                    .unwrap();
            for frame in 1..=2 {
                g.advance_frame(frame).unwrap();
            }
            bits(&g.checkpoint_state().unwrap().0)
        };
        assert!(run(true) == run(false), "{name}: the compiled-for-one-model run differs");
    }
}

/// A ball pushed through the floor, so that over a quarter of its particles are clamped to the
/// safe region's low edge, on a grid whose origin (−0.7) puts x/dx there a rounding below 0.5: base
/// −1 before the stencil keeps it at 0. Both backends measure those particles' weights from the
/// kept base; weights from base −1 at base 0 would move their mass a node up.
#[test]
fn particles_clamped_to_the_floor_agree_with_the_cpu() {
    let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
    let origin = Vec3::splat(-0.7);
    sim.params.grid.origin = origin;
    for x in &mut sim.state.particles.x {
        *x += origin - Vec3::new(0.0, 0.0, 0.3);
    }
    let grid = &sim.params.grid;
    let lo = grid.safe_bounds(0.0).0;
    assert!((lo.z - origin.z) / grid.dx < 0.5, "the edge does not round below 0.5 here");
    let below = sim.state.particles.x.iter().filter(|x| x.z < lo.z).count();
    assert!(below * 4 > sim.state.particles.len(), "{below} particles below the edge");
    // The first substep clamps them onto the edge; the walls push them back up later.
    let (g, _, _) = run_both(sim.clone(), 3);
    assert_close("clamped to the floor", &g);
}

#[test]
fn plastic_models_yield_in_the_comparison() {
    // The parity above would hold trivially if nothing yielded: check that it did.
    for model in [
        Model::VonMises { yield_stress: 300.0, hardening: 0.5 },
        Model::SNOW,
        Model::Plasticine { yield_stress: 200.0, softening: 2e5 },
    ] {
        let sim = ball(model, walls(), vec![]);
        let (_, cpu, gpu) = run_both(sim.clone(), 3);
        for s in [&cpu, &gpu] {
            let changed = s
                .particles
                .plastic
                .iter()
                .zip(&sim.state.particles.plastic)
                .filter(|(a, b)| a != b)
                .count();
            assert!(changed > 10, "{model:?}: {changed} particles yielded");
        }
    }
}

#[test]
fn every_boundary_kind_agrees_with_the_cpu() {
    assert_cases_agree(boundary_cases());
}

#[test]
fn rpic_damping_and_pic_agree_with_the_cpu() {
    for (name, sim) in rpic_cases() {
        let (g, _, _) = run_both(sim, 3);
        assert_close(name, &g);
    }
}

/// lavapipe's log, pow, sqrt and divisions are about as exact as the CPU's, so a formula that
/// loses its digits to cancellation, or compounds a rounding that always goes one way, still
/// matches the CPU there, and fails only on a GPU. Here every case above runs again with
/// the rounding of `with_hardware_rounding`, and agrees with the CPU as closely. Such formulas
/// it found, each fixed since:
/// - `pow(J, −γ) − 1` for the fluid's pressure: at J near 1 the error Vulkan allows pow is 1e-3
///   of the pressure (positions 1.8e-5 dx off); it is e^(−γ ln J) − 1 from series now.
/// - x/dx as a division, for every particle's stencil (von Mises 1.1e-5 dx off with the other
///   fixes but this one); it is x·(1/dx) on both backends now, which rounds exactly.
/// - The SVD's U and V from rotations and divisions rounded up every time: F_E = U Σ Vᵀ grew
///   with them at every plastic return (von Mises' F 7.6e-5 off, its positions 1.3e-5 dx); each
///   column is brought back to unit length now, on both backends (`unit_again`).
/// - The plastic returns' e^ε and ln σ, and the grid's momentum / mass; see `exp_reduced`,
///   `ln_reduced` and `divided` in the kernels.
///
/// On lavapipe the run is held to [`ROUNDED_BOUNDS`]. Taken out one at a time, each fix fails
/// them (at the first bound it exceeds): `divided`, the driver's exp for e^ε and its log for
/// ln σ with 4.8e-6 dx (4 ulp), a stencil that divides by dx with 5.3e-6 of the speed, V's
/// `unit_again` with 1.2e-5 dx, and U's with 1.0e-5 in von Mises' F. The fluid's pow moves its
/// positions by 2.4e-6 dx only, within them, over these three frames; the pressure itself is
/// held to 1e-5 of its scale below (`logs_and_exponentials_…`), which pow fails by 0.7. On
/// another adapter the rounding comes on top of its own, so it is held to [`BOUNDS`] only.
#[test]
fn every_case_agrees_with_the_cpu_with_a_hardware_gpus_rounding() {
    let common = with_hardware_rounding(COMMON);
    let (calls, divisions, fused) = (common.calls, common.divisions, common.contractions);
    assert!(calls >= 8, "only {calls} calls given a hardware GPU's rounding");
    assert!(divisions >= 15 && fused >= 50, "only {divisions} divisions and {fused} fused");
    let edit = |s: &str| with_hardware_rounding(s).source;
    let bound = if test_gpu().report.name.contains("llvmpipe") { &ROUNDED_BOUNDS } else { &BOUNDS };
    let several = ("three models", ball_of_three_models());
    let cases = material_cases().into_iter().chain([several]);
    for (i, (name, sim)) in cases.chain(boundary_cases()).chain(rpic_cases()).enumerate() {
        let (g, _, rounded) = run_both_with(sim.clone(), 3, &edit);
        if i == 0 {
            // The rewritten kernels compute something else: this is not the run above again.
            let (_, _, exact) = run_both(sim, 3);
            assert_ne!(bits(&exact), bits(&rounded), "{name}: the rounding changed nothing");
        }
        assert_within(&format!("{name}, rounded as a GPU may"), &g, bound);
    }
}

#[test]
fn incremental_kinematics_agree_with_the_cpu() {
    let exact: &dyn Fn(&str) -> String = &str::to_owned;
    let rounded: &dyn Fn(&str) -> String = &|s| with_hardware_rounding(s).source;
    for (what, edit) in [("incremental", exact), ("incremental, rounded as a GPU may", rounded)] {
        let mut sim = ball(Model::NeoHookean, walls(), vec![]);
        sim.kinematics = Kinematics::Incremental;
        let mut cpu = CpuSimulation::new(sim.clone());
        let mut gpu =
            GpuSimulation::with_kernels_edited(test_gpu(), sim.clone(), edit, true).unwrap();
        for frame in 1..=3 {
            cpu.advance_frame(frame).unwrap();
            gpu.advance_frame(frame).unwrap();
        }
        let count = sim.rest_covariances.len();
        let (mut a, mut b) = Default::default();
        cpu.deformed_gaussians(count, &mut a).unwrap();
        gpu.deformed_gaussians(count, &mut b).unwrap();
        let (cov, rot, moved) = deformed_gap(&a, &b);
        println!("{what}: covariance {cov}, rotation {rot}, turned {moved}");
        assert!(moved > 1e-3, "{what}: the Gaussians did not turn ({moved})");
        assert!(
            cov < 1e-3 && rot < 1e-3,
            "{what}: covariances differ by {cov}, rotations by {rot}"
        );
    }
}

fn bits(s: &SimState) -> Vec<u32> {
    let p = &s.particles;
    let mut out = Vec::new();
    for i in 0..p.len() {
        out.extend(p.x[i].to_array().map(f32::to_bits));
        out.extend(p.v[i].to_array().map(f32::to_bits));
        out.extend(p.c[i].to_cols_array().map(f32::to_bits));
        out.extend(p.f[i].to_cols_array().map(f32::to_bits));
        out.extend([p.plastic[i].yield_stress.to_bits(), p.plastic[i].log_jp.to_bits(), p.id[i]]);
    }
    out
}

/// `sim` with its particles in a shuffled order (ids travel with them), as a trained scene's
/// Gaussians come.
fn shuffled(mut sim: Simulation) -> Simulation {
    let p = &sim.state.particles;
    let mut order: Vec<usize> = (0..p.len()).collect();
    let mut rng = crate::gpu::SplitMix(11);
    for i in (1..order.len()).rev() {
        order.swap(i, rng.next_u32() as usize % (i + 1));
    }
    // Every field by name (no `..`), so a new one cannot be left behind here.
    let Particles { x, v, c, f, plastic, volume0, mass, material, id } = p;
    let shuffled = Particles {
        x: order.iter().map(|&i| x[i]).collect(),
        v: order.iter().map(|&i| v[i]).collect(),
        c: order.iter().map(|&i| c[i]).collect(),
        f: order.iter().map(|&i| f[i]).collect(),
        plastic: order.iter().map(|&i| plastic[i]).collect(),
        volume0: order.iter().map(|&i| volume0[i]).collect(),
        mass: order.iter().map(|&i| mass[i]).collect(),
        material: order.iter().map(|&i| material[i]).collect(),
        id: order.iter().map(|&i| id[i]).collect(),
    };
    sim.state.particles = shuffled;
    sim
}

/// A particle's position in cells, less the half cell its stencil's base is offset by.
fn stencil_coords(sim: &Simulation, x: Vec3) -> Vec3 {
    let spec = &sim.params.grid;
    (x - spec.origin) / spec.dx - Vec3::splat(0.5)
}

/// The base cell along one axis of a grid of `n` nodes at stencil coordinate `g`.
fn base_on_axis(g: f32, n: usize) -> u32 {
    (g.floor() as i32).clamp(0, n as i32 - 3) as u32
}

/// A base cell's sort key, as the device computes it (`node_index`).
fn cell_key(sim: &Simulation, b: [u32; 3]) -> u32 {
    let n = sim.params.grid.n.map(|n| n as u32);
    (b[0] * n[1] + b[1]) * n[2] + b[2]
}

/// The sort key of each particle as the host computes it: its stencil base cell.
fn cell_keys(sim: &Simulation, p: &Particles) -> Vec<u32> {
    let n = sim.params.grid.n;
    p.x.iter()
        .map(|&x| {
            let g = stencil_coords(sim, x);
            cell_key(sim, [0, 1, 2].map(|a| base_on_axis(g[a], n[a])))
        })
        .collect()
}

/// Whether the particles are in the order of their cells, a particle within rounding of a cell
/// boundary counted in either cell: Vulkan lets a GPU divide a few ulp from the correctly
/// rounded quotient the host computes (2.5 ulp: 5e-6 of a cell on this 20-node grid), so a
/// particle that close to a boundary may have the neighbouring key there. Walks the particles
/// keeping the least key each may have that is not below the last one's, which finds such a
/// choice of keys whenever there is one.
fn in_cell_order(sim: &Simulation, p: &Particles) -> bool {
    const ROUNDING: f32 = 1e-5; // cells
    let n = sim.params.grid.n;
    let mut last = 0u32;
    for &x in &p.x {
        let g = stencil_coords(sim, x);
        // Each axis's one or two base cells, lowest first.
        let axis = |a: usize| [-ROUNDING, ROUNDING].map(|r| base_on_axis(g[a] + r, n[a]));
        let ([x0, x1], [y0, y1], [z0, z1]) = (axis(0), axis(1), axis(2));
        let least = [x0, x1]
            .into_iter()
            .flat_map(|bx| [y0, y1].into_iter().flat_map(move |by| [[bx, by, z0], [bx, by, z1]]))
            .map(|b| cell_key(sim, b))
            .filter(|&k| k >= last)
            .min();
        match least {
            Some(k) => last = k,
            None => return false,
        }
    }
    true
}

#[test]
fn a_shuffled_scene_agrees_with_the_cpu_and_leaves_each_frame_in_cell_order() {
    for kinematics in [Kinematics::TotalF, Kinematics::Incremental] {
        let mut sim = shuffled(ball(Model::SNOW, walls(), vec![]));
        sim.kinematics = kinematics;
        let keys = cell_keys(&sim, &sim.state.particles);
        assert!(!keys.is_sorted(), "the test needs particles out of cell order");
        let (g, _, state) = run_both(sim.clone(), 3);
        assert_close(&format!("shuffled, {kinematics:?}"), &g);
        assert_deformed("shuffled", &sim, &state);
        assert!(
            in_cell_order(&sim, &state.particles),
            "{kinematics:?}: the state after a frame is not in cell order"
        );
        // The sort is stable: a state in cell order keeps its order, bit for bit.
        let mut again = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
        again.load_state(state.clone(), None).unwrap();
        again.put_in_cell_order();
        let same = again.checkpoint_state().unwrap().0;
        assert!(bits(&same) == bits(&state), "{kinematics:?}: a state in cell order was reordered");
    }
}

#[test]
fn the_same_run_twice_is_bit_identical_and_so_is_a_resumed_one() {
    for sim in [ball(Model::SNOW, walls(), vec![]), shuffled(ball(Model::SNOW, walls(), vec![]))] {
        same_run_twice_and_resumed(sim);
    }
}

fn same_run_twice_and_resumed(sim: Simulation) {
    let run = |frames: std::ops::RangeInclusive<u32>, g: &mut GpuSimulation| {
        for frame in frames {
            g.advance_frame(frame).unwrap();
        }
    };
    let mut first = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    run(1..=4, &mut first);
    let mut second = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    run(1..=2, &mut second);
    let (saved, _) = second.checkpoint_state().unwrap();
    run(3..=4, &mut second);
    let mut resumed = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    resumed.load_state(saved, None).unwrap();
    run(3..=4, &mut resumed);
    let a = first.checkpoint_state().unwrap().0;
    let b = second.checkpoint_state().unwrap().0;
    let c = resumed.checkpoint_state().unwrap().0;
    assert!(bits(&a) == bits(&b), "two runs differ");
    assert!(bits(&a) == bits(&c), "the resumed run differs");
    assert_eq!((a.time, a.substep), (c.time, c.substep));
}

#[test]
fn a_cpu_checkpoint_continues_on_the_gpu_within_the_tolerance() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let mut cpu = CpuSimulation::new(sim.clone());
    for frame in 1..=2 {
        cpu.advance_frame(frame).unwrap();
    }
    let (saved, _) = cpu.checkpoint_state().unwrap();
    let mut gpu = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    gpu.load_state(saved, None).unwrap();
    for frame in 3..=4 {
        cpu.advance_frame(frame).unwrap();
        gpu.advance_frame(frame).unwrap();
    }
    let g = gap(
        &cpu.checkpoint_state().unwrap().0,
        &gpu.checkpoint_state().unwrap().0,
        sim.params.grid.dx,
        2.0 * sim.params.materials[0].mu,
    );
    assert_close("CPU checkpoint on the GPU", &g);
}

#[test]
fn deformed_gaussians_match_the_cpu() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let mut cpu = CpuSimulation::new(sim.clone());
    let mut gpu = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    cpu.advance_frame(1).unwrap();
    gpu.advance_frame(1).unwrap();
    let count = 50;
    let (mut a, mut b) = Default::default();
    cpu.deformed_gaussians(count, &mut a).unwrap();
    gpu.deformed_gaussians(count, &mut b).unwrap();
    assert_eq!(b.len(), count);
    let dx = sim.params.grid.dx;
    for i in 0..count {
        assert!((a.positions[i] - b.positions[i]).abs().max_element() < 2e-5 * dx, "{i}");
    }
}

/// The largest difference of two frames' covariances (relative to each one's largest entry)
/// and rotations, and how far the rotations turned from the identity.
fn deformed_gap(a: &DeformedGaussians, b: &DeformedGaussians) -> (f32, f32, f32) {
    let (mut cov, mut rot, mut turned) = (0.0f32, 0.0f32, 0.0f32);
    for i in 0..a.len() {
        let (ca, cb) = (a.covariances[i].0, b.covariances[i].0);
        let scale = ca.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        for k in 0..6 {
            cov = cov.max((ca[k] - cb[k]).abs() / scale);
        }
        rot = rot.max(max_abs_mat(&(a.rotations[i] - b.rotations[i])));
        turned = turned.max(max_abs_mat(&(a.rotations[i] - Mat3::IDENTITY)));
    }
    (cov, rot, turned)
}

#[test]
fn the_device_deforms_the_gaussians_as_the_host_does_from_the_same_state() {
    // The kernel against DeformedGaussians::fill on the particles it read: F A⁰ Fᵀ and
    // polar(F) in f32 on both sides (the same SVD, operation for operation), so only rounding
    // separates them; a wrong index, layout or transpose shows at 1e-2 or more.
    for kinematics in [Kinematics::TotalF, Kinematics::Incremental] {
        let mut sim = ball(Model::NeoHookean, walls(), vec![]);
        sim.kinematics = kinematics;
        let mut gpu = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
        for frame in 1..=3 {
            gpu.advance_frame(frame).unwrap();
        }
        let count = sim.rest_covariances.len() - 5;
        let (particles, kin) = gpu.read_particles().unwrap();
        let mut host = DeformedGaussians::default();
        host.fill(&particles, &sim.rest_covariances, kin.as_ref(), count);
        let mut device = DeformedGaussians::default();
        gpu.deformed_gaussians(count, &mut device).unwrap();
        assert_eq!(device.len(), count);
        assert!(host.positions == device.positions, "{kinematics:?}: positions differ");
        let (cov, rot, turned) = deformed_gap(&host, &device);
        println!("{kinematics:?}: covariance {cov:.2e}, rotation {rot:.2e}, turned {turned:.2e}");
        assert!(turned > 1e-2, "{kinematics:?}: the Gaussians did not turn ({turned})");
        assert!(cov < 1e-5 && rot < 1e-5, "{kinematics:?}: covariances {cov}, rotations {rot}");
    }
}

/// Every bit of a frame as the host receives it.
fn frame_bits(time: f64, stats: &FrameStats, d: &DeformedGaussians) -> Vec<u64> {
    let mut out = vec![time.to_bits(), u64::from(stats.substeps), stats.clamped as u64];
    out.push(u64::from(stats.max_speed.to_bits()));
    let floats = d.positions.iter().flat_map(|x| x.to_array());
    let floats = floats.chain(d.covariances.iter().flat_map(|c| c.0));
    let floats = floats.chain(d.rotations.iter().flat_map(|r| r.to_cols_array()));
    out.extend(floats.map(|v| u64::from(v.to_bits())));
    out
}

#[test]
fn queued_frames_are_the_frames_of_a_frame_by_frame_run_bit_for_bit() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let count = sim.rest_covariances.len();
    let mut one_by_one = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    let mut want = Vec::new();
    for frame in 1..=4 {
        let stats = one_by_one.advance_frame(frame).unwrap();
        let mut d = DeformedGaussians::default();
        one_by_one.deformed_gaussians(count, &mut d).unwrap();
        want.push((frame, frame_bits(one_by_one.time(), &stats, &d)));
    }
    let mut queued = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    let mut got = Vec::new();
    let done = queued
        .run_frames(1..5, count, &mut |f| {
            got.push((f.frame, frame_bits(f.time, &f.stats, f.gaussians)));
            true
        })
        .unwrap();
    assert_eq!(done, 4);
    assert!(got == want, "the queued frames differ");
    let (a, b) = (one_by_one.checkpoint_state().unwrap().0, queued.checkpoint_state().unwrap().0);
    assert!(bits(&a) == bits(&b), "the states differ");
    assert_eq!((a.time, a.substep), (b.time, b.substep));

    // Stopped after its first frame, the run hands over the frame already under way too,
    // and its state is that frame's.
    let mut stopped = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    let mut frames = Vec::new();
    let done = stopped
        .run_frames(1..5, count, &mut |f| {
            frames.push(f.frame);
            false
        })
        .unwrap();
    assert_eq!((done, frames), (2, vec![1, 2]));
    let mut two = GpuSimulation::new(test_gpu(), sim).unwrap();
    for frame in 1..=2 {
        two.advance_frame(frame).unwrap();
    }
    let (a, b) = (two.checkpoint_state().unwrap().0, stopped.checkpoint_state().unwrap().0);
    assert!(bits(&a) == bits(&b), "the stopped run's state is not its last frame's");
    assert_eq!((a.time, a.substep), (b.time, b.substep));
}

#[test]
fn frames_without_gaussians_come_back_empty() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let mut gpu = GpuSimulation::new(test_gpu(), sim).unwrap();
    let mut lengths = Vec::new();
    let done = gpu
        .run_frames(1..3, 0, &mut |f| {
            lengths.push(f.gaussians.len());
            true
        })
        .unwrap();
    assert_eq!((done, lengths), (2, vec![0, 0]));
    let mut d = DeformedGaussians::default();
    gpu.deformed_gaussians(0, &mut d).unwrap();
    assert!(d.is_empty());
}

#[test]
fn an_unstable_queued_frame_is_reported_with_its_own_frame_and_substep() {
    let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
    sim.state.particles.v[7] = Vec3::new(f32::NAN, 0.0, 0.0);
    let mut gpu = GpuSimulation::new(test_gpu(), sim).unwrap();
    let mut handed = 0;
    match gpu.run_frames(1..4, 10, &mut |_| {
        handed += 1;
        true
    }) {
        Err(FrameError::Unstable(Unstable::NonFinite { frame: 1, substep: 1, .. })) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(handed, 0, "an unstable frame was handed over");
}

#[test]
fn non_finite_state_is_reported_as_unstable() {
    let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
    sim.state.particles.v[7] = Vec3::new(f32::NAN, 0.0, 0.0);
    let mut gpu = GpuSimulation::new(test_gpu(), sim).unwrap();
    match gpu.advance_frame(1) {
        Err(FrameError::Unstable(Unstable::NonFinite { frame: 1, substep: 1, count })) => {
            assert!(count >= 1)
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_runaway_particle_is_reported_as_unstable() {
    let mut sim = ball(Model::FixedCorotated, vec![], vec![]);
    let dx = sim.params.grid.dx;
    // Faster than a cell a substep.
    let fast = Vec3::new(0.0, 2.0 * dx / sim.params.dt, 0.0);
    sim.state.particles.v.iter_mut().for_each(|v| *v = fast);
    let mut gpu = GpuSimulation::new(test_gpu(), sim).unwrap();
    match gpu.advance_frame(1) {
        Err(FrameError::Unstable(Unstable::Runaway { frame: 1, substep: 1, .. })) => {}
        other => panic!("{other:?}"),
    }
}

/// The error of loading `sim` onto `gpu`, which must refuse it.
fn refused(gpu: crate::gpu::Gpu, sim: Simulation) -> String {
    match GpuSimulation::new(gpu, sim) {
        Ok(_) => panic!("loaded a simulation over the binding limit"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_solver_over_the_binding_limit_says_how_many_particles_or_nodes_fit() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let n = sim.state.particles.len() as u64;
    let nodes = sim.params.grid.node_count() as u64;
    // Half the particles fit the arrays (16 bytes each).
    let gpu = test_gpu_with_binding_limit(n / 2 * 16);
    let text = refused(gpu, sim.clone());
    assert!(text.contains(&format!("at most {} particles", n / 2)), "{text}");
    assert!(text.contains("use the CPU backend"), "{text}");
    // Every particle array fits, the grid (16 bytes a node) does not.
    let limit = n * 16;
    assert!(nodes * 16 > limit, "the test needs a grid wider than the particles");
    let text = refused(test_gpu_with_binding_limit(limit), sim);
    assert!(text.contains(&format!("at most {} grid nodes", limit / 16)), "{text}");
    assert!(text.contains("lower simulation.grid_resolution"), "{text}");
}

#[test]
fn a_binding_of_16_bytes_a_particle_runs_the_solver_as_an_unlimited_one() {
    // Every array holds 16 bytes a particle (or Gaussian, or node) at most, so a binding of
    // 16 bytes times the particles (and nodes) runs the whole solver; one array of wider
    // records (the P2G terms are 64 bytes, F 48) would not fit it.
    for kinematics in [Kinematics::TotalF, Kinematics::Incremental] {
        let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
        sim.params.grid = GridSpec::cube(10, 1.0);
        sim.kinematics = kinematics;
        let n = sim.state.particles.len() as u64;
        let limit = 16 * n.max(sim.params.grid.node_count() as u64);
        assert!(limit < 48 * n, "the test needs a limit under three arrays' worth");
        let limited = two_frames(test_gpu_with_binding_limit(limit), &sim);
        assert!(two_frames(test_gpu(), &sim) == limited, "{kinematics:?}: the limited run differs");
    }
}

#[test]
fn two_dimensional_dispatches_compute_the_same_bits() {
    // At most 3 workgroups a dimension: the per-particle kernels and the grid pass over the
    // nodes the particles reach (sized on the device) dispatch in two dimensions.
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    assert!(sim.state.particles.len() > 3 * 64, "the test needs more than one row");
    let narrow = two_frames(test_gpu().with_max_workgroups(3), &sim);
    assert!(two_frames(test_gpu(), &sim) == narrow, "the two-dimensional dispatches differ");
}

/// Every bit of two frames of `sim` on `gpu` (their Gaussians and stats) and of the state after.
fn two_frames(gpu: crate::gpu::Gpu, sim: &Simulation) -> Vec<Vec<u64>> {
    let count = sim.rest_covariances.len();
    let mut gpu = GpuSimulation::new(gpu, sim.clone()).unwrap();
    let mut got = Vec::new();
    gpu.run_frames(1..3, count, &mut |f| {
        got.push(frame_bits(f.time, &f.stats, f.gaussians));
        true
    })
    .unwrap();
    got.push(bits(&gpu.checkpoint_state().unwrap().0).into_iter().map(u64::from).collect());
    got
}

#[test]
fn an_adapter_with_too_few_storage_bindings_a_kernel_is_refused_clearly() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let text = refused(test_gpu().with_storage_buffers_per_kernel(STORAGE_BUFFERS - 1), sim);
    assert!(text.contains(&format!("binds {STORAGE_BUFFERS} storage buffers")), "{text}");
    assert!(text.contains("use the CPU backend"), "{text}");
}

#[test]
fn the_widest_kernel_binds_as_many_storage_buffers_as_the_solver_asks_of_an_adapter() {
    let kernels = [KEYS, RANGES, TRANSFER, BOX, GRID, G2P, KINEMATICS, CLOCK, DEFORM, ORDER];
    let widest = kernels.iter().map(|k| k.matches("var<storage").count()).max();
    assert_eq!(widest, Some(STORAGE_BUFFERS as usize));
}

#[test]
fn a_profiled_frame_times_every_stage_and_computes_the_same_bits() {
    for kinematics in [Kinematics::TotalF, Kinematics::Incremental] {
        let mut sim = ball(Model::FixedCorotated, walls(), vec![]);
        sim.kinematics = kinematics;
        let mut plain = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
        let mut profiled = GpuSimulation::new(test_gpu(), sim).unwrap();
        plain.advance_frame(1).unwrap();
        let start = std::time::Instant::now();
        let times = profiled.profile_frame(1).unwrap().expect("lavapipe writes timestamps");
        let wall = start.elapsed().as_secs_f64();
        // The next frame too: the profiled one left the device's clock where it belongs.
        plain.advance_frame(2).unwrap();
        profiled.advance_frame(2).unwrap();
        let (a, b) = (plain.checkpoint_state().unwrap().0, profiled.checkpoint_state().unwrap().0);
        assert!(bits(&a) == bits(&b), "{kinematics:?}: profiling changed the state");
        assert_eq!((a.time, a.substep), (b.time, b.substep));

        let names: Vec<&str> = times.stages.iter().map(|s| s.0).collect();
        let mut want = vec!["keys", "sort", "ranges", "transfer", "grid", "g2p"];
        if kinematics == Kinematics::Incremental {
            want.push("kinematics");
        }
        want.push("clock");
        assert_eq!((times.substeps, names), (SUBSTEPS, want));
        let total: f64 = times.stages.iter().map(|s| s.1).sum();
        println!("{kinematics:?}: {times:?}, {total} s of {wall} s");
        for &(name, secs) in &times.stages {
            assert!(secs >= 0.0 && secs.is_finite(), "{name}: {secs}");
        }
        // Real work takes time on the device, and the device's time fits in the call's.
        for name in ["sort", "transfer", "grid", "g2p"] {
            assert!(times.stages.iter().any(|&(n, s)| n == name && s > 0.0), "{name}: {times:?}");
        }
        assert!(total <= wall, "{total} s of device time in {wall} s");
    }
}

/// The timestamps a frame writes (its start, its Gaussians computed, their copies done) add up
/// to the device's time, and change nothing computed.
#[test]
fn frames_run_report_their_device_time_and_the_same_bits_as_frames_without_timestamps() {
    let sim = ball(Model::FixedCorotated, walls(), vec![]);
    let count = sim.rest_covariances.len();
    let mut plain = GpuSimulation::new(test_gpu(), sim.clone()).unwrap();
    plain.frame_stamps = None;
    let mut timed = GpuSimulation::new(test_gpu(), sim).unwrap();
    assert_eq!(plain.device_seconds(), None);
    assert_eq!(timed.device_seconds().expect("lavapipe writes timestamps").frames, 0);
    // Each frame's deformed positions.
    let run = |sim: &mut GpuSimulation| {
        let mut frames = Vec::new();
        sim.run_frames(1..4, count, &mut |f| {
            frames.push(f.gaussians.positions.clone());
            true
        })
        .unwrap();
        frames
    };
    let start = std::time::Instant::now();
    let frames = run(&mut timed);
    let wall = start.elapsed().as_secs_f64();
    assert!(frames == run(&mut plain), "the timestamps changed the frames");
    let (a, b) = (plain.checkpoint_state().unwrap().0, timed.checkpoint_state().unwrap().0);
    assert!(bits(&a) == bits(&b), "the timestamps changed the state");
    let d = timed.device_seconds().unwrap();
    println!("{d:?} in {wall} s");
    assert_eq!(d.frames, 3);
    // Thirty substeps take longer than copying a few thousand Gaussians out.
    assert!(d.compute > d.copy_out && d.copy_out >= 0.0, "{d:?}");
    assert!(d.compute + d.copy_out <= wall, "{d:?} in {wall} s");
}

/// The kernels' SVD keeps the volume of near-rotations (F in MPM) without a bias of
/// round-off, on lavapipe and with a hardware GPU's rounding, as `math::svd`'s does on the CPU:
/// a plastic return builds F_E = U Σ Vᵀ every substep, so a bias compounds. The mean of
/// det(U Σ Vᵀ)/det A − 1 over 20 000 of them is +2.4e-9 on lavapipe and +1.0e-9 with the
/// rounding. With `unit_again`'s h from |v|² rounded to f32 it was −5.1e-8 on lavapipe (as
/// the CPU's −4.9e-8 then); before `unit_again`, the rounding made it +9.1e-6 and lavapipe
/// −1.7e-7; with `unit_again` as v·(1 + h), lavapipe made it −1.5e-7.
#[test]
fn the_svd_keeps_the_volume_of_near_rotations_on_average() {
    let kernel = test_kernel(
        3,
        "vec4<f32>",
        "
    let s = svd3(mat3x3<f32>(a[3u * i].xyz, a[3u * i + 1u].xyz, a[3u * i + 2u].xyz));
    for (var k = 0u; k < 3u; k++) {
        o[7u * i + k] = vec4<f32>(s.u[k], 0.0);
        o[7u * i + 3u + k] = vec4<f32>(s.v[k], 0.0);
    }
    o[7u * i + 6u] = vec4<f32>(s.s, 0.0);",
    );
    let n = 20_000usize;
    let mut lcg = Lcg(0x1234);
    let mut rnd = || lcg.signed();
    let mats: Vec<Mat3> = (0..n)
        .map(|_| {
            let r = Mat3::from_rotation_x(rnd() * 3.0) * Mat3::from_rotation_y(rnd() * 3.0);
            r * (Mat3::IDENTITY + Mat3::from_cols_array(&std::array::from_fn(|_| rnd() * 0.01)))
        })
        .collect();
    let input: Vec<f32> = mats
        .iter()
        .flat_map(|m| [m.x_axis, m.y_axis, m.z_axis])
        .flat_map(|c| [c.x, c.y, c.z, 0.0])
        .collect();
    let gpu = test_gpu();
    let source = format!("{COMMON}\n{kernel}");
    for (what, source) in
        [("lavapipe", source.clone()), ("rounded", with_hardware_rounding(&source).source)]
    {
        let bytes = (n * 7 * 16) as u64;
        let out = run_test_kernel(&gpu, &source, bytemuck::cast_slice(&input), bytes, n);
        let out: &[Vec4] = bytemuck::cast_slice(&out);
        let mut sum = 0.0f64;
        for (i, m) in mats.iter().enumerate() {
            let r = &out[7 * i..7 * i + 7];
            let det = |c: &[Vec4]| {
                Mat3::from_cols(c[0].truncate(), c[1].truncate(), c[2].truncate())
                    .as_dmat3()
                    .determinant()
            };
            let kept = det(&r[0..3]) * det(&r[3..6]) * r[6].truncate().as_dvec3().element_product();
            sum += kept / m.as_dmat3().determinant() - 1.0;
        }
        let bias = sum / n as f64;
        println!("{what}: mean det(U Σ Vᵀ) / det A − 1: {bias:.2e}");
        assert!(bias.abs() < 1e-8, "{what}: U Σ Vᵀ changes the volume by {bias:e} on average");
    }
}

/// Error of `got` from `want` in units of the last place of `want` rounded to f32.
fn ulps(got: f32, want: f64) -> f64 {
    let w = (want as f32).abs();
    let ulp = if w == 0.0 { f32::from_bits(1) } else { f32::from_bits(w.to_bits() + 1) - w };
    (got as f64 - want) / ulp as f64
}

/// The kernels' ln and eˣ call no driver's log or exp, and their one division is corrected: on
/// lavapipe and with a hardware GPU's rounding alike they are within a few ulp of the f64
/// functions and not biased, so the plastic returns' ln σ → e^ε keeps the volume whatever
/// device runs them. With the driver's log and exp where the argument (of exp) or its log (of
/// ln) passes ±0.25, as the kernels had them, lavapipe's own exp is 59 ulp off at ±80 and 0.34
/// ulp biased on strains, and with a hardware GPU's rounding ln of stretches is 40 ulp off and
/// biased by 3.7 ulp. The fluid's pressure −K (J^(−γ) − 1) J, near J = 1 where it cancels, is
/// held to 1e-5 of K γ |J − 1| (it measures 3e-7); `pow(J, −γ) − 1` misses it by 0.7.
#[test]
fn logs_and_exponentials_are_the_same_with_a_hardware_gpus_rounding() {
    let kernel = test_kernel(
        1,
        "vec4<f32>",
        "
    let x = a[i].x;
    o[2u * i] = vec4<f32>(ln_reduced(x), exp_reduced(x), exp_minus_one(x), quotient(x, a[i].y));
    o[2u * i + 1u] = vec4<f32>(fluid_stress(1e5, 7.0, a[i].z)[0][0], 0.0, 0.0, 0.0);",
    );
    let mut lcg = Lcg(0x5eed);
    let mut rnd = || lcg.unit();
    // Four sets: stretches near 1 (where the returns live), any magnitude, exponents to ±80,
    // strains; each argument with a divisor of any magnitude for the quotient, and a fluid's J
    // within 1% of 1.
    let len = 20_000;
    let sets: [&dyn Fn(f32) -> f32; 4] =
        [&|r| 0.7 + 0.6 * r, &|r| (r * 80.0 - 40.0).exp2(), &|r| r * 160.0 - 80.0, &|r| {
            r * 0.7 - 0.35
        }];
    let input: Vec<[f32; 4]> = (0..4 * len)
        .map(|i| {
            let (x, divisor) = (sets[i / len](rnd()), (1.0 + rnd()) * (rnd() * 40.0 - 20.0).exp2());
            [x, divisor, 0.99 + 0.02 * rnd(), 0.0]
        })
        .collect();
    let n = input.len();
    let gpu = test_gpu();
    let source = format!("{COMMON}\n{kernel}");
    for (what, source) in
        [("lavapipe", source.clone()), ("rounded", with_hardware_rounding(&source).source)]
    {
        let bytes = (n * 32) as u64;
        let out = run_test_kernel(&gpu, &source, bytemuck::cast_slice(&input), bytes, n);
        let all: &[[Vec4; 2]] = bytemuck::cast_slice(&out);
        let out: Vec<Vec4> = all.iter().map(|o| o[0]).collect();
        // −p J with p = K (J^(−γ) − 1), as the CPU computes it in f64, against its scale K γ |J − 1|.
        let pressure = input.iter().zip(all).fold(0.0f64, |m, (x, o)| {
            let j = x[2] as f64;
            let want = -1e5 * (j.powf(-7.0) - 1.0) * j;
            m.max((o[1].x as f64 - want).abs() / (7e5 * (j - 1.0).abs()).max(1e-30))
        });
        println!("{what}: fluid pressure off by {pressure:.2e} of K γ |J − 1|");
        assert!(
            pressure < 1e-5,
            "{what}: the fluid's pressure is off by {pressure:e} of its scale"
        );
        // The largest and the mean error in ulps of one function over some of the sets.
        let stats =
            |sets: std::ops::Range<usize>, f: fn(Vec4) -> f32, want: fn(f64, f64) -> f64| {
                let range = sets.start * len..sets.end * len;
                let count = range.len() as f64;
                let e: Vec<f64> = range
                    .map(|i| ulps(f(out[i]), want(input[i][0] as f64, input[i][1] as f64)))
                    .collect();
                (e.iter().fold(0.0f64, |m, x| m.max(x.abs())), e.iter().sum::<f64>() / count)
            };
        let rows = [
            ("ln of stretches", stats(0..1, |r| r.x, |x, _| x.ln()), 3.0, 0.2),
            ("ln of any magnitude", stats(1..2, |r| r.x, |x, _| x.ln()), 3.0, 0.05),
            ("exp to ±80", stats(2..3, |r| r.y, |x, _| x.exp()), 1.5, 0.05),
            ("exp of strains", stats(3..4, |r| r.y, |x, _| x.exp()), 1.5, 0.05),
            ("expm1 of strains", stats(3..4, |r| r.z, |x, _| x.exp_m1()), 4.0, 0.05),
            ("quotient", stats(0..4, |r| r.w, |a, b| a / b), 0.51, 0.01),
        ];
        // The quotient rounded as the CPU rounds a / b: a rare tie of its last addition aside.
        let misrounded = (0..n)
            .filter(|&i| out[i].w != (input[i][0] as f64 / input[i][1] as f64) as f32)
            .count();
        println!("{what}: {misrounded} of {n} quotients rounded otherwise than the CPU's");
        assert!(misrounded <= n / 1000, "{what}: {misrounded} of {n} quotients misrounded");
        for (name, (worst, mean), worst_bound, mean_bound) in rows {
            println!("{what}: {name}: worst {worst:.2} ulp, mean {mean:+.4} ulp");
            assert!(worst <= worst_bound, "{what}: {name} is {worst} ulp off");
            assert!(mean.abs() <= mean_bound, "{what}: {name} is biased by {mean} ulp");
        }
    }
}

/// `half_deficit` is (1 − |v|²)/2 to 1e-11 on near-unit vectors, on lavapipe and with a
/// hardware GPU's rounding (9.1e-13 off at worst on both), where from |v|² rounded to f32 it is
/// 6.4e-8 off: the SVD's `unit_again` takes its correction from it. Knuth's exact sums in f32
/// did little better on lavapipe, whose compiler folds their errors away.
#[test]
fn the_deficit_of_a_near_unit_vector_is_exact_but_for_its_rounding() {
    let kernel = test_kernel(
        1,
        "vec2<f32>",
        "
    let v = a[i].xyz;
    o[i] = vec2<f32>(half_deficit(v), 0.5 * (1.0 - dot(v, v)));",
    );
    let mut lcg = Lcg(0x5eed);
    let mut rnd = || lcg.signed();
    // Random directions a few ulp off unit length, some with tiny entries, and the axes.
    let mut vs: Vec<Vec3> = (0..20_000)
        .map(|i| {
            let mut v = Vec3::new(rnd(), rnd(), rnd());
            if i % 5 == 0 {
                v.z *= 1e-6;
            }
            v.normalize() * (1.0 + rnd() * 3e-7)
        })
        .collect();
    vs.extend([Vec3::X, -Vec3::Y, Vec3::Z * (1.0 + f32::EPSILON)]);
    let input: Vec<f32> = vs.iter().flat_map(|v| [v.x, v.y, v.z, 0.0]).collect();
    let gpu = test_gpu();
    let source = format!("{COMMON}\n{kernel}");
    for (what, source) in
        [("lavapipe", source.clone()), ("rounded", with_hardware_rounding(&source).source)]
    {
        let n = vs.len();
        let out = run_test_kernel(&gpu, &source, bytemuck::cast_slice(&input), (n * 8) as u64, n);
        let out: &[[f32; 2]] = bytemuck::cast_slice(&out);
        let worst = |k: usize| {
            vs.iter()
                .zip(out)
                .map(|(v, h)| (f64::from(h[k]) - 0.5 * (1.0 - v.as_dvec3().length_squared())).abs())
                .fold(0.0, f64::max)
        };
        let (exact, rounded) = (worst(0), worst(1));
        println!(
            "{what}: half_deficit off by {exact:.1e} at worst, from |v|² rounded {rounded:.1e}"
        );
        assert!(exact < 1e-11, "{what}: half_deficit is off by {exact:e}");
        // The vectors tell them apart: the rounded formula fails the bound by far.
        assert!(rounded > 1e-8, "{what}: |v|² rounded is only {rounded:e} off");
    }
}
