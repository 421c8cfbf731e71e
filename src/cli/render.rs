//! The render stage: every frame (or a range) into `frames/NNNNN.png`.
//!
//! A static job renders the scene as it is; a simulated job reads each frame's Gaussians from the
//! simulate stage's MCAP segments. `frames/INPUTS` holds the inputs hash the frames were rendered
//! from; frames from the same inputs are kept, so a render can be resumed or split into ranges.

use std::fs;

use glam::{Mat3, Vec3};

use super::args::GlobalArgs;
use super::exit::{Exit, Failure, WithExit};
use super::job::PreparedJob;
use super::output::{OutputLayout, write_file};
use super::progress::Progress;
use crate::checkpoint;
use crate::physics::setup;
use crate::physics::simulation::RenderLayout;
use crate::render::{RenderOptions, SceneSplats, SplatInput, rasterize};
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

/// Makes `frames/` hold only frames of these inputs (unless `fresh`, then none).
fn prepare_frames_dir(
    job: &PreparedJob,
    layout: &OutputLayout,
    fresh: bool,
) -> Result<(), Failure> {
    let stamp = layout.frames_dir.join("INPUTS");
    let previous = fs::read_to_string(&stamp).unwrap_or_default();
    if fresh || previous.trim() != job.inputs_hash {
        fs::remove_dir_all(&layout.frames_dir).ok();
        fs::create_dir_all(&layout.frames_dir).exit(Exit::Transient)?;
        write_file(&stamp, job.inputs_hash.as_bytes())?;
    }
    Ok(())
}

/// Renders the frames of `range` (inclusive; default all) that are not on disk yet.
pub fn render_stage(
    job: &PreparedJob,
    layout: &OutputLayout,
    range: Option<(u32, u32)>,
    fresh: bool,
    global: &GlobalArgs,
) -> Result<u32, Failure> {
    let spec = &job.spec;
    let frames = spec.output.frames;
    let (first, last) = range.unwrap_or((0, frames - 1));
    if last >= frames {
        return Err(Failure::spec(anyhow::anyhow!(
            "--frames {first}-{last}: the job has frames 0..={}",
            frames - 1
        )));
    }
    prepare_frames_dir(job, layout, fresh)?;
    let options = render_options(spec);
    let todo: Vec<u32> = (first..=last)
        .filter(|&f| !layout.frames_dir.join(video::frame_file_name(f)).exists())
        .collect();
    if todo.is_empty() {
        tracing::info!("frames {first}..={last} were already rendered from the same inputs");
        return Ok(0);
    }
    let mut progress = Progress::new(global.progress, "render", todo.len() as u64);
    let mut source = FrameSource::new(job, layout)?;
    for (done, &frame) in todo.iter().enumerate() {
        let camera = job.camera_path.camera_at(frame, frames, spec.output.fps as f32);
        let image = rasterize(&source.input(frame)?, &camera, &options);
        write_file(
            &layout.frames_dir.join(video::frame_file_name(frame)),
            &image.encode_png(false),
        )?;
        progress.set(done as u64 + 1);
    }
    let secs = progress.elapsed();
    drop(progress);
    tracing::info!(
        "rendered {} frames in {secs:.2} s ({:.3} s per frame)",
        todo.len(),
        secs / todo.len() as f64
    );
    Ok(todo.len() as u32)
}

/// Where a frame's Gaussians come from.
enum FrameSource<'a> {
    Static(SceneSplats<'a>),
    Simulated { layout: RenderLayout<'a>, sim_dir: std::path::PathBuf },
}

impl<'a> FrameSource<'a> {
    fn new(job: &'a PreparedJob, out: &OutputLayout) -> Result<Self, Failure> {
        if job.spec.material.is_none() {
            return Ok(Self::Static(SceneSplats::new(&job.scene)));
        }
        // The set-up is deterministic, so it gives the simulate stage's particle-to-Gaussian map.
        let sim = setup::build(&job.spec, &job.scene).map_err(Failure::spec)?;
        Ok(Self::Simulated {
            layout: RenderLayout::new(&sim, &job.scene),
            sim_dir: out.sim_dir.clone(),
        })
    }

    fn input(&mut self, frame: u32) -> Result<SplatInput<'_>, Failure> {
        match self {
            Self::Static(splats) => Ok(splats.input()),
            Self::Simulated { layout, sim_dir } => {
                let state = checkpoint::read_frame(sim_dir, frame).map_err(|e| {
                    Failure::new(
                        Exit::Transient,
                        anyhow::anyhow!(
                            "frame {frame} is not available from the simulate stage: {e}"
                        ),
                    )
                })?;
                let rotations: Vec<Mat3> =
                    state.rotations.iter().map(|q| Mat3::from_quat(*q)).collect();
                layout.set_particles(&state.positions, &state.covariances, &rotations).map_err(
                    |e| {
                        Failure::new(
                            Exit::Transient,
                            anyhow::anyhow!("frame {frame} in `{}`: {e}", sim_dir.display()),
                        )
                    },
                )?;
                Ok(layout.splat_input())
            }
        }
    }
}
