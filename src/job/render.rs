//! The render stage: every frame (or a range) into `frames/NNNNN.png`.
//!
//! A static job renders the scene as it is; a simulated job reads each frame's Gaussians from the
//! simulate stage's MCAP segments and the Gaussian map in `sim/`, so it never prepares the scene,
//! fills it or sets the simulation up again. `frames/INPUTS` holds the inputs hash the frames were
//! rendered from; frames from the same inputs are kept, so a render can be resumed or split into
//! ranges.

use std::borrow::Cow;
use std::path::PathBuf;
use std::time::Instant;

use glam::{Mat3, Vec3};

use super::error::JobError;
use super::inputs::JobInputs;
use super::output::{OutputLayout, stamp_folder, stamped_with, write_file};
use super::progress::Progress;
use super::setup::SetupError;
use crate::backend::{BackendInfo, DeviceSeconds};
use crate::checkpoint::{self, GaussianMap, Owner};
use crate::render::{
    CheckerGround, FrameSplats, RenderOptions, Renderer, SceneSplats, ScreenFilter, SplatInput,
};
use crate::scene::GaussianScene;
use crate::scene::prepare::SimTransform;
use crate::spec::{self, JobSpec};
use crate::video;

/// Rasteriser settings of a spec.
pub fn render_options(spec: &JobSpec) -> RenderOptions {
    RenderOptions {
        background: Vec3::from(spec.render.background),
        near_plane: spec.render.near_plane,
        max_sh_degree: spec.render.sh_degree,
        filter: ScreenFilter {
            dilation: spec.render.dilation,
            antialiased: spec.render.antialiased,
        },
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
    let map = recorded_map(inputs, layout)?;
    let transform = map.as_ref().map(|m| m.transform);
    let ground = ground_gaussians(inputs, transform.as_ref())?;
    let scene = with_ground(&inputs.scene, ground.as_ref());
    let mut source = FrameSource::new(&scene, map, layout, &inputs.inputs_hash);
    let camera_path = inputs.camera_path(transform.as_ref())?;
    progress.begin("render", todo.len() as u64, 0);
    let started = Instant::now();
    let times = render_frames(&todo, &mut source, renderer, &options, layout, progress, |frame| {
        camera_path.camera_at(frame, frames, spec.output.fps as f32)
    })?;
    progress.end();
    let secs = started.elapsed().as_secs_f64();
    // A GPU's own account of its rendering time, from timestamps between its commands.
    let device = DeviceSeconds::log_note(renderer.device_seconds(), "images");
    tracing::info!(
        "rendered {} frames in {secs:.2} s ({:.3} s per frame; reading frames took {:.2} s on \
         {} of their own, rendering {:.2} s{device}, PNG encoding and writing {:.2} s on {})",
        todo.len(),
        secs / todo.len() as f64,
        times.reading,
        super::ahead::threads_text(times.readers),
        times.rendering,
        times.encoding,
        super::ahead::threads_text(times.encoders)
    );
    Ok(RenderOutcome { rendered: todo.len() as u32, complete: complete(layout), info })
}

/// Seconds each part of the render stage spent, summed over the frames (they overlap).
#[derive(Debug, Clone, Copy, Default)]
struct StageTimes {
    reading: f64,
    /// Threads that read frames, and that encode PNGs.
    readers: usize,
    encoders: usize,
    rendering: f64,
    encoding: f64,
}

/// Frames waiting between two parts of the pipeline: enough to keep each part busy, few
/// enough to bound the memory a large scene's frames take.
const PIPELINE_DEPTH: usize = 2;

/// Renders `todo` in order on this thread, while a reader thread reads the next frames'
/// Gaussians from `sim/` and encoder threads turn finished images into PNG files, so the
/// renderer (a GPU's, above all) never waits for the disk or the encoder. Frames are written
/// atomically and independently: a stage stopped at any point leaves only whole frames.
fn render_frames(
    todo: &[u32],
    source: &mut FrameSource<'_>,
    renderer: &mut dyn Renderer,
    options: &RenderOptions,
    layout: &OutputLayout,
    progress: &mut dyn Progress,
    camera_at: impl Fn(u32) -> crate::render::Camera,
) -> Result<StageTimes, JobError> {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::mpsc::sync_channel;
    use std::sync::{Arc, Mutex};

    let threads = super::ahead::file_threads();
    let read = source.reader();
    let written = AtomicU64::new(0);
    let encode_nanos = AtomicU64::new(0);
    let mut times = StageTimes::default();
    std::thread::scope(|scope| -> Result<StageTimes, JobError> {
        // Frames to encode; a failed write closes the encoders' end, which stops the renderer.
        let (image_tx, image_rx) = sync_channel::<(u32, crate::render::Image8)>(PIPELINE_DEPTH);
        let image_rx = Arc::new(Mutex::new(image_rx));
        let frames_dir = &layout.frames_dir;
        let encoder_threads: Vec<_> = (0..threads)
            .map(|_| {
                let rx = image_rx.clone();
                let (written, encode_nanos) = (&written, &encode_nanos);
                scope.spawn(move || -> Result<(), JobError> {
                    loop {
                        let next = rx.lock().unwrap_or_else(|p| p.into_inner()).recv();
                        let Ok((frame, image)) = next else { return Ok(()) };
                        let start = Instant::now();
                        let path = frames_dir.join(video::frame_file_name(frame));
                        write_file(&path, &image.encode_png(false))?;
                        let nanos = start.elapsed().as_nanos() as u64;
                        encode_nanos.fetch_add(nanos, Ordering::Relaxed);
                        written.fetch_add(1, Ordering::Relaxed);
                    }
                })
            })
            .collect();
        drop(image_rx);

        // Recorded frames, read ahead on their own threads and taken in order (simulated
        // jobs only): decompressing a frame of a million Gaussians takes longer than a GPU
        // takes to draw it.
        let mut ahead = read
            .as_ref()
            .map(|read| super::ahead::in_order(scope, todo, threads, PIPELINE_DEPTH - 1, read));
        times.readers = ahead.as_ref().map_or(0, |a| a.threads());
        times.encoders = threads;

        let mut outcome = Ok(());
        for &frame in todo {
            let recorded = match ahead.as_mut() {
                Some(ahead) => match ahead.next() {
                    Some((recorded, secs)) => {
                        times.reading += secs;
                        match recorded {
                            Ok(r) => Some(r),
                            Err(e) => {
                                outcome = Err(e);
                                break;
                            }
                        }
                    }
                    None => break,
                },
                None => None,
            };
            let start = Instant::now();
            let rendered = source
                .input(frame, recorded)
                .and_then(|input| Ok(renderer.render8(&input, &camera_at(frame), options)?));
            times.rendering += start.elapsed().as_secs_f64();
            match rendered {
                Ok((image, _)) => {
                    if image_tx.send((frame, image)).is_err() {
                        break; // an encoder failed: its error is reported below
                    }
                }
                Err(e) => {
                    outcome = Err(e);
                    break;
                }
            }
            progress.set(written.load(Ordering::Relaxed));
        }
        drop(image_tx);
        drop(ahead);
        for t in encoder_threads {
            match t.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => outcome = outcome.and(Err(e)),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        progress.set(written.load(Ordering::Relaxed));
        times.encoding = encode_nanos.load(Ordering::Relaxed) as f64 * 1e-9;
        outcome.map(|()| times)
    })
}

/// The ground a spec draws, in simulation space; `None` without `[render.ground]`.
pub fn checker_ground(spec: &JobSpec) -> Option<CheckerGround> {
    let g = spec.render.ground.as_ref()?;
    // A loaded spec has these filled in; the defaults only stand in for a spec built in code.
    let d = spec::resolve::ground_defaults(spec);
    Some(CheckerGround {
        colors: g.colors.map(Vec3::from),
        tile_size: g.tile_size.unwrap_or(d.tile_size),
        extent: g.extent.unwrap_or(d.extent),
        height: g.height.unwrap_or(d.height),
        splats_per_tile: g.splats_per_tile,
    })
}

/// The ground's Gaussians in the scene's world frame, placed with `transform` (the one the
/// simulate stage recorded) or, for a job without simulation, with the transform its `[scene]`
/// preparation gives; `None` when the spec draws no ground.
pub fn ground_gaussians(
    inputs: &JobInputs,
    transform: Option<&SimTransform>,
) -> Result<Option<GaussianScene>, JobError> {
    let Some(ground) = checker_ground(&inputs.spec) else { return Ok(None) };
    let transform = match transform {
        Some(t) => *t,
        None => inputs.sim_transform().map_err(|e| JobError::Setup(SetupError::Prepare(e)))?,
    };
    Ok(Some(ground.gaussians(&transform, inputs.scene.sh_degree)))
}

/// The Gaussians frames draw from: the scene's own, followed by the ground's when there is one.
/// Without a ground it is the scene itself, so such frames are rendered exactly as before the
/// ground existed.
pub fn with_ground<'a>(
    scene: &'a GaussianScene,
    ground: Option<&GaussianScene>,
) -> Cow<'a, GaussianScene> {
    let Some(ground) = ground else { return Cow::Borrowed(scene) };
    let mut all = scene.clone();
    all.positions.extend_from_slice(&ground.positions);
    if let Some(normals) = all.normals.as_mut() {
        normals.resize(normals.len() + ground.len(), Vec3::ZERO);
    }
    all.sh.extend_from_slice(&ground.sh);
    all.opacity_logits.extend_from_slice(&ground.opacity_logits);
    all.log_scales.extend_from_slice(&ground.log_scales);
    all.rotations.extend_from_slice(&ground.rotations);
    Cow::Owned(all)
}

