//! A running simulation: frames of substeps with the safety checks, and the Gaussians each frame
//! hands to the rasteriser (paper Sec. 3.5: deformed covariances and rotated SH directions).

use glam::{Mat3, Vec3};
use rayon::prelude::*;
use std::borrow::Cow;

use super::fast::{self, Workspace};
use super::kinematics;
use super::setup::Simulation;
use crate::scene::{Covariance, GaussianScene};
use crate::spec::physics::Kinematics;

/// Why a frame stopped: the simulation went unstable (exit 4).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unstable {
    #[error(
        "the simulation went unstable at frame {frame}, substep {substep}: {count} particles have \
         NaN or infinite state; lower `simulation.substep_dt` (or use \"auto\"), soften the material \
         or raise the grid resolution"
    )]
    NonFinite { frame: u32, substep: u64, count: usize },
    #[error(
        "the simulation ran away at frame {frame}, substep {substep}: a particle moves at {speed:.3} \
         m/s, more than a cell ({dx}) per substep of {dt:e} s; lower `simulation.substep_dt` or \
         `simulation.cfl`"
    )]
    Runaway { frame: u32, substep: u64, speed: f32, dx: f32, dt: f32 },
}

/// What a frame of substeps observed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameStats {
    pub substeps: u32,
    /// Particles clamped back into the grid's safe region during the frame.
    pub clamped: usize,
    pub max_speed: f32,
}

/// Per-particle state of the incremental kinematics (Eq. 10), indexed by particle id.
#[derive(Debug, Clone, PartialEq)]
pub struct IncrementalState {
    pub covariances: Vec<Covariance>,
    pub rotations: Vec<Mat3>,
}

impl Simulation {
    /// The incremental kinematics state at rest, when the spec asks for that mode.
    pub fn incremental_state(&self) -> Option<IncrementalState> {
        (self.kinematics == Kinematics::Incremental).then(|| IncrementalState {
            covariances: self.rest_covariances.clone(),
            rotations: vec![Mat3::IDENTITY; self.rest_covariances.len()],
        })
    }

    /// Runs the substeps of output frame `frame` (1-based: frame k ends at k·frame_dt).
    ///
    /// A frame that succeeds ends with [`fast::canonicalize`], so every frame boundary is a
    /// checkpoint boundary: a run resumed there from a copy of `self.state` with a fresh
    /// [`Workspace`] gives bit for bit the frames of the run that never stopped.
    pub fn advance_frame(
        &mut self,
        frame: u32,
        work: &mut Workspace,
        mut incremental: Option<&mut IncrementalState>,
    ) -> Result<FrameStats, Unstable> {
        let mut stats = FrameStats::default();
        let dx = self.params.grid.dx;
        let dt = self.params.dt;
        for _ in 0..self.clock.substeps_per_frame {
            let s = fast::step(&mut self.state, &self.params, work);
            stats.substeps += 1;
            stats.clamped += s.clamped;
            stats.max_speed = stats.max_speed.max(s.max_speed);
            let substep = self.state.substep;
            if s.non_finite > 0 {
                return Err(Unstable::NonFinite { frame, substep, count: s.non_finite });
            }
            if s.max_speed * dt > dx {
                return Err(Unstable::Runaway { frame, substep, speed: s.max_speed, dx, dt });
            }
            if let Some(inc) = incremental.as_deref_mut() {
                advance_incremental(inc, &self.state.particles, dt);
            }
        }
        // One sort per frame; it also restores the lazy sort's drift budget.
        fast::canonicalize(&mut self.state, &self.params, work);
        Ok(stats)
    }
}

fn advance_incremental(inc: &mut IncrementalState, particles: &super::Particles, dt: f32) {
    // Particle arrays are in solver order; the kinematic state is by id.
    let updates: Vec<(usize, Covariance, Mat3)> = (0..particles.len())
        .into_par_iter()
        .map(|p| {
            let id = particles.id[p] as usize;
            let c = &particles.c[p];
            let a = kinematics::advance_covariance(&inc.covariances[id], c, dt);
            let r = kinematics::advance_rotation(&inc.rotations[id], c, dt);
            (id, a, r)
        })
        .collect();
    for (id, a, r) in updates {
        inc.covariances[id] = a;
        inc.rotations[id] = r;
    }
}

