//! Scenario tests: the materials and boundary conditions against physical expectations.
//!
//! Every scene is small (24³–72×7×32 grids, a few thousand particles) and steps with the CFL
//! bound dt = 0.4 dx / √((λ + 2μ)/ρ) unless a test says otherwise. Each test states what physics
//! predicts and, next to the assertion, what the solver measured when the test was written.

use std::collections::HashMap;

use glam::{IVec3, Mat3, Vec3};
use physsplat::physics::boundary::{GridBoundary, Surface};
use physsplat::physics::fast::{self, Workspace};
use physsplat::physics::{GridSpec, Material, Model, Particles, PlasticState, SimParams, SimState};
use physsplat::scene::Covariance;
use physsplat::scene::fill::{self, FillOptions, GridResolution};

const G: f32 = 9.8;

/// A simulation on a grid of `n` nodes per axis over `[0, (n − 1) dx]`, with the official walls
/// (3 nodes thick, removing outward velocity) and no gravity unless a test sets it.
struct Sim {
    state: SimState,
    params: SimParams,
    work: Workspace,
}

impl Sim {
    fn new(n: [usize; 3], dx: f32, dt: f32, materials: Vec<Material>) -> Self {
        let params = SimParams {
            grid: GridSpec { n, dx, origin: Vec3::ZERO },
            dt,
            gravity: Vec3::ZERO,
            grid_velocity_damping: 1.0,
            rpic_damping: 0.0,
            materials,
            grid_boundaries: vec![GridBoundary::Walls { thickness: 3, surface: Surface::Separate }],
            particle_boundaries: vec![],
        };
        let work = Workspace::new(&params);
        Self { state: SimState::default(), params, work }
    }

    fn cube(n: usize, dx: f32, dt: f32, material: Material) -> Self {
        Self::new([n; 3], dx, dt, vec![material])
    }

    fn dx(&self) -> f32 {
        self.params.grid.dx
    }

    fn p(&self) -> &Particles {
        &self.state.particles
    }

    /// A box of particles over the cells `lo..hi` (in cell units), `ppa` per axis per cell, at
    /// rest, V⁰ = dx³ / ppa³.
    fn add_box(&mut self, lo: Vec3, hi: Vec3, ppa: usize, material: u32) {
        let h = self.dx() / ppa as f32;
        let counts = ((hi - lo) * ppa as f32).round().as_uvec3();
        let mat = self.params.materials[material as usize];
        for i in 0..counts.x {
            for j in 0..counts.y {
                for k in 0..counts.z {
                    let x = lo * self.dx() + h * (Vec3::new(i as f32, j as f32, k as f32) + 0.5);
                    self.state.particles.push(x, Vec3::ZERO, h * h * h, material, &mat);
                }
            }
        }
    }

    /// Particles at `points` with V⁰ = dx³ / (particles in the same grid cell), as the setup
    /// computes it for Gaussians and filled particles together.
    fn add_points(&mut self, points: &[Vec3], material: u32) {
        let dx = self.dx();
        let cell = |x: Vec3| (x / dx).floor().as_ivec3();
        let mut counts: HashMap<IVec3, u32> = HashMap::new();
        for x in points {
            *counts.entry(cell(*x)).or_default() += 1;
        }
        let mat = self.params.materials[material as usize];
        for x in points {
            let v0 = dx * dx * dx / counts[&cell(*x)] as f32;
            self.state.particles.push(*x, Vec3::ZERO, v0, material, &mat);
        }
    }

    /// Runs `steps` substeps; no particle may turn non-finite or need clamping into the grid.
    fn run(&mut self, steps: usize) {
        for _ in 0..steps {
            let s = fast::step(&mut self.state, &self.params, &mut self.work);
            let at = self.state.substep;
            assert_eq!(s.non_finite, 0, "non-finite particles at substep {at}");
            assert_eq!(s.clamped, 0, "particles clamped into the grid at substep {at}");
        }
    }

    /// Positions indexed by the particles' original order (the solver reorders its arrays).
    fn positions_by_id(&self) -> Vec<Vec3> {
        let p = self.p();
        let mut out = vec![Vec3::ZERO; p.len()];
        for (x, &id) in p.x.iter().zip(&p.id) {
            out[id as usize] = *x;
        }
        out
    }
}