/// The Gaussian map of a simulated job's `sim/`, checked against its inputs; `None` for a job
/// without simulation.
fn recorded_map(
    inputs: &JobInputs,
    layout: &OutputLayout,
) -> Result<Option<GaussianMap>, JobError> {
    if !inputs.simulated() {
        return Ok(None);
    }
    // The simulation must be this job's: a spec or scene changed since simulate would
    // otherwise be rendered with the old motion.
    if !stamped_with(&layout.sim_dir, &inputs.inputs_hash) {
        return Err(JobError::NotSimulated { dir: layout.sim_dir.clone() });
    }
    let map = checkpoint::read_gaussian_map(&layout.sim_dir, Owner::job(&inputs.inputs_hash))
        .map_err(|source| JobError::SimulationUnusable { source })?;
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
    Ok(Some(map))
}

/// Where a frame's Gaussians come from.
enum FrameSource<'a> {
    Static(SceneSplats<'a>),
    Simulated { splats: Box<FrameSplats<'a>>, sim_dir: PathBuf, owner: Owner<'a> },
}

impl<'a> FrameSource<'a> {
    /// `scene` is the job's scene, possibly followed by Gaussians drawn at render time (the
    /// ground), which join the static slots after the scene's own.
    fn new(
        scene: &'a GaussianScene,
        map: Option<GaussianMap>,
        layout: &OutputLayout,
        inputs_hash: &'a str,
    ) -> Self {
        let Some(map) = map else { return Self::Static(SceneSplats::new(scene)) };
        let mut statics = map.static_gaussians;
        statics.extend(map.scene_gaussians as u32..scene.len() as u32);
        let splats = FrameSplats::new(scene, &statics, &map.sources);
        let sim_dir = layout.sim_dir.clone();
        Self::Simulated { splats: Box::new(splats), sim_dir, owner: Owner::job(inputs_hash) }
    }

