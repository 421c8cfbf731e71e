//! The explicit MLS-MPM substep (paper Eq. 4, Sec. 3.3; Hu et al. 2018), APIC transfers with
//! quadratic B-splines.
//!
//! The force enters P2G in the MLS form: (mv)_i += w_ip [m_p v_p + (m_p C_p − dt V⁰_p (4/dx²) τ_p)
//! (x_i − x_p)], and G2P uses C_p as the velocity gradient: F_trial = (I + dt C_p) F_E.

use glam::{Mat3, Vec3};

use super::Particles;
use super::boundary::{self, GridBoundary, ParticleBoundary};
use super::grid::{Grid, GridSpec, bspline_weights};
use super::material::{self, Material};

pub use super::fast::{Workspace, step};

/// Everything constant during a substep.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    pub grid: GridSpec,
    /// Substep length.
    pub dt: f32,
    pub gravity: Vec3,
    /// Grid velocities are multiplied by this every substep (1: no damping).
    pub grid_velocity_damping: f32,
    /// RPIC damping r of the C that P2G transfers: (1 − r) C + (r/2)(C − Cᵀ); r < 0 selects PIC
    /// (C = 0). F and the kinematics always use the undamped C.
    pub rpic_damping: f32,
    pub materials: Vec<Material>,
    pub grid_boundaries: Vec<GridBoundary>,
    pub particle_boundaries: Vec<ParticleBoundary>,
}

/// The simulation state: particles and the clock.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimState {
    pub particles: Particles,
    /// Simulated time.
    pub time: f64,
    /// Substeps taken.
    pub substep: u64,
}

/// What a substep observed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepStats {
    /// Particles moved back inside the grid's safe region this substep.
    pub clamped: usize,
    /// Largest particle speed after the substep.
    pub max_speed: f32,
    /// Particles whose velocity, affine matrix or deformation gradient is NaN or infinite after
    /// the substep (the fast solver counts them; the reference leaves 0).
    pub non_finite: usize,
    /// Whether the fast solver re-sorted the particles by grid block this substep.
    pub sorted: bool,
}

/// One substep, written plainly: the reference the fast solver is tested against.
pub fn step_reference(state: &mut SimState, params: &SimParams, grid: &mut Grid) -> StepStats {
    let spec = &params.grid;
    let dt = params.dt;
    let inv_dx = 1.0 / spec.dx;
    let p = &mut state.particles;
    let mut stats = StepStats::default();
    let time = state.time as f32;
    grid.clear();
    boundary::apply_particles(&params.particle_boundaries, p, time, dt);

    // Return mapping, stress, P2G.
    for i in 0..p.len() {
        let mat = &params.materials[p.material[i] as usize];
        p.f[i] = material::return_mapping(mat, p.f[i], &mut p.plastic[i], dt);
        let tau = material::kirchhoff_stress(mat, &p.f[i], &p.plastic[i]);
        // The transfer carries the RPIC-damped C; the stored C stays the velocity gradient.
        let c = rpic(p.c[i], params.rpic_damping);
        let affine = p.mass[i] * c - (dt * p.volume0[i] * 4.0 * inv_dx * inv_dx) * tau;
        let (base, fx) = spec.stencil(p.x[i]);
        let w = bspline_weights(fx);
        let mv = p.mass[i] * p.v[i];
        for a in 0..3 {
            for b in 0..3 {
                for c in 0..3 {
                    let weight = w[a].x * w[b].y * w[c].z;
                    let dpos = (Vec3::new(a as f32, b as f32, c as f32) - fx) * spec.dx;
                    let node = [
                        (base.x + a as i32) as usize,
                        (base.y + b as i32) as usize,
                        (base.z + c as i32) as usize,
                    ];
                    let idx = spec.index(node[0], node[1], node[2]);
                    grid.velocity[idx] += weight * (mv + affine * dpos);
                    grid.mass[idx] += weight * p.mass[i];
                }
            }
        }
    }

    // Grid update.
    for idx in 0..spec.node_count() {
        let m = grid.mass[idx];
        if m <= 0.0 {
            continue;
        }
        let mut v = grid.velocity[idx] / m + dt * params.gravity;
        v *= params.grid_velocity_damping;
        boundary::apply_grid(&params.grid_boundaries, spec, spec.node_of(idx), time, &mut v);
        grid.velocity[idx] = v;
    }

    // G2P, advection, F update.
    let (lo, hi) = spec.safe_bounds(0.0);
    for i in 0..p.len() {
        let (base, fx) = spec.stencil(p.x[i]);
        let w = bspline_weights(fx);
        let mut v = Vec3::ZERO;
        let mut cm = Mat3::ZERO;
        for a in 0..3 {
            for b in 0..3 {
                for c in 0..3 {
                    let weight = w[a].x * w[b].y * w[c].z;
                    let dpos = Vec3::new(a as f32, b as f32, c as f32) - fx;
                    let node = [
                        (base.x + a as i32) as usize,
                        (base.y + b as i32) as usize,
                        (base.z + c as i32) as usize,
                    ];
                    let gv = grid.velocity[spec.index(node[0], node[1], node[2])];
                    v += weight * gv;
                    cm += (4.0 * inv_dx * weight) * outer(gv, dpos);
                }
            }
        }
        // F and the kinematics use the undamped gradient; only the transfer is damped.
        p.c[i] = cm;
        p.f[i] = (Mat3::IDENTITY + dt * cm) * p.f[i];
        let x = p.x[i] + dt * v;
        let (lo, hi) = (lo, hi - Vec3::splat(1e-4 * spec.dx));
        let clamped = x.clamp(lo, hi);
        if clamped != x {
            stats.clamped += 1;
            v = without_outward_velocity(v, x, lo, hi);
        }
        p.v[i] = v;
        p.x[i] = clamped;
        stats.max_speed = stats.max_speed.max(v.length());
    }
    state.time += dt as f64;
    state.substep += 1;
    stats
}