/// The CFL step 0.4 dx / √((λ + 2μ)/ρ) of `mat` at rest.
fn cfl_dt(dx: f32, mat: &Material) -> f32 {
    0.4 * dx / mat.wave_speed()
}

/// Height of the points along z: highest minus lowest.
fn z_extent(x: &[Vec3]) -> f32 {
    let lo = x.iter().map(|p| p.z).fold(f32::INFINITY, f32::min);
    let hi = x.iter().map(|p| p.z).fold(f32::NEG_INFINITY, f32::max);
    hi - lo
}

/// Mean z displacement of the points that started with |x₀ − xc| < half.
fn mean_dz(x0: &[Vec3], x: &[Vec3], xc: f32, half: f32) -> f32 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (a, b) in x0.iter().zip(x) {
        if (a.x - xc).abs() < half {
            sum += (b.z - a.z) as f64;
            n += 1;
        }
    }
    (sum / n as f64) as f32
}

/// Sizes of the connected pieces, largest first: union-find over points closer than `reach`.
fn pieces(x: &[Vec3], reach: f32) -> Vec<usize> {
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let cell = |p: Vec3| (p / reach).floor().as_ivec3();
    let mut cells: HashMap<IVec3, Vec<usize>> = HashMap::new();
    for (i, p) in x.iter().enumerate() {
        cells.entry(cell(*p)).or_default().push(i);
    }
    let mut parent: Vec<usize> = (0..x.len()).collect();
    for (i, p) in x.iter().enumerate() {
        let c = cell(*p);
        for d in 0..27 {
            let offset = IVec3::new(d % 3 - 1, (d / 3) % 3 - 1, d / 9 - 1);
            for &j in cells.get(&(c + offset)).map_or(&[][..], |v| &v[..]) {
                if j > i && (x[j] - *p).length_squared() < reach * reach {
                    let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                    parent[a] = b;
                }
            }
        }
    }
    let mut sizes: HashMap<usize, usize> = HashMap::new();
    for i in 0..x.len() {
        *sizes.entry(root(&mut parent, i)).or_default() += 1;
    }
    let mut sizes: Vec<usize> = sizes.into_values().collect();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    sizes
}

/// A bar of 16×4×4 cells (2 particles per axis per cell: 2048) along x on a 32³ grid, E = 1e5,
/// ν = 0.3, ρ = 1000, no gravity.
fn bar(model: Model) -> Sim {
    let mat = Material::new(model, 1e5, 0.3, 1000.0);
    let dx = 1.0 / 32.0;
    let mut sim = Sim::cube(32, dx, cfl_dt(dx, &mat), mat);
    sim.add_box(Vec3::new(8.0, 14.0, 14.0), Vec3::new(24.0, 18.0, 18.0), 2, 0);
    sim
}

/// Bends a bar clamped at both ends by pushing its middle 2 cells down, releases it and lets it
/// settle; returns (deflection at release, deflection after settling) of the middle.
fn bend_and_release(model: Model) -> (f32, f32) {
    let mut sim = bar(model);
    let dx = sim.dx();
    let (push_speed, push) = (0.5, 2.0 * dx);
    let t_push = push / push_speed;
    // The clamps: grid boxes at rest over the outer 2 cells of each end (and beyond).
    let clamp = Vec3::new(2.5, 4.0, 4.0) * dx;
    let b = &mut sim.params.grid_boundaries;
    b.push(GridBoundary::cuboid(Vec3::new(7.5, 16.0, 16.0) * dx, clamp, Vec3::ZERO));
    b.push(GridBoundary::cuboid(Vec3::new(24.5, 16.0, 16.0) * dx, clamp, Vec3::ZERO));
    // The punch: a 3-node-wide box moving down through the middle, then gone.
    let punch = Vec3::new(1.5, 4.0, 6.0) * dx;
    let down = Vec3::new(0.0, 0.0, -push_speed);
    b.push(GridBoundary::cuboid(Vec3::new(16.0, 16.0, 16.0) * dx, punch, down).during(0.0, t_push));
    // A little grid damping lets the released bar settle within a few hundred substeps.
    sim.params.grid_velocity_damping = 0.98;
    let x0 = sim.positions_by_id();
    sim.run((t_push / sim.params.dt).ceil() as usize);
    let at_release = -mean_dz(&x0, &sim.positions_by_id(), 16.0 * dx, dx);
    sim.run(400);
    let settled = -mean_dz(&x0, &sim.positions_by_id(), 16.0 * dx, dx);
    assert!(
        (at_release / push - 1.0).abs() < 0.1,
        "{model:?}: the punch imposed {at_release} instead of {push}"
    );
    (at_release, settled)
}