    /// What reads a frame's recorded Gaussians, on any thread; `None` for a static job, whose
    /// frames need nothing read.
    fn reader(&self) -> Option<impl Fn(u32) -> Result<Recorded, JobError> + Send + Sync + 'a> {
        let Self::Simulated { sim_dir, owner, .. } = self else { return None };
        let (sim_dir, owner) = (sim_dir.clone(), *owner);
        Some(move |frame| {
            let state = checkpoint::read_frame(&sim_dir, frame, owner)
                .map_err(|source| JobError::FrameUnavailable { frame, source })?;
            let rotations = state.rotations.iter().map(|q| Mat3::from_quat(*q)).collect();
            Ok(Recorded { positions: state.positions, covariances: state.covariances, rotations })
        })
    }

    /// Frame `frame`'s input: the scene for a static job, else the slots set from `recorded`
    /// (which [`FrameSource::reader`] read).
    fn input(
        &mut self,
        frame: u32,
        recorded: Option<Recorded>,
    ) -> Result<SplatInput<'_>, JobError> {
        match self {
            Self::Static(splats) => Ok(splats.input()),
            Self::Simulated { splats, sim_dir, .. } => {
                let Some(r) = recorded else {
                    unreachable!("a simulated job's frames are read before they are rendered")
                };
                splats.set_moving(&r.positions, &r.covariances, &r.rotations).map_err(
                    |source| JobError::FrameMismatch { frame, dir: sim_dir.clone(), source },
                )?;
                Ok(splats.input())
            }
        }
    }
}