/// A particle clamped back into the safe region `[lo, hi]` from `x` keeps no velocity that would
/// carry it out again: without this, a clamped particle keeps gaining speed (gravity, say) that
/// the grid never sees removed, and the clamp repeats every substep.
#[inline]
pub fn without_outward_velocity(v: Vec3, x: Vec3, lo: Vec3, hi: Vec3) -> Vec3 {
    let v = Vec3::select(x.cmplt(lo), v.max(Vec3::ZERO), v);
    Vec3::select(x.cmpgt(hi), v.min(Vec3::ZERO), v)
}

/// a bᵀ.
#[inline]
pub fn outer(a: Vec3, b: Vec3) -> Mat3 {
    Mat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// RPIC damping of the affine matrix (PhysGaussian's `rpic_damping`).
#[inline]
pub fn rpic(c: Mat3, r: f32) -> Mat3 {
    if r < -0.001 {
        Mat3::ZERO
    } else if r == 0.0 {
        c
    } else {
        (1.0 - r) * c + (0.5 * r) * (c - c.transpose())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::Model;
    use crate::physics::boundary::Surface;

    /// An elastic cube of `m³` particles at 8 per cell, the peers' standard problem.
    fn cube(m: usize, n_grid: usize, v0: Vec3) -> (SimState, SimParams) {
        let grid = GridSpec::cube(n_grid, 1.0);
        let mat = Material::new(Model::FixedCorotated, 1e5, 0.3, 1000.0);
        let h = 0.5 * grid.dx;
        let mut particles = Particles::default();
        let start = Vec3::splat(0.5) - Vec3::splat(m as f32 * h * 0.5);
        for i in 0..m {
            for j in 0..m {
                for k in 0..m {
                    let x = start + h * (Vec3::new(i as f32, j as f32, k as f32) + 0.5);
                    particles.push(x, v0, h * h * h, 0, &mat);
                }
            }
        }
        let params = SimParams {
            grid,
            dt: 1e-4,
            gravity: Vec3::new(0.0, 0.0, -9.8),
            grid_velocity_damping: 1.0,
            rpic_damping: 0.0,
            materials: vec![mat],
            grid_boundaries: vec![GridBoundary::Walls { thickness: 3, surface: Surface::Slip }],
            particle_boundaries: vec![],
        };
        (SimState { particles, time: 0.0, substep: 0 }, params)
    }

    #[test]
    fn free_fall_follows_the_parabola_and_keeps_mass() {
        let (mut state, mut params) = cube(8, 32, Vec3::new(0.3, 0.0, 0.5));
        params.grid_boundaries.clear();
        let mut grid = Grid::new(&params.grid);
        let m0 = state.particles.total_mass();
        let z0: f64 = state.particles.x.iter().map(|x| x.z as f64).sum::<f64>()
            / state.particles.len() as f64;
        let steps = 500;
        for _ in 0..steps {
            step_reference(&mut state, &params, &mut grid);
        }
        let t = steps as f64 * params.dt as f64;
        let z: f64 = state.particles.x.iter().map(|x| x.z as f64).sum::<f64>()
            / state.particles.len() as f64;
        let want = z0 + 0.5 * t - 0.5 * 9.8 * t * t;
        assert!((z - want).abs() < 1e-4, "z = {z}, want {want}");
        assert_eq!(state.particles.total_mass(), m0);
        let p = state.particles.momentum();
        let vz = p[2] / m0;
        assert!((vz - (0.5 - 9.8 * t)).abs() < 1e-4 * 9.8 * t + 1e-5, "vz {vz}");
        assert!((p[0] / m0 - 0.3).abs() < 1e-5, "vx {}", p[0] / m0);
    }

    #[test]
    fn elastic_cube_bounces_off_the_slip_floor_and_stays_inside() {
        let (mut state, params) = cube(10, 32, Vec3::new(0.0, 0.0, -3.0));
        let mut grid = Grid::new(&params.grid);
        let (mut clamped, mut lowest, mut rising) = (0, f32::INFINITY, false);
        for _ in 0..2000 {
            clamped += step_reference(&mut state, &params, &mut grid).clamped;
            let min_z = state.particles.x.iter().map(|x| x.z).fold(f32::INFINITY, f32::min);
            lowest = lowest.min(min_z);
            let vz = state.particles.momentum()[2];
            rising |= lowest < 0.2 && vz > 0.0;
        }
        // The slip floor is 3 nodes thick: the cube stops inside it, not below it.
        let dx = params.grid.dx;
        assert!(lowest > 1.5 * dx && lowest < 4.0 * dx, "lowest {lowest}");
        assert!(rising, "an elastic cube bounces");
        assert!(state.particles.v.iter().all(|v| v.is_finite()));
        assert_eq!(clamped, 0);
    }
}