#[test]
fn elastic_bar_springs_back_and_metal_bar_keeps_its_bend() {
    // Expectation: an elastic bar returns to straight once released (residual ≲ 10% of the
    // imposed midpoint deflection); a von Mises bar yielded far past its yield strain keeps most
    // of the bend (≳ 50%). Yield strain τ_Y / 2μ = 500 / 7.7e4 ≈ 0.65%, the bend's ≈ 30%.
    // Measured: elastic 0.7% of the 6.3 cm imposed, metal 113%.
    let (imposed, left) = bend_and_release(Model::FixedCorotated);
    assert!(left.abs() < 0.1 * imposed, "elastic bar kept {left} of {imposed}");
    let (imposed, left) = bend_and_release(Model::VonMises { yield_stress: 500.0, hardening: 0.0 });
    assert!(left > 0.5 * imposed, "metal bar kept only {left} of {imposed}");
}

/// Pulls a bar apart by 20% of its length (each end 1.6 cells outward at 0.5 m/s, then held) and
/// returns the sizes of its pieces of at least 5% of the particles.
fn pull_apart(model: Model) -> Vec<usize> {
    let mut sim = bar(model);
    let dx = sim.dx();
    let speed = 0.5;
    let t_pull = 0.1 * 16.0 * dx / speed;
    let grip = Vec3::new(2.5, 4.0, 4.0) * dx;
    for (x, sign) in [(7.5, -1.0), (24.5, 1.0)] {
        let c = Vec3::new(x, 16.0, 16.0) * dx;
        let v = Vec3::new(sign * speed, 0.0, 0.0);
        let b = &mut sim.params.grid_boundaries;
        b.push(GridBoundary::cuboid(c, grip, v).during(0.0, t_pull));
        b.push(
            GridBoundary::cuboid(c + v * t_pull, grip, Vec3::ZERO).during(t_pull, f32::INFINITY),
        );
    }
    sim.run((t_pull / sim.params.dt).ceil() as usize + 100);
    // Neighbours start 0.5 dx apart; a bar stretched by 20% keeps them well within 1.5 times that.
    let all = pieces(&sim.p().x, 1.5 * 0.5 * dx);
    let big = sim.p().len() / 20;
    all.into_iter().filter(|&n| n >= big).collect()
}

#[test]
fn plasticine_past_its_softening_limit_tears_where_elastic_and_plastic_bars_hold() {
    // Expectation: plasticine whose yield stress softens to zero (the default: τ_Y = 100 Pa, gone
    // after a plastic strain of 0.1) fails and separates into ≥ 2 pieces under a 20% stretch; an
    // elastic bar, and the same von Mises bar without softening, stay in one piece.
    // Measured: plasticine [896, 448, 448] (and smaller bits), elastic [2048], no softening [2048].
    let torn = pull_apart(Model::PLASTICINE);
    assert!(torn.len() >= 2, "plasticine stayed whole: {torn:?}");
    let elastic = pull_apart(Model::FixedCorotated);
    assert_eq!(elastic.len(), 1, "the elastic bar broke: {elastic:?}");
    let ductile = pull_apart(Model::Plasticine { yield_stress: 100.0, softening: 0.0 });
    assert_eq!(ductile.len(), 1, "plasticine without softening broke: {ductile:?}");
}