/// One frame's recorded moving Gaussians, as the slots take them.
struct Recorded {
    positions: Vec<Vec3>,
    covariances: Vec<crate::math::Covariance>,
    rotations: Vec<Mat3>,
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::sync::atomic::AtomicBool;

    use super::*;
    use crate::job::progress::NoProgress;
    use crate::job::{Job, JobInputs};
    use crate::render::{CpuRenderer, Image};

    /// A small drop onto the floor, seen from above the floor's plane.
    const DROP: &str = "[job]\nname = \"drop\"\n[scene]\nbuiltin = \"ball\"\ncount = 600\n\
        sh_degree = 1\nmargin = 0.3\n[camera]\nwidth = 64\nheight = 48\n[camera.orbit]\n\
        center = [1.0, 1.0, 0.6]\ncenter_frame = \"sim\"\nradius = 7.0\nelevation_deg = 25.0\n\
        [material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 16\n\
        [output]\nframes = 4\nvideo = false\nkeep_frames = true\n";

    /// `text` without its physics: the same scene and camera, only rendered.
    fn static_spec(text: &str) -> String {
        text.replace("[material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 16\n", "")
    }

    fn with_ground_table(text: &str) -> String {
        text.replace("[output]", "[render.ground]\ntile_size = 0.3\n[output]")
    }

    fn inputs(text: &str) -> JobInputs {
        let spec = crate::spec::parse(text, "job.toml").unwrap();
        JobInputs::from_spec(Path::new("job.toml"), spec).unwrap()
    }

    fn render(scene: &GaussianScene, inputs: &JobInputs, sim: Option<&SimTransform>) -> Image {
        let camera = inputs.camera_path(sim).unwrap().camera_at(0, 4, 30.0);
        let options = render_options(&inputs.spec);
        CpuRenderer.render(&SceneSplats::new(scene).input(), &camera, &options).unwrap().0
    }

    /// Pixels (as indices) where two RGB byte images differ, each checked against `footprint`:
    /// the alpha of the ground rendered alone, which is 0 exactly where no ground Gaussian
    /// reaches the pixel.
    fn changes_inside(a: &[u8], b: &[u8], footprint: &Image) -> usize {
        assert_eq!(a.len(), b.len());
        let mut changed = 0;
        for (i, (pa, pb)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
            if pa != pb {
                let alpha = footprint.rgba[i * 4 + 3];
                assert!(alpha > 0.0, "pixel {i} changed where no ground Gaussian reaches");
                changed += 1;
            }
        }
        changed
    }

