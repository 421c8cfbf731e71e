//! The Gaussians of every frame of a simulated job, in a fixed slot order: static Gaussians
//! first, then the moving ones. What never changes (colour, opacity, the static geometry) is
//! built once; each frame only sets the moving slots' centres, covariances and SH rotations.

use std::borrow::Cow;

use glam::{Mat3, Vec3};

use super::rasterize::{InputKeys, SplatInput};
use crate::math::Covariance;
use crate::scene::GaussianScene;

/// A recorded frame does not fit this job's slots.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the recorded frame has {recorded} Gaussians, this job renders {expected} simulated ones; the \
     simulation was made from other inputs"
)]
pub struct SlotCountMismatch {
    pub recorded: usize,
    pub expected: usize,
}

/// Render inputs of a scene whose moving Gaussians change every frame.
#[derive(Debug, Clone)]
pub struct FrameSplats<'a> {
    pub sh_degree: u32,
    /// In slot order: the scene's own array when the slots are the scene's Gaussians in order
    /// (the common case: nothing static, dropped or filled), else a copy in slot order. Set
    /// once, like the opacities, so every frame's input carries the same appearance key.
    sh: Cow<'a, [f32]>,
    opacities: Vec<f32>,
    appearance_key: u64,
    /// Static Gaussians come first in these per-frame arrays and never change.
    pub positions: Vec<Vec3>,
    pub covariances: Vec<Covariance>,
    pub view_rotations: Vec<Mat3>,
    statics: usize,
}

impl<'a> FrameSplats<'a> {
    /// Slots for the scene Gaussians `static_gaussians` (rendered as they are) followed by one
    /// moving slot per entry of `sources`, which names the scene Gaussian whose colour and
    /// opacity that slot renders with. Moving slots start at the origin until set.
    pub fn new(scene: &'a GaussianScene, static_gaussians: &[u32], sources: &[u32]) -> Self {
        let k = scene.sh_coeffs() * 3;
        let slots = || static_gaussians.iter().chain(sources).map(|&g| g as usize);
        let in_scene_order = static_gaussians.is_empty()
            && sources.len() == scene.len()
            && sources.iter().enumerate().all(|(i, &g)| g as usize == i);
        let mut sh = Vec::new();
        if !in_scene_order {
            sh.reserve((static_gaussians.len() + sources.len()) * k);
        }
        let mut opacities = Vec::with_capacity(static_gaussians.len() + sources.len());
        for g in slots() {
            if !in_scene_order {
                sh.extend_from_slice(scene.sh_of(g));
            }
            opacities.push(scene.opacity(g));
        }
        let sh = if in_scene_order { Cow::Borrowed(&scene.sh[..]) } else { Cow::Owned(sh) };
        let statics = static_gaussians.len();
        let n = statics + sources.len();
        let mut positions = vec![Vec3::ZERO; n];
        let mut covariances = vec![Covariance::default(); n];
        for (slot, &g) in static_gaussians.iter().enumerate() {
            positions[slot] = scene.positions[g as usize];
            covariances[slot] = scene.covariance(g as usize);
        }
        Self {
            sh_degree: scene.sh_degree,
            sh,
            opacities,
            positions,
            covariances,
            view_rotations: vec![Mat3::IDENTITY; n],
            statics,
            appearance_key: InputKeys::fresh(),
        }
    }

    /// Number of moving slots.
    pub fn moving(&self) -> usize {
        self.positions.len() - self.statics
    }

    /// Sets the moving slots from a frame's world-space centres, covariances and SH rotations.
    pub fn set_moving(
        &mut self,
        positions: &[Vec3],
        covariances: &[Covariance],
        rotations: &[Mat3],
    ) -> Result<(), SlotCountMismatch> {
        let expected = self.moving();
        if positions.len() != expected
            || covariances.len() != expected
            || rotations.len() != expected
        {
            return Err(SlotCountMismatch { recorded: positions.len(), expected });
        }
        let s = self.statics;
        self.positions[s..].copy_from_slice(positions);
        self.covariances[s..].copy_from_slice(covariances);
        self.view_rotations[s..].copy_from_slice(rotations);
        Ok(())
    }

    /// The rasteriser's input for the current frame.
    pub fn input(&self) -> SplatInput<'_> {
        SplatInput {
            positions: &self.positions,
            covariances: &self.covariances,
            opacities: &self.opacities,
            sh_degree: self.sh_degree,
            sh: &self.sh,
            view_rotations: Some(&self.view_rotations),
            // The geometry changes every frame.
            keys: InputKeys { appearance: Some(self.appearance_key), geometry: None },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::procedural::{Builtin, generate};

    #[test]
    fn sh_is_the_scenes_own_array_only_when_slots_are_in_scene_order() {
        let scene = generate(Builtin::Ball, 50, 2, 0);
        let all: Vec<u32> = (0..50).collect();
        let splats = FrameSplats::new(&scene, &[], &all);
        assert!(matches!(splats.sh, Cow::Borrowed(_)));
        // Half static, the moving half reversed: a copy in slot order, statics first.
        let statics: Vec<u32> = (0..25).collect();
        let moving: Vec<u32> = (25..50).rev().collect();
        let splats = FrameSplats::new(&scene, &statics, &moving);
        assert!(matches!(splats.sh, Cow::Owned(_)));
        let expected: Vec<f32> =
            statics.iter().chain(&moving).flat_map(|&g| scene.sh_of(g as usize).to_vec()).collect();
        assert_eq!(splats.sh[..], expected[..]);
        assert_eq!(splats.opacities[30], scene.opacity(moving[5] as usize));
        assert_eq!(splats.positions[3], scene.positions[3]);
        assert_eq!(splats.moving(), 25);
    }

    #[test]
    fn a_frame_of_the_wrong_size_is_refused() {
        let scene = generate(Builtin::Ball, 10, 0, 0);
        let mut splats = FrameSplats::new(&scene, &[0, 1], &[2, 3, 4]);
        let x = vec![Vec3::ONE; 4];
        let a = vec![Covariance::default(); 4];
        let r = vec![Mat3::IDENTITY; 4];
        let e = splats.set_moving(&x, &a, &r).unwrap_err();
        assert_eq!(e, SlotCountMismatch { recorded: 4, expected: 3 });
        splats.set_moving(&x[..3], &a[..3], &r[..3]).unwrap();
        assert_eq!(splats.input().positions[2], Vec3::ONE);
        assert_eq!(splats.input().positions[0], scene.positions[0]);
    }
}
