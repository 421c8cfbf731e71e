//! The render stage: every frame (or a range) into `frames/NNNNN.png`.
//!
//! A static job renders the scene as it is; a simulated job reads each frame's Gaussians from the
//! simulate stage's MCAP segments and the Gaussian map in `sim/`, so it never prepares the scene,
//! fills it or sets the simulation up again. `frames/INPUTS` holds the inputs hash the frames were
//! rendered from; frames from the same inputs are kept, so a render can be resumed or split into
//! ranges.

use std::path::PathBuf;
use std::time::Instant;

use glam::{Mat3, Vec3};

use super::error::JobError;
use super::inputs::JobInputs;
use super::output::{OutputLayout, stamp_folder, stamped_with, write_file};
use super::progress::Progress;
use crate::backend::BackendInfo;
use crate::checkpoint;
use crate::render::{FrameSplats, RenderOptions, Renderer, SceneSplats, SplatInput};
use crate::scene::prepare::SimTransform;
use crate::spec::JobSpec;
use crate::video;

/// Rasteriser settings of a spec.
pub fn render_options(spec: &JobSpec) -> RenderOptions {
    RenderOptions {
        background: Vec3::from(spec.render.background),
        near_plane: spec.render.near_plane,
        max_sh_degree: spec.render.sh_degree,
    }
}

/// What a render stage did.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutcome {
    /// Frames rendered by this run (0 when every asked-for frame was on disk).
    pub rendered: u32,
    /// Whether every frame of the job is on disk now.
    pub complete: bool,
    pub info: BackendInfo,
}

/// Renders the frames of `range` (inclusive; default all) that are not on disk yet.
pub fn render_stage(
    inputs: &JobInputs,
    layout: &OutputLayout,
    renderer: &mut dyn Renderer,
    range: Option<(u32, u32)>,
    fresh: bool,
    progress: &mut dyn Progress,
) -> Result<RenderOutcome, JobError> {
    let spec = &inputs.spec;
    let frames = spec.output.frames;
    let (first, last) = range.unwrap_or((0, frames - 1));
    if last >= frames {
        return Err(JobError::FrameRange { first, last, frames });
    }
    stamp_folder(&layout.frames_dir, &inputs.inputs_hash, fresh)?;
    let options = render_options(spec);
    let info = renderer.info();
    let todo: Vec<u32> = (first..=last)
        .filter(|&f| !layout.frames_dir.join(video::frame_file_name(f)).exists())
        .collect();
    let complete = |layout: &OutputLayout| {
        (0..frames).all(|f| layout.frames_dir.join(video::frame_file_name(f)).exists())
    };
    if todo.is_empty() {
        tracing::info!("frames {first}..={last} were already rendered from the same inputs");
        return Ok(RenderOutcome { rendered: 0, complete: complete(layout), info });
    }
    let mut source = FrameSource::new(inputs, layout)?;
    let camera_path = inputs.camera_path(source.sim_transform())?;
    progress.begin("render", todo.len() as u64, 0);
    let started = Instant::now();
    for (done, &frame) in todo.iter().enumerate() {
        let camera = camera_path.camera_at(frame, frames, spec.output.fps as f32);
        let (image, _) = renderer.render(&source.input(frame)?, &camera, &options)?;
        write_file(
            &layout.frames_dir.join(video::frame_file_name(frame)),
            &image.encode_png(false),
        )?;
        progress.set(done as u64 + 1);
    }
    progress.end();
    let secs = started.elapsed().as_secs_f64();
    tracing::info!(
        "rendered {} frames in {secs:.2} s ({:.3} s per frame)",
        todo.len(),
        secs / todo.len() as f64
    );
    Ok(RenderOutcome { rendered: todo.len() as u32, complete: complete(layout), info })
}

/// Where a frame's Gaussians come from.
enum FrameSource<'a> {
    Static(SceneSplats<'a>),
    Simulated { splats: Box<FrameSplats<'a>>, transform: SimTransform, sim_dir: PathBuf },
}

impl<'a> FrameSource<'a> {
    fn new(inputs: &'a JobInputs, layout: &OutputLayout) -> Result<Self, JobError> {
        if !inputs.simulated() {
            return Ok(Self::Static(SceneSplats::new(&inputs.scene)));
        }
        // The simulation must be this job's: a spec or scene changed since simulate would
        // otherwise be rendered with the old motion.
        if !stamped_with(&layout.sim_dir, &inputs.inputs_hash) {
            return Err(JobError::NotSimulated { dir: layout.sim_dir.clone() });
        }
        let map = checkpoint::read_gaussian_map(&layout.sim_dir)?;
        if map.scene_gaussians != inputs.scene.len() as u64
            || map
                .static_gaussians
                .iter()
                .chain(&map.sources)
                .any(|&g| g as usize >= inputs.scene.len())
        {
            return Err(JobError::MapMismatch {
                path: checkpoint::map_path(&layout.sim_dir),
                recorded: map.scene_gaussians,
                loaded: inputs.scene.len(),
            });
        }
        let splats = FrameSplats::new(&inputs.scene, &map.static_gaussians, &map.sources);
        let sim_dir = layout.sim_dir.clone();
        Ok(Self::Simulated { splats: Box::new(splats), transform: map.transform, sim_dir })
    }

    fn sim_transform(&self) -> Option<&SimTransform> {
        match self {
            Self::Static(_) => None,
            Self::Simulated { transform, .. } => Some(transform),
        }
    }

    fn input(&mut self, frame: u32) -> Result<SplatInput<'_>, JobError> {
        match self {
            Self::Static(splats) => Ok(splats.input()),
            Self::Simulated { splats, sim_dir, .. } => {
                let state = checkpoint::read_frame(sim_dir, frame)
                    .map_err(|source| JobError::FrameUnavailable { frame, source })?;
                let rotations: Vec<Mat3> =
                    state.rotations.iter().map(|q| Mat3::from_quat(*q)).collect();
                splats.set_moving(&state.positions, &state.covariances, &rotations).map_err(
                    |source| JobError::FrameMismatch { frame, dir: sim_dir.clone(), source },
                )?;
                Ok(splats.input())
            }
        }
    }
}