/// The Gaussians of every frame in a fixed order — static ones first, then rendered particles by
/// id — with the parts that never change (colour, opacity, static geometry) built once.
#[derive(Debug, Clone)]
pub struct RenderLayout<'a> {
    pub sh_degree: u32,
    /// In slot order: the scene's own array when the slots are the scene's Gaussians in order
    /// (the common case: nothing static, dropped or filled), else a copy in slot order.
    pub sh: Cow<'a, [f32]>,
    pub opacities: Vec<f32>,
    /// Static Gaussians come first in these per-frame arrays and never change.
    pub positions: Vec<Vec3>,
    pub covariances: Vec<Covariance>,
    pub view_rotations: Vec<Mat3>,
    statics: usize,
    /// Slot of each particle id in the per-frame arrays, or `u32::MAX` when it is not rendered.
    slot_of_id: Vec<u32>,
}

impl<'a> RenderLayout<'a> {
    pub fn new(sim: &Simulation, scene: &'a GaussianScene) -> Self {
        let k = scene.sh_coeffs() * 3;
        let rendered_ids: Vec<usize> = (0..sim.source_gaussian.len())
            .filter(|&id| id < sim.gaussian_particles || sim.render_filled)
            .collect();
        let sources = sim
            .static_gaussians
            .iter()
            .copied()
            .chain(rendered_ids.iter().map(|&id| sim.source_gaussian[id]));
        let in_scene_order = sim.static_gaussians.is_empty()
            && rendered_ids.len() == scene.len()
            && rendered_ids.iter().enumerate().all(|(i, &id)| sim.source_gaussian[id] == i);
        let mut sh = Vec::new();
        if !in_scene_order {
            sh.reserve((sim.static_gaussians.len() + rendered_ids.len()) * k);
        }
        let mut opacities = Vec::new();
        for g in sources {
            if !in_scene_order {
                sh.extend_from_slice(scene.sh_of(g));
            }
            opacities.push(scene.opacity(g));
        }
        let sh = if in_scene_order { Cow::Borrowed(&scene.sh[..]) } else { Cow::Owned(sh) };
        let statics = sim.static_gaussians.len();
        let n = statics + rendered_ids.len();
        let mut positions = vec![Vec3::ZERO; n];
        let mut covariances = vec![Covariance::default(); n];
        for (slot, &g) in sim.static_gaussians.iter().enumerate() {
            positions[slot] = scene.positions[g];
            covariances[slot] = scene.covariance(g);
        }
        let mut slot_of_id = vec![u32::MAX; sim.source_gaussian.len()];
        for (i, &id) in rendered_ids.iter().enumerate() {
            slot_of_id[id] = (statics + i) as u32;
        }
        Self {
            sh_degree: scene.sh_degree,
            sh,
            opacities,
            positions,
            covariances,
            view_rotations: vec![Mat3::IDENTITY; n],
            statics,
            slot_of_id,
        }
    }

    /// Updates the particles' slots from the simulation's current state.
    pub fn update(&mut self, sim: &Simulation, incremental: Option<&IncrementalState>) {
        let p = &sim.state.particles;
        let t = &sim.transform;
        let computed: Vec<(usize, Vec3, Covariance, Mat3)> = (0..p.len())
            .into_par_iter()
            .filter_map(|i| {
                let id = p.id[i] as usize;
                let slot = *self.slot_of_id.get(id)?;
                if slot == u32::MAX {
                    return None;
                }
                let (a_sim, r_sim) = match incremental {
                    Some(inc) => (inc.covariances[id], inc.rotations[id]),
                    None => (
                        kinematics::deformed_covariance(&sim.rest_covariances[id], &p.f[i]),
                        kinematics::sh_rotation(&p.f[i]),
                    ),
                };
                let world = (
                    t.point_to_world(p.x[i]),
                    t.covariance_to_world(&a_sim),
                    t.rotation_to_world(&r_sim),
                );
                Some((slot as usize, world.0, world.1, world.2))
            })
            .collect();
        for (slot, x, a, r) in computed {
            self.positions[slot] = x;
            self.covariances[slot] = a;
            self.view_rotations[slot] = r;
        }
        debug_assert!(self.statics <= self.positions.len());
    }