/// Slope of a ridge of particles on the floor z = floor, in degrees. The surface h(x) is the
/// highest particle in each 1-cell column; the ridge's half-width w runs from its centre of mass
/// to the last column standing higher than 0.75 dx; a line is fitted to h over
/// 0.2 w ≤ |x − x̄| ≤ 0.8 w on each side, and the two slopes are averaged.
fn ridge_angle(x: &[Vec3], floor: f32, dx: f32) -> f32 {
    let centre = x.iter().map(|p| p.x as f64).sum::<f64>() / x.len() as f64;
    let mut columns: HashMap<i32, f32> = HashMap::new();
    for p in x {
        let c = ((p.x as f64 - centre) / dx as f64).floor() as i32;
        let h = columns.entry(c).or_insert(f32::NEG_INFINITY);
        *h = h.max(p.z - floor);
    }
    let side = |sign: i32| {
        let profile: Vec<(f64, f64)> = (0..)
            .map_while(|k: i32| {
                let c = if sign > 0 { k } else { -1 - k };
                columns.get(&c).map(|&h| ((k as f64 + 0.5) * dx as f64, h as f64))
            })
            .collect();
        let last = profile.iter().rposition(|&(_, h)| h > 0.75 * dx as f64).unwrap_or(0);
        let w = profile[last].0 + 0.5 * dx as f64;
        let fit: Vec<(f64, f64)> =
            profile.into_iter().filter(|&(r, _)| r >= 0.2 * w && r <= 0.8 * w).collect();
        let n = fit.len() as f64;
        let (sr, sh) = fit.iter().fold((0.0, 0.0), |(a, b), &(r, h)| (a + r, b + h));
        let (mr, mh) = (sr / n, sh / n);
        let (cov, var) = fit
            .iter()
            .fold((0.0, 0.0), |(c, v), &(r, h)| (c + (r - mr) * (h - mh), v + (r - mr) * (r - mr)));
        (-cov / var).atan().to_degrees()
    };
    (0.5 * (side(1) + side(-1))) as f32
}

/// Releases a column of dry sand, 12 cells wide and 16 tall, in a 2-cell-thick channel with
/// frictionless side walls (plane strain), onto a sticky floor, and returns the slope of the
/// ridge it settles into.
fn sand_ridge_angle(friction_angle_deg: f32) -> f32 {
    let model = Model::DruckerPrager { friction_angle_deg, cohesion: 0.0 };
    // ρgH / E ≈ 6%: the sand is stiff enough that its elastic settlement is small.
    let mat = Material::new(model, 2.5e4, 0.3, 1000.0);
    let dx = 0.01;
    // y has 7 nodes: the walls hold nodes 0–2 and 4–6, so the sand (cells 2.5–4.5) cannot spread.
    let mut sim = Sim::new([72, 7, 32], dx, cfl_dt(dx, &mat), vec![mat]);
    sim.params.gravity = Vec3::new(0.0, 0.0, -G);
    let floor = 4.0 * dx;
    let sticky = GridBoundary::half_space(Vec3::new(0.0, 0.0, floor), Vec3::Z, Surface::Sticky);
    sim.params.grid_boundaries.push(sticky);
    // Grid damping stands in for the dissipation of real grains: without it the pile keeps
    // creeping under its own elastic vibrations.
    sim.params.grid_velocity_damping = 0.99;
    sim.add_box(Vec3::new(30.0, 2.5, 4.0), Vec3::new(42.0, 4.5, 20.0), 2, 0);
    // 1200 substeps: 0.83 s, some 6 √(H/g); the pile is at rest by then.
    sim.run(1200);
    // Small avalanches still move the measured slope by a degree or two: average four looks.
    let mut sum = 0.0;
    for _ in 0..4 {
        sim.run(100);
        let p = sim.p();
        let speed2 = p.v.iter().map(|v| v.length_squared() as f64).sum::<f64>() / p.len() as f64;
        let rms = speed2.sqrt();
        assert!(rms < 0.02, "φ = {friction_angle_deg}°: the pile still moves at {rms} m/s");
        sum += ridge_angle(&p.x, floor, dx);
    }
    sum / 4.0
}

#[test]
fn sand_piles_up_at_its_friction_angle() {
    // Expectation: a released column spreads into a pile whose slope grows with the friction
    // angle and lies within 10° of it. Measured: 22.5°, 27.9°, 40.3° for 20°, 30°, 40°.
    let angles: Vec<(f32, f32)> = std::thread::scope(|s| {
        let runs: Vec<_> = [20.0, 30.0, 40.0]
            .into_iter()
            .map(|phi| s.spawn(move || (phi, sand_ridge_angle(phi))))
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    });
    for w in angles.windows(2) {
        assert!(w[1].1 > w[0].1, "slopes do not grow with the friction angle: {angles:?}");
    }
    for &(phi, slope) in &angles {
        assert!((slope - phi).abs() <= 10.0, "φ = {phi}°: slope {slope}° ({angles:?})");
    }
}

