//! A job as library code, between the command line and the core: its inputs (spec, scene,
//! camera path, hashes), the simulation set up from the spec, the simulate / render / encode
//! stages, the typed manifest, and the choice of backends.
//!
//! The stages take a progress sink and the chosen backends and return typed results; errors
//! carry their exit class. The command line only parses flags, draws progress and maps errors
//! to exit codes; the farm runs the same stages as child processes (`physsplat <stage>`).
//!
//! With `cli`, `farm`, `video` and `checkpoint`, one of the modules that touch the output folder.

pub mod ahead;
pub mod backend;
pub mod check;
pub mod clean;
pub mod disk;
pub mod encode;
pub mod error;
pub mod inputs;
pub mod manifest;
pub mod output;
pub mod progress;
pub mod render;
pub mod setup;
pub mod simulate;
pub mod writers;

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

pub use backend::Backends;
pub use error::JobError;
pub use inputs::{JobInputs, load_spec, load_spec_with};
pub use manifest::{Manifest, ManifestFile, Stage, StageRecord, StageStatus};
pub use output::OutputLayout;
pub use progress::{NoProgress, Progress};
pub use render::RenderOutcome;
pub use simulate::SimulateOutcome;

use crate::checkpoint;
use crate::spec::{Backend, JobSpec};

/// A job with its inputs loaded and its output folder and manifest ready.
pub struct Job {
    pub inputs: JobInputs,
    pub layout: OutputLayout,
    pub manifest: ManifestFile,
    pub backends: Backends,
}

/// What a stage run skipped or did, for the caller to report.
#[derive(Debug, Clone, PartialEq)]
pub enum StageRun<T> {
    /// The stage had already been done from the same inputs.
    AlreadyDone,
    /// The job has nothing for this stage (no `[material]` to simulate, no video to encode).
    NotNeeded,
    Ran(T),
}

impl Job {
    /// Loads the inputs of `spec` (read from `spec_path`), writes `job.resolved.toml` and opens
    /// the manifest in `layout`, after claiming the folder for this spec
    /// ([`OutputLayout::claim`]). `fresh` forgets earlier stage records and takes over a folder
    /// of another spec; `backend` overrides the spec's backends.
    pub fn open(
        spec_path: &Path,
        spec: JobSpec,
        layout: OutputLayout,
        fresh: bool,
        backend: Option<Backend>,
    ) -> Result<Self, JobError> {
        let backends = Backends::of(&spec, backend);
        layout.claim(&crate::spec::hash::content_hash(&spec), fresh)?;
        let inputs = JobInputs::from_spec(spec_path, spec)?;
        if !inputs.repair.is_clean() {
            tracing::warn!("scene {}: {}", inputs.scene_source, inputs.repair);
        }
        tracing::info!(
            "scene {}: {} Gaussians, SH degree {}",
            inputs.scene_source,
            inputs.scene.len(),
            inputs.scene.sh_degree
        );
        let resolved = crate::spec::resolved_toml(&inputs.spec)
            .map_err(|e| JobError::io("encode", &layout.resolved_spec, std::io::Error::other(e)))?;
        let manifest = {
            let _lock = ManifestFile::lock(&layout.manifest)?;
            output::write_file(&layout.resolved_spec, resolved.as_bytes())?;
            let manifest = ManifestFile::open(&layout, &inputs, fresh);
            manifest.save()?;
            manifest
        };
        Ok(Self { inputs, layout, manifest, backends })
    }

    /// Whether every stage the job has is done from the same inputs and its result is on disk as
    /// the stage wrote it (for a video: its size and SHA-256 as recorded at encoding).
    pub fn is_done(&self) -> bool {
        let Some(record) = self.manifest.manifest.stages.get(&Stage::Encode) else { return false };
        if record.status != StageStatus::Done {
            return false;
        }
        if !self.inputs.spec.output.video {
            return self.result().exists();
        }
        match video_fingerprint(&self.layout.video) {
            Some((bytes, sha)) => {
                let same = record.video_bytes == Some(bytes) && record.video_sha256 == Some(sha);
                if !same {
                    tracing::warn!(
                        "`{}` is not the video the encode stage wrote; encoding it again",
                        self.layout.video.display()
                    );
                }
                same
            }
            None => false,
        }
    }