    /// The particles' part of the per-frame arrays (positions, covariances, view rotations), in
    /// slot order: what the simulate stage records for each frame.
    pub fn particle_state(&self) -> (&[Vec3], &[Covariance], &[Mat3]) {
        let s = self.statics;
        (&self.positions[s..], &self.covariances[s..], &self.view_rotations[s..])
    }

    /// Sets the particles' part of the per-frame arrays from a recorded frame.
    pub fn set_particles(
        &mut self,
        positions: &[Vec3],
        covariances: &[Covariance],
        rotations: &[Mat3],
    ) -> Result<(), String> {
        let n = self.positions.len() - self.statics;
        if positions.len() != n || covariances.len() != n || rotations.len() != n {
            return Err(format!(
                "the recorded frame has {} Gaussians, this job renders {n} simulated ones; the \
                 simulation was made from other inputs",
                positions.len()
            ));
        }
        let s = self.statics;
        self.positions[s..].copy_from_slice(positions);
        self.covariances[s..].copy_from_slice(covariances);
        self.view_rotations[s..].copy_from_slice(rotations);
        Ok(())
    }

    /// RGBA of each simulated slot from its SH DC term and opacity (for point-cloud previews).
    pub fn particle_colours(&self) -> Vec<[u8; 4]> {
        let k = crate::scene::sh_coeffs_for_degree(self.sh_degree) * 3;
        (self.statics..self.positions.len())
            .map(|slot| {
                let dc = &self.sh[slot * k..slot * k + 3];
                let c = |v: f32| {
                    ((crate::render::sh::C0 * v + 0.5).clamp(0.0, 1.0) * 255.0).round() as u8
                };
                [
                    c(dc[0]),
                    c(dc[1]),
                    c(dc[2]),
                    (self.opacities[slot].clamp(0.0, 1.0) * 255.0).round() as u8,
                ]
            })
            .collect()
    }

    /// The rasteriser's input for the current frame.
    pub fn splat_input(&self) -> crate::render::SplatInput<'_> {
        crate::render::SplatInput {
            positions: &self.positions,
            covariances: &self.covariances,
            opacities: &self.opacities,
            sh_degree: self.sh_degree,
            sh: &self.sh,
            view_rotations: Some(&self.view_rotations),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::procedural::{Builtin, generate};

    /// The SH of every slot, copied through the particle-to-Gaussian map.
    fn sh_by_slot(sim: &Simulation, scene: &GaussianScene, layout: &RenderLayout) -> Vec<f32> {
        let mut gaussian_of_slot = vec![usize::MAX; layout.positions.len()];
        for (slot, &g) in sim.static_gaussians.iter().enumerate() {
            gaussian_of_slot[slot] = g;
        }
        for (id, &slot) in layout.slot_of_id.iter().enumerate() {
            if slot != u32::MAX {
                gaussian_of_slot[slot as usize] = sim.source_gaussian[id];
            }
        }
        gaussian_of_slot.iter().flat_map(|&g| scene.sh_of(g).to_vec()).collect()
    }

    fn layout_case(extra_scene_keys: &str) -> (bool, bool) {
        let text = format!(
            "[job]\nname = \"t\"\n[scene]\nbuiltin = \"ball\"\ncount = 400\nsh_degree = 2\n\
             {extra_scene_keys}\n[material]\nmodel = \"elastic\"\n[simulation]\n\
             grid_resolution = 16\n"
        );
        let spec = crate::spec::parse(&text, "t.toml").unwrap();
        let scene = generate(Builtin::Ball, 400, 2, 0);
        let sim = crate::physics::setup::build(&spec, &scene).unwrap();
        let layout = RenderLayout::new(&sim, &scene);
        let borrowed = matches!(layout.sh, Cow::Borrowed(_));
        (borrowed, layout.sh[..] == sh_by_slot(&sim, &scene, &layout)[..])
    }

    #[test]
    fn layout_sh_is_the_scenes_own_array_only_when_slots_are_in_scene_order() {
        // Everything simulated: no copy, and the scene's array is the slot order.
        assert_eq!(layout_case(""), (true, true));
        // Half the ball static: a copy in slot order (statics first).
        assert_eq!(
            layout_case("sim_region = [-10.0, 10.0, -10.0, 10.0, 0.0, 10.0]"),
            (false, true)
        );
    }
}