/// Squeezes an 8³-cell elastic block (E = 1e4) between the floor and a slip piston moving down at
/// 0.2 m/s until its height has dropped by 20%; returns the mean det F then.
fn squeezed_volume(poisson_ratio: f32) -> f64 {
    let mat = Material::new(Model::FixedCorotated, 1e4, poisson_ratio, 1000.0);
    let dx = 1.0 / 32.0;
    let mut sim = Sim::cube(32, dx, cfl_dt(dx, &mat), mat);
    sim.add_box(Vec3::new(12.0, 12.0, 3.0), Vec3::new(20.0, 20.0, 11.0), 2, 0);
    let piston = GridBoundary::half_space(Vec3::new(0.0, 0.0, 12.0 * dx), -Vec3::Z, Surface::Slip)
        .moving(Vec3::new(0.0, 0.0, -0.2));
    sim.params.grid_boundaries.push(piston);
    let h0 = z_extent(&sim.p().x);
    let mut strain = 0.0;
    while strain < 0.2 {
        sim.run(10);
        strain = 1.0 - z_extent(&sim.p().x) / h0;
        assert!(sim.state.time < 1.0, "the piston never compressed the block: strain {strain}");
    }
    let p = sim.p();
    p.f.iter().map(|f| f.determinant() as f64).sum::<f64>() / p.len() as f64
}

#[test]
fn nearly_incompressible_block_keeps_its_volume_and_a_compressible_one_does_not() {
    // Expectation (paper Fig. 7): compressed by 20% between slip surfaces, a block with ν = 0.49
    // bulges sideways and keeps its volume, J = det F ≈ 1 − 0.2 (1 − 2ν) ≈ 1; with ν = 0.1 it
    // loses volume, J ≈ 0.84 in small-strain theory. Measured at 21% strain: J = 0.994 and 0.809.
    let incompressible = squeezed_volume(0.49);
    assert!((incompressible - 1.0).abs() < 0.03, "ν = 0.49: mean det F = {incompressible}");
    let compressible = squeezed_volume(0.1);
    assert!(compressible < 0.9, "ν = 0.1: mean det F = {compressible}");
}

/// A Fibonacci sphere of `n` points.
fn fibonacci_sphere(n: usize, center: Vec3, radius: f32) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - z * z).sqrt();
            let t = golden * i as f32;
            center + radius * Vec3::new(r * t.cos(), r * t.sin(), z)
        })
        .collect()
}

/// Drops a hollow spherical shell of flat Gaussians (radius 6 cells, 0.5 cells apart) on the
/// floor, with or without internal filling, and returns its height after settling relative to
/// its initial diameter.
fn shell_height(youngs_modulus: f32, filled: bool) -> f32 {
    let mat = Material::new(Model::FixedCorotated, youngs_modulus, 0.3, 1000.0);
    let dx = 1.0 / 32.0;
    let mut sim = Sim::cube(32, dx, cfl_dt(dx, &mat), mat);
    sim.params.gravity = Vec3::new(0.0, 0.0, -G);
    // Grid damping of 10 /s, whatever the step, settles the ball within the run.
    sim.params.grid_velocity_damping = (-10.0 * sim.params.dt).exp();
    let (radius, spacing) = (6.0 * dx, 0.5 * dx);
    let count = (4.0 * std::f32::consts::PI * radius * radius / (spacing * spacing)) as usize;
    let center = Vec3::new(16.0 * dx, 16.0 * dx, 3.5 * dx + radius);
    let shell = fibonacci_sphere(count, center, radius);
    // Flat disks tangent to the sphere: σ = 0.5 dx along the surface, 0.25 dx across it.
    let covariances: Vec<Covariance> = shell
        .iter()
        .map(|p| {
            let n = (*p - center).normalize();
            let t = n.any_orthonormal_vector();
            let frame = Mat3::from_cols(t, n.cross(t), n);
            Covariance::from_scale_rotation(Vec3::new(spacing, spacing, 0.5 * spacing), frame)
        })
        .collect();
    let mut points = shell.clone();
    if filled {
        // The official defaults but for the cell size: half a grid cell, 8 particles per cell.
        let options = FillOptions {
            grid_resolution: GridResolution::CellSize(0.5 * dx),
            ..Default::default()
        };
        let f = fill::fill(&shell, &covariances, &vec![0.9; count], &options).unwrap();
        // The interior is (4/3)π 12³ ≈ 7200 fill cells; the shell's own cells take some of it.
        assert!(f.interior > 5000, "filling found only {} interior particles", f.interior);
        points.extend_from_slice(&f.positions);
    }
    sim.add_points(&points, 0);
    let h0 = z_extent(&shell);
    // 0.8 s: four times the fall time √(2R/g) of the shell's top.
    sim.run((0.8 / sim.params.dt).round() as usize);
    z_extent(&sim.positions_by_id()[..count]) / h0
}