    /// Why the simulation recorded as done is not complete on disk, if it is not: every frame
    /// must be in a finished segment of this job, and the Gaussian map must read back.
    fn simulation_incomplete(&self) -> Option<String> {
        let dir = &self.layout.sim_dir;
        let owner = checkpoint::Owner::job(&self.inputs.inputs_hash);
        let listing = match checkpoint::scan(dir, owner) {
            Ok(l) => l,
            Err(e) => return Some(e.to_string()),
        };
        let frames = self.inputs.spec.output.frames;
        if listing.frames_done() != Some(0..=frames - 1) {
            let why = listing.problems().next().map_or_else(
                || "some frames are in no segment".to_string(),
                |e| {
                    format!(
                        "{}: {}",
                        e.path.display(),
                        e.problem.as_ref().map_or(String::new(), |p| p.to_string())
                    )
                },
            );
            return Some(why);
        }
        checkpoint::read_gaussian_map(dir, owner).err().map(|e| e.to_string())
    }

    /// What the job produces: the video, or the frames folder when it encodes none.
    pub fn result(&self) -> &Path {
        if self.inputs.spec.output.video { &self.layout.video } else { &self.layout.frames_dir }
    }

    /// The simulate stage, recorded in the manifest. An interruption is the error
    /// [`JobError::Interrupted`] (exit 75), after the manifest records it.
    pub fn simulate(
        &mut self,
        fresh: bool,
        stop: &AtomicBool,
        progress: &mut dyn Progress,
    ) -> Result<StageRun<SimulateOutcome>, JobError> {
        let Some(physics) = self.inputs.physics.clone() else {
            return Ok(StageRun::NotNeeded);
        };
        if !fresh && self.manifest.status(Stage::Simulate) == Some(StageStatus::Done) {
            match self.simulation_incomplete() {
                None => {
                    tracing::info!("the simulation is already done from the same inputs");
                    return Ok(StageRun::AlreadyDone);
                }
                Some(why) => tracing::warn!(
                    "the simulation recorded as done is incomplete ({why}); simulating what is \
                     missing"
                ),
            }
        }
        let _lock = stage_lock(&self.layout, Stage::Simulate)?;
        let start = Instant::now();
        self.manifest.set(Stage::Simulate, StageRecord::new(StageStatus::Running))?;
        let outcome = simulate::simulate_stage(
            &self.inputs,
            &physics,
            &self.layout,
            &self.backends,
            fresh,
            stop,
            progress,
        )?;
        let secs = start.elapsed().as_secs_f64();
        match &outcome {
            SimulateOutcome::Done { substeps, clamped, info } => {
                let mut record = StageRecord::new(StageStatus::Done).on(info).seconds(secs);
                record.substeps = Some(*substeps);
                record.clamped = Some(*clamped);
                self.manifest.set(Stage::Simulate, record)?;
                Ok(StageRun::Ran(outcome))
            }
            SimulateOutcome::Interrupted { frame, info } => {
                let mut record = StageRecord::new(StageStatus::Interrupted).on(info);
                record.checkpoint_frame = Some(*frame);
                self.manifest.set(Stage::Simulate, record)?;
                Err(JobError::Interrupted { frame: *frame })
            }
        }
    }

    /// The render stage for `range` (default all frames), recorded in the manifest.
    pub fn render(
        &mut self,
        range: Option<(u32, u32)>,
        fresh: bool,
        progress: &mut dyn Progress,
    ) -> Result<RenderOutcome, JobError> {
        let start = Instant::now();
        let mut renderer = backend::renderer(self.backends.render, self.backends.device)?;
        let outcome = render::render_stage(
            &self.inputs,
            &self.layout,
            renderer.as_mut(),
            range,
            fresh,
            progress,
        )?;
        let status = if outcome.complete { StageStatus::Done } else { StageStatus::Partial };
        let mut record =
            StageRecord::new(status).on(&outcome.info).seconds(start.elapsed().as_secs_f64());
        record.rendered = Some(outcome.rendered);
        self.manifest.set(Stage::Render, record)?;
        Ok(outcome)
    }

