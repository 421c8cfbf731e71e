//! The Material Point Method over Gaussians (paper Sec. 3.2–3.6): particles, grid, materials,
//! boundary conditions and the explicit MLS-MPM substep.
//!
//! Pure: no files, no processes, no global state, and no knowledge of job specs or rendering.
//! Everything a substep needs is passed to it: `fast::step(&mut SimState, &SimParams, &mut
//! Workspace)`. A whole simulation runs a frame at a time behind the [`SimulationBackend`] trait,
//! whose CPU implementation is [`CpuSimulation`].

pub mod backend;
pub mod boundary;
pub mod clock;
pub mod cpu;
pub mod fast;
pub mod grid;
pub mod kinematics;
pub mod material;
pub mod simulation;
pub mod solver;

use glam::{Mat3, Vec3};

pub use backend::{
    BackendError, BackendInfo, DeformedGaussians, DeviceSeconds, FrameError, FrameOutput,
    SimulationBackend,
};
pub use cpu::CpuSimulation;
pub use grid::{Grid, GridSpec};
pub use material::{Material, Model, PlasticState};
pub use simulation::{FrameStats, IncrementalState, Kinematics, Simulation, Unstable};
pub use solver::{SimParams, SimState, StepStats, Workspace};

/// Particle state as a structure of arrays; index p is the same particle in every array.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Particles {
    /// Positions in simulation space.
    pub x: Vec<Vec3>,
    /// Velocities.
    pub v: Vec<Vec3>,
    /// APIC affine velocity matrices C: the velocity gradient ∇v of the last G2P, undamped. F
    /// and the incremental kinematics use it as it is; P2G transfers its RPIC-damped form
    /// (`SimParams::rpic_damping`).
    pub c: Vec<Mat3>,
    /// Elastic deformation gradients F_E (F = F_E F_P; the plastic part lives in `plastic`).
    pub f: Vec<Mat3>,
    /// Per-particle plastic state (yield stress, log J_P, ...).
    pub plastic: Vec<PlasticState>,
    /// Initial volumes V⁰.
    pub volume0: Vec<f32>,
    /// Masses m = ρ V⁰.
    pub mass: Vec<f32>,
    /// Index into `SimParams::materials`.
    pub material: Vec<u32>,
    /// Original index of each particle (its Gaussian): `solver::step` reorders all the arrays by
    /// grid block, and `id[p]` says where particle p started. `push` numbers particles in order.
    pub id: Vec<u32>,
}

impl Particles {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Appends a particle at rest with F = I.
    pub fn push(&mut self, x: Vec3, v: Vec3, volume0: f32, material: u32, mat: &Material) {
        self.id.push(self.x.len() as u32);
        self.x.push(x);
        self.v.push(v);
        self.c.push(Mat3::ZERO);
        self.f.push(Mat3::IDENTITY);
        self.plastic.push(PlasticState::initial(mat));
        self.volume0.push(volume0);
        self.mass.push(mat.density * volume0);
        self.material.push(material);
    }

    /// Total mass Σ m_p.
    pub fn total_mass(&self) -> f64 {
        self.mass.iter().map(|&m| m as f64).sum()
    }

    /// Total linear momentum Σ m_p v_p, in f64.
    pub fn momentum(&self) -> [f64; 3] {
        let mut p = [0.0f64; 3];
        for (m, v) in self.mass.iter().zip(&self.v) {
            for (pk, vk) in p.iter_mut().zip(v.to_array()) {
                *pk += *m as f64 * vk as f64;
            }
        }
        p
    }

    /// Total angular momentum about the origin, with the APIC contribution of C:
    /// L = Σ m_p (x_p × v_p + (dx²/4) ε : Cᵀ) for quadratic B-splines (Jiang et al. 2015).
    pub fn angular_momentum(&self, dx: f32) -> [f64; 3] {
        let d = (dx as f64) * (dx as f64) / 4.0;
        let mut l = [0.0f64; 3];
        for p in 0..self.len() {
            let m = self.mass[p] as f64;
            let x = self.x[p].as_dvec3();
            let v = self.v[p].as_dvec3();
            let c = self.c[p].as_dmat3();
            let xv = x.cross(v);
            // ε_ijk C_kj: the rotational part carried by the affine field.
            let s = glam::DVec3::new(
                c.y_axis.z - c.z_axis.y,
                c.z_axis.x - c.x_axis.z,
                c.x_axis.y - c.y_axis.x,
            );
            let total = xv + d * s;
            l[0] += m * total.x;
            l[1] += m * total.y;
            l[2] += m * total.z;
        }
        l
    }
}