#[test]
fn filling_keeps_a_hollow_shell_standing_and_a_stiffer_ball_sags_less() {
    // Expectation (paper Fig. 6): a soft shell (E = 3e4) without interior collapses under its
    // weight (below half its height); filled, it stands (≥ 80%); and a filled ball of E = 1e5 sags
    // less than the one of E = 3e4. Measured: 0.37 hollow, 0.87 filled, 0.94 stiffer.
    let hollow = shell_height(3e4, false);
    assert!(hollow < 0.5, "the hollow shell kept {hollow} of its height");
    let filled = shell_height(3e4, true);
    assert!(filled >= 0.8, "the filled shell kept only {filled} of its height");
    let stiffer = shell_height(1e5, true);
    assert!(stiffer > filled, "E = 1e5 kept {stiffer}, E = 3e4 kept {filled}");
}

/// One material of every model, with the product's defaults for the model parameters.
fn every_model() -> Vec<(&'static str, Material)> {
    let m = |model| Material::new(model, 1e5, 0.3, 1000.0);
    vec![
        ("elastic", m(Model::FixedCorotated)),
        ("neo-Hookean", m(Model::NeoHookean)),
        ("metal", m(Model::METAL)),
        ("sand", m(Model::SAND)),
        ("foam", m(Model::FOAM)),
        ("paste", m(Model::PASTE)),
        ("snow", Material::stomakhin_snow()),
        ("plasticine", m(Model::PLASTICINE)),
        ("water", m(Model::WATER)),
    ]
}

#[test]
fn inelastic_models_conserve_mass_and_momenta_in_free_flight() {
    // The solver tests cover an elastic ball; this covers the plastic return mappings and the
    // fluid, which must keep τ symmetric. Expectation, with no gravity and no boundaries: masses
    // exact, linear momentum constant to 1e-5 and APIC angular momentum to 1e-3 (relative) over
    // 1000 substeps. Measured: worst linear 2.1e-6 (plasticine), worst angular 2.0e-6 (water).
    let dx = 1.0 / 24.0;
    let (center, radius) = (Vec3::splat(12.0 * dx), 3.0 * dx);
    let (drift, omega) = (Vec3::new(0.05, -0.03, 0.02), Vec3::new(0.3, -0.5, 0.8));
    // A stretch along x and a squeeze along y, so the elastic and plastic forces work too.
    let squeeze = Mat3::from_diagonal(Vec3::new(2.0, -2.0, 1.0));
    let norm = |a: [f64; 3]| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let diff = |a: [f64; 3], b: [f64; 3]| norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
    for (name, mat) in every_model().into_iter().skip(1) {
        let dt = cfl_dt(dx, &mat);
        // Dry sand cannot hold together: its grains fly apart, so it gets a gentler stretch.
        let squeeze =
            if matches!(mat.model, Model::DruckerPrager { .. }) { 0.5 * squeeze } else { squeeze };
        let mut sim = Sim::cube(24, dx, dt, mat);
        sim.params.grid_boundaries.clear();
        let h = 0.5 * dx;
        for i in -6..6 {
            for j in -6..6 {
                for k in -6..6 {
                    let r = h * (Vec3::new(i as f32, j as f32, k as f32) + 0.5);
                    if r.length() <= radius {
                        let v = drift + omega.cross(r) + squeeze * r;
                        sim.state.particles.push(center + r, v, h * h * h, 0, &mat);
                    }
                }
            }
        }
        let mass0: Vec<f32> = sim.p().mass.clone();
        let (m0, p0, l0) = (sim.p().total_mass(), sim.p().momentum(), sim.p().angular_momentum(dx));
        sim.run(1000);
        let p = sim.p();
        assert!(p.id.iter().zip(&p.mass).all(|(&id, &m)| m == mass0[id as usize]), "{name}");
        assert_eq!(p.total_mass(), m0, "{name}: total mass");
        let dp = diff(p.momentum(), p0) / norm(p0);
        assert!(dp <= 1e-5, "{name}: linear momentum changed by {dp} (relative)");
        let dl = diff(p.angular_momentum(dx), l0) / norm(l0);
        assert!(dl <= 1e-3, "{name}: angular momentum changed by {dl} (relative)");
        // The stretch drives the models with a plastic state past their yield, so their return
        // mappings were part of the motion.
        if matches!(
            mat.model,
            Model::DruckerPrager { .. } | Model::Snow { .. } | Model::Plasticine { .. }
        ) {
            let initial = PlasticState::initial(&mat);
            assert!(p.plastic.iter().any(|s| *s != initial), "{name}: never yielded");
        }
    }
}