    /// The encode stage, recorded in the manifest. Without `output.keep_segments`, the
    /// simulation in `sim/` is removed once the video is written and verified
    /// ([`Job::drop_simulation`]).
    pub fn encode(&mut self, progress: &mut dyn Progress) -> Result<(), JobError> {
        let _lock = stage_lock(&self.layout, Stage::Encode)?;
        let start = Instant::now();
        encode::encode_stage(&self.inputs, &self.layout, progress)?;
        let mut record = StageRecord::new(StageStatus::Done).seconds(start.elapsed().as_secs_f64());
        record.video = Some(self.layout.video.display().to_string());
        let fingerprint = video_fingerprint(&self.layout.video);
        if let Some((bytes, sha)) = &fingerprint {
            record.video_bytes = Some(*bytes);
            record.video_sha256 = Some(sha.clone());
        }
        self.manifest.set(Stage::Encode, record)?;
        if !self.inputs.spec.output.keep_segments && fingerprint.is_some() {
            self.drop_simulation()?;
        }
        Ok(())
    }

    /// Removes `sim/` (segments, checkpoints, the Gaussian map and its stamp) under the
    /// simulate stage's lock, and the simulate stage's record, so the manifest no longer says
    /// the simulation can be rendered from: a later render is told to simulate again. Returns
    /// the bytes freed.
    pub fn drop_simulation(&mut self) -> Result<u64, JobError> {
        if !self.inputs.simulated() {
            return Ok(0);
        }
        let _lock = stage_lock(&self.layout, Stage::Simulate)?;
        let bytes = clean::remove_tree(&self.layout.sim_dir)?.unwrap_or(0);
        self.manifest.forget(Stage::Simulate)?;
        tracing::info!(
            "removed the simulation in `{}` ({}; output.keep_segments = false)",
            self.layout.sim_dir.display(),
            disk::human(bytes)
        );
        Ok(bytes)
    }

    /// simulate → render → encode in this process, each skipped when already done; the frames
    /// are removed after encoding unless the spec keeps them.
    pub fn run(
        &mut self,
        fresh: bool,
        stop: &AtomicBool,
        progress: &mut dyn Progress,
    ) -> Result<(), JobError> {
        self.simulate(fresh, stop, progress)?;
        self.render(None, fresh, progress)?;
        if self.inputs.spec.output.video {
            self.encode(progress)?;
            if !self.inputs.spec.output.keep_frames {
                std::fs::remove_dir_all(&self.layout.frames_dir)
                    .map_err(|e| JobError::io("remove", &self.layout.frames_dir, e))?;
            }
        }
        Ok(())
    }
}

/// Holds `stage`'s lock in the job folder while the value lives: two runs of the same stage of
/// one job never overlap (render frame ranges take none, so farms may run them at once).
fn stage_lock(layout: &OutputLayout, stage: Stage) -> Result<crate::lock::FileLock, JobError> {
    let path = layout.job_dir.join(format!(".{stage}.lock"));
    match crate::lock::FileLock::try_acquire(&path) {
        Ok(Some(lock)) => Ok(lock),
        Ok(None) => Err(JobError::StageRunning { stage, dir: layout.job_dir.clone() }),
        Err(e) => Err(JobError::io("lock", path, e)),
    }
}