    #[test]
    fn without_a_ground_frames_draw_from_the_scene_itself() {
        let plain = inputs(&static_spec(DROP));
        let ground = ground_gaussians(&plain, None).unwrap();
        assert!(ground.is_none());
        assert!(matches!(with_ground(&plain.scene, ground.as_ref()), Cow::Borrowed(_)));
    }

    #[test]
    fn a_ground_changes_a_static_frame_only_where_it_is_seen() {
        let plain = inputs(&static_spec(DROP));
        let with = inputs(&with_ground_table(&static_spec(DROP)));
        let ground = ground_gaussians(&with, None).unwrap().unwrap();
        let both = with_ground(&with.scene, Some(&ground));
        assert_eq!(both.len(), with.scene.len() + ground.len());
        assert_eq!(both.positions[..with.scene.len()], with.scene.positions[..]);
        // The ground lies on the floor of the domain the scene is fitted into.
        let t = with.sim_transform().unwrap();
        let floor = 2.0 * 2.0 / 64.0;
        assert!(ground.positions.iter().all(|&p| (t.point_to_sim(p).z - floor).abs() < 1e-5));
        let a = render(&plain.scene, &plain, None).to_rgb8();
        let b = render(&both, &with, None).to_rgb8();
        let alone = render(&ground, &with, None);
        let changed = changes_inside(&a, &b, &alone);
        assert!(changed > 100, "{changed} pixels changed");
        // The ball hides some of the ground: not every pixel the ground reaches shows it alone.
        let covered = alone.rgba.chunks_exact(4).filter(|p| p[3] > 0.0).count();
        assert!(covered > changed, "{covered} ≤ {changed}");
    }

    /// Simulates and renders `text` in `dir`; the frames as RGB bytes, and the job's inputs and
    /// recorded transform.
    fn run(dir: &Path, text: &str) -> (Vec<Vec<u8>>, JobInputs, SimTransform) {
        std::fs::create_dir_all(dir).unwrap();
        let path = dir.join("job.toml");
        std::fs::write(&path, text).unwrap();
        let spec = crate::job::inputs::load_spec(&path).unwrap();
        let layout = OutputLayout::for_spec(&path, &spec, Some(&dir.join("out")));
        layout.claim("", true).unwrap();
        let mut job = Job::open(&path, spec, layout.clone(), false, None).unwrap();
        job.simulate(false, &AtomicBool::new(false), &mut NoProgress).unwrap();
        job.render(None, false, &mut NoProgress).unwrap();
        let frames = (0..4)
            .map(|f| {
                let png = layout.frames_dir.join(video::frame_file_name(f));
                image::open(png).unwrap().to_rgb8().into_raw()
            })
            .collect();
        let transform =
            checkpoint::read_gaussian_map(&layout.sim_dir, Owner::ANY).unwrap().transform;
        (frames, JobInputs::load(&path).unwrap(), transform)
    }

    #[test]
    fn a_ground_joins_a_simulated_job_on_its_recorded_floor() {
        let tmp = tempfile::tempdir().unwrap();
        let (plain, _, _) = run(&tmp.path().join("plain"), DROP);
        let (with, inputs, transform) = run(&tmp.path().join("ground"), &with_ground_table(DROP));
        let ground = ground_gaussians(&inputs, Some(&transform)).unwrap().unwrap();
        // Resting particles sit on the top node of the floor wall: 3 nodes thick, dx = 2 / 16.
        let floor = 2.0 * 2.0 / 16.0;
        let on_floor = |p: Vec3| (transform.point_to_sim(p).z - floor).abs() < 1e-5;
        assert!(ground.positions.iter().all(|&p| on_floor(p)));
        let alone = render(&ground, &inputs, Some(&transform));
        for (frame, (a, b)) in plain.iter().zip(&with).enumerate() {
            let changed = changes_inside(a, b, &alone);
            assert!(changed > 100, "frame {frame}: {changed} pixels changed");
        }
    }
}