#[test]
fn every_model_dropped_on_the_floor_stays_finite_and_inside_the_grid() {
    // Expectation: a 6³-cell cube of each model thrown at the floor at 2 m/s hits it, and for
    // 400 substeps every particle stays finite and inside the grid, never clamped.
    let dx = 1.0 / 24.0;
    for (name, mat) in every_model() {
        // The bound for the throw speed too; snow stiffens under compression, so it gets half.
        let margin = if matches!(mat.model, Model::Snow { .. }) { 0.5 } else { 1.0 };
        let dt = margin * 0.4 * dx / (mat.wave_speed() + 4.0);
        let mut sim = Sim::cube(24, dx, dt, mat);
        sim.params.gravity = Vec3::new(0.0, 0.0, -G);
        sim.add_box(Vec3::new(9.0, 9.0, 6.0), Vec3::new(15.0, 15.0, 12.0), 2, 0);
        for v in &mut sim.state.particles.v {
            *v = Vec3::new(0.5, 0.0, -2.0);
        }
        let mut lowest = f32::INFINITY;
        for _ in 0..40 {
            sim.run(10);
            lowest = sim.p().x.iter().map(|x| x.z).fold(lowest, f32::min);
        }
        let p = sim.p();
        let (lo, hi) = sim.params.grid.safe_bounds(0.0);
        assert!(p.x.iter().all(|x| x.cmpge(lo).all() && x.cmple(hi).all()), "{name}: left");
        assert!(p.v.iter().chain(&p.x).all(|v| v.is_finite()), "{name}: non-finite state");
        assert!(p.f.iter().all(|f| f.is_finite()), "{name}: non-finite F");
        // The cube starts 6 cells up; the walls stop it 2–4 cells above the domain's bottom.
        assert!(lowest < 4.0 * dx, "{name}: never reached the floor (lowest {lowest})");
    }
}

/// Hangs the bar of [`bar`] (E = 3e4) between two clamps under gravity with RPIC damping `r`
/// and returns the sag of its middle once it has settled.
fn clamped_bar_sag(rpic_damping: f32) -> f32 {
    let mut sim = bar(Model::FixedCorotated);
    let mat = Material::new(Model::FixedCorotated, 3e4, 0.3, 1000.0);
    sim.params.materials = vec![mat];
    for m in &mut sim.state.particles.mass {
        *m = mat.density * (sim.params.grid.dx / 2.0).powi(3);
    }
    sim.params.dt = cfl_dt(sim.dx(), &mat);
    sim.params.gravity = Vec3::new(0.0, 0.0, -G);
    sim.params.rpic_damping = rpic_damping;
    // Grid damping of 20 /s settles the bar within the run.
    sim.params.grid_velocity_damping = (-20.0 * sim.params.dt).exp();
    let dx = sim.dx();
    let clamp = Vec3::new(2.5, 4.0, 4.0) * dx;
    let b = &mut sim.params.grid_boundaries;
    b.push(GridBoundary::cuboid(Vec3::new(7.5, 16.0, 16.0) * dx, clamp, Vec3::ZERO));
    b.push(GridBoundary::cuboid(Vec3::new(24.5, 16.0, 16.0) * dx, clamp, Vec3::ZERO));
    let x0 = sim.positions_by_id();
    sim.run((1.5 / sim.params.dt).round() as usize);
    -mean_dz(&x0, &sim.positions_by_id(), 16.0 * dx, dx)
}