/// Size and SHA-256 (hex) of a file, or `None` when it cannot be read.
fn video_fingerprint(path: &Path) -> Option<(u64, String)> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut file = std::fs::File::open(path).ok()?;
    let mut hasher = Sha256::new();
    let (mut buf, mut bytes) = (vec![0u8; 1 << 20], 0u64);
    loop {
        let n = file.read(&mut buf).ok()?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        bytes += n as u64;
    }
    Some((bytes, crate::spec::hash::hex(&hasher.finalize())))
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;
    use std::sync::atomic::AtomicBool;

    use super::*;

    const SPEC: &str = "[job]\nname = \"filled\"\n[scene]\nbuiltin = \"ball\"\ncount = 400\n\
        sh_degree = 1\n[scene.fill]\nenabled = true\ngrid_resolution = 24\nvisible = true\n\
        [camera]\nwidth = 40\nheight = 30\n[material]\nmodel = \"elastic\"\n\
        [simulation]\ngrid_resolution = 16\n[output]\nframes = 3\nvideo = false\nkeep_frames = true\n";

    /// The test job in `tmp`, opened.
    fn open_job(tmp: &Path) -> (Job, PathBuf) {
        let path = tmp.join("job.toml");
        std::fs::write(&path, SPEC).unwrap();
        let spec = load_spec(&path).unwrap();
        let layout = OutputLayout::for_spec(&path, &spec, Some(&tmp.join("out")));
        layout.claim("", true).unwrap();
        (Job::open(&path, spec, layout, false, None).unwrap(), path)
    }

    fn frames(dir: &Path) -> Vec<Vec<u8>> {
        (0..3).map(|f| std::fs::read(dir.join(crate::video::frame_file_name(f))).unwrap()).collect()
    }

    #[test]
    fn the_render_stage_never_sets_the_simulation_up_again() {
        let tmp = tempfile::tempdir().unwrap();
        let (mut job, path) = open_job(tmp.path());
        let layout = job.layout.clone();
        let stop = AtomicBool::new(false);
        let Ok(StageRun::Ran(SimulateOutcome::Done { info, .. })) =
            job.simulate(false, &stop, &mut NoProgress)
        else {
            panic!("the simulation did not run");
        };
        assert_eq!(job.manifest.manifest.stages[&Stage::Simulate].backend.as_deref(), Some("cpu"));
        assert_eq!(info.backend, "cpu");
        // Every file of the simulation records the backend and device that wrote it.
        let state = crate::checkpoint::state_path(&layout.sim_dir, 2);
        let run = crate::checkpoint::read_run_info(&state).unwrap();
        assert_eq!(run.metadata["backend"], "cpu");
        assert!(run.metadata["device"].ends_with("threads"), "{:?}", run.metadata);
        job.render(None, false, &mut NoProgress).unwrap();
        let want = frames(&layout.frames_dir);

        // The same inputs with a preparation and a fill that cannot run: a render stage that
        // prepared, filled or set the simulation up would fail on them.
        let mut broken = JobInputs::load(&path).unwrap();
        broken.spec.scene.opacity_threshold = 1.0;
        let physics = broken.physics.as_mut().unwrap();
        physics.fill.grid_resolution = 1_000_000;
        let physics = broken.physics.clone().unwrap();
        assert!(setup::build(&broken.spec.scene, &physics, &broken.scene).is_err());
        let mut fill_only = JobInputs::load(&path).unwrap();
        fill_only.physics.as_mut().unwrap().fill.grid_resolution = 1_000_000;
        let physics = fill_only.physics.clone().unwrap();
        assert!(matches!(
            setup::build(&fill_only.spec.scene, &physics, &fill_only.scene),
            Err(setup::SetupError::Fill(_))
        ));

        let elsewhere = OutputLayout { frames_dir: tmp.path().join("elsewhere"), ..layout.clone() };
        let outcome = render::render_stage(
            &broken,
            &elsewhere,
            &mut crate::render::CpuRenderer,
            None,
            false,
            &mut NoProgress,
        )
        .unwrap();
        assert_eq!((outcome.rendered, outcome.complete), (3, true));
        assert_eq!(frames(&elsewhere.frames_dir), want);
    }

    /// Bytes of the files under `dir`.
    fn tree_bytes(dir: &Path) -> u64 {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                let m = e.metadata().unwrap();
                if m.is_dir() { tree_bytes(&e.path()) } else { m.len() }
            })
            .sum()
    }

    #[test]
    fn a_stop_requested_before_a_segment_starts_still_checkpoints_a_frame_later() {
        // Resuming mid-run with the stop already requested (a SIGTERM during set-up): the new
        // segment gets its one frame and a checkpoint, and the run is interrupted, not failed.
        let tmp = tempfile::tempdir().unwrap();
        let (mut job, _) = open_job(tmp.path());
        let stopped = AtomicBool::new(true);
        // Frame 0, then the stop: interrupted at frame 0.
        match job.simulate(false, &stopped, &mut NoProgress) {
            Err(JobError::Interrupted { frame: 0 }) => {}
            other => panic!("{other:?}"),
        }
        // Resumed with the stop still set: frame 1 starts a segment, is simulated and
        // checkpointed.
        match job.simulate(false, &stopped, &mut NoProgress) {
            Err(JobError::Interrupted { frame: 1 }) => {}
            other => panic!("{other:?}"),
        }
        job.simulate(false, &AtomicBool::new(false), &mut NoProgress).unwrap();
        assert!(job.simulation_incomplete().is_none());
    }

    #[test]
    fn the_size_estimate_bounds_the_simulation_within_30_percent() {
        // 4 segments and 4 kept checkpoints of 5000 Gaussians and their (visible) filled particles.
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("job.toml");
        let spec = SPEC
            .replace("count = 400", "count = 5000")
            .replace("grid_resolution = 16", "grid_resolution = 16\ncheckpoint_every = 3")
            .replace("frames = 3", "frames = 12");
        std::fs::write(&path, spec).unwrap();
        let spec = load_spec(&path).unwrap();
        let layout = OutputLayout::for_spec(&path, &spec, Some(&tmp.path().join("out")));
        let mut job = Job::open(&path, spec, layout.clone(), false, None).unwrap();
        job.simulate(false, &AtomicBool::new(false), &mut NoProgress).unwrap();

        let map = checkpoint::read_gaussian_map(&layout.sim_dir, checkpoint::Owner::ANY).unwrap();
        let sizes = (map.sources.len() as u64, map.particles);
        assert!(sizes.0 > 5000 && sizes.1 >= sizes.0, "the fill adds particles: {sizes:?}");
        let physics = job.inputs.physics.clone().unwrap();
        let work = simulate::remaining_work(&job.inputs, &physics, &layout, &sizes, 0);
        let estimate = disk::estimate(&work);
        let real = tree_bytes(&layout.sim_dir);
        let ratio = estimate.simulation() as f64 / real as f64;
        eprintln!(
            "sim/ holds {real} bytes; estimated {} (ratio {ratio:.3}; {} Gaussians, {} particles)",
            estimate.simulation(),
            sizes.0,
            sizes.1
        );
        // An upper bound: the estimate counts bytes before zstd, which takes 10-25% off (most
        // off the frames at rest and the checkpoints).
        assert!((1.0..1.3).contains(&ratio), "estimate {estimate:?} against {real} bytes");
        // Resumed at the end, nothing is left to write into sim/.
        let done = simulate::remaining_work(&job.inputs, &physics, &layout, &sizes, 12);
        assert_eq!(disk::estimate(&done).simulation(), 0);
    }

    #[test]
    fn rendering_a_simulation_of_other_inputs_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let (mut job, _) = open_job(tmp.path());
        let e = job.render(None, false, &mut NoProgress).unwrap_err();
        assert!(matches!(e, JobError::NotSimulated { .. }), "{e}");
        job.simulate(false, &AtomicBool::new(false), &mut NoProgress).unwrap();
        job.inputs.inputs_hash = "another".into();
        let e = job.render(None, false, &mut NoProgress).unwrap_err();
        assert!(e.to_string().contains("run the simulate stage first"), "{e}");
    }
}