#[test]
fn rpic_damping_damps_the_transfer_not_the_material() {
    // Expectation: RPIC damping removes the affine transfer's shear modes; it must not change how
    // stiff the material is, so a clamped bar sags under gravity by the same amount with r = 0
    // and r = 0.5 (within 10%: the damped transfer dissipates differently while it settles).
    // Measured: 0.0457 m with r = 0 and with r = 0.5; when F followed the damped C the bar sagged
    // 0.0870 m with r = 0.5.
    let sag = clamped_bar_sag(0.0);
    let damped = clamped_bar_sag(0.5);
    assert!(sag > 0.01, "the bar sagged only {sag} m");
    assert!((damped / sag - 1.0).abs() < 0.1, "sag {damped} m with r = 0.5, {sag} m with r = 0");
}

#[test]
fn a_pic_ball_deforms_when_it_lands() {
    // Expectation: PIC (rpic_damping = −1) drops the affine transfer, not the deformation: a
    // jelly ball landing on the floor is compressed (J = det F below 1 somewhere). Measured:
    // min J 0.33; when F followed the damped C it stayed the identity (J = 1 exactly).
    let mat = Material::new(Model::FixedCorotated, 3e4, 0.3, 1000.0);
    let dx = 1.0 / 32.0;
    let mut sim = Sim::cube(32, dx, cfl_dt(dx, &mat), mat);
    sim.params.gravity = Vec3::new(0.0, 0.0, -G);
    sim.params.rpic_damping = -1.0;
    let (center, radius) = (Vec3::new(16.0, 16.0, 10.0) * dx, 5.0 * dx);
    let mut points = Vec::new();
    for i in 0..64 {
        for j in 0..64 {
            for k in 0..64 {
                let x = center + (Vec3::new(i as f32, j as f32, k as f32) - 31.5) * (dx / 6.0);
                if (x - center).length() < radius {
                    points.push(x);
                }
            }
        }
    }
    sim.add_points(&points, 0);
    let mut min_j = 1.0f32;
    // 0.4 s: the fall from 5 cells above the floor and the landing.
    for _ in 0..(0.4 / sim.params.dt).round() as usize {
        sim.run(1);
        let j = sim.p().f.iter().map(Mat3::determinant).fold(f32::INFINITY, f32::min);
        min_j = min_j.min(j);
    }
    assert!(min_j < 0.99, "det F stayed at least {min_j}: the ball did not deform");
}

#[test]
fn a_particle_clamped_into_the_grid_loses_its_outward_velocity() {
    // Expectation: without walls a falling block comes to rest on the grid's safe region, the
    // clamp removing the velocity that points out of it; it must not keep gaining speed under
    // gravity. Measured: 0.04 m/s after 1 s; when the clamp kept the velocity, 9.4 m/s.
    let mat = Material::new(Model::FixedCorotated, 3e4, 0.3, 1000.0);
    let dx = 1.0 / 32.0;
    let mut sim = Sim::cube(32, dx, cfl_dt(dx, &mat), mat);
    sim.params.grid_boundaries.clear();
    sim.params.gravity = Vec3::new(0.0, 0.0, -G);
    sim.add_box(Vec3::new(12.0, 12.0, 4.0), Vec3::new(20.0, 20.0, 8.0), 2, 0);
    let mut clamped = 0;
    for _ in 0..(1.0 / sim.params.dt).round() as usize {
        let s = fast::step(&mut sim.state, &sim.params, &mut sim.work);
        assert_eq!(s.non_finite, 0);
        clamped += s.clamped;
    }
    assert!(clamped > 0, "the block never reached the bottom of the grid");
    let fastest = sim.p().v.iter().map(|v| v.length()).fold(0.0f32, f32::max);
    assert!(fastest < 1.0, "a particle moves at {fastest} m/s after resting on the bottom");
}
