//! The job layer's errors. Each says what went wrong with which file or key and how to fix it,
//! and knows its exit class, so the command line maps it to an exit code without choosing.

use std::io;
use std::path::PathBuf;

use crate::checkpoint::CheckpointError;
use crate::exit::{Exit, ExitClass};
use crate::physics::FrameError;
use crate::render::frame_splats::SlotCountMismatch;
use crate::scene::load::SceneError;
use crate::scene::repair::InvalidGaussian;
use crate::spec::SpecErrors;
use crate::video::VideoError;

use super::setup::SetupError;

/// A boxed source error (camera files and paths).
pub type Source = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The spec does not parse or validate (its errors are printed one per line).
    #[error("{0}")]
    Spec(#[from] SpecErrors),
    #[error("cannot read the {what} file `{}`: {source}", path.display())]
    ReadInput {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("the {what} file `{}` is not UTF-8 text", path.display())]
    NotUtf8 { what: &'static str, path: PathBuf },
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(
        "scene {scene}: {problem}; set `scene.invalid_gaussians = \"drop\"` to drop such Gaussians"
    )]
    InvalidGaussian { scene: String, problem: InvalidGaussian },
    #[error("scene {scene} has no usable Gaussians")]
    EmptyScene { scene: String },
    #[error("camera file `{}`: {source}", path.display())]
    CameraFile { path: PathBuf, source: Source },
    #[error("camera.keyframes: {source}")]
    Keyframes { source: Source },
    #[error("camera.orbit.center_frame = \"sim\": {source}")]
    SimOrbit { source: crate::scene::prepare::PrepareError },
    /// The spec cannot be set up against this scene.
    #[error(transparent)]
    Setup(#[from] SetupError),
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error(transparent)]
    Backend(#[from] crate::backend::BackendError),
    #[error(
        "the output folder `{}` cannot be made: `{}` is a file, not a folder; point \
         `job.output_dir` (or `--out`) elsewhere, or move the file",
        job_dir.display(),
        file.display()
    )]
    OutputNotAFolder { job_dir: PathBuf, file: PathBuf },
    #[error(
        "the output folder `{}` cannot be written: making an entry in `{}` fails ({source}); point \
         `job.output_dir` (or `--out`) at a folder you can write to",
        job_dir.display(),
        dir.display()
    )]
    OutputNotWritable {
        job_dir: PathBuf,
        dir: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("cannot {action} `{}`: {source}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The thread that writes `sim/` stopped without saying why (it panicked, or got a message
    /// out of order); the files it finished are whole, and the run resumes from them.
    #[error(
        "the thread writing the simulation's files stopped unexpectedly; run the job again to resume"
    )]
    Writer,
    #[error(
        "interrupted by a signal; checkpoint written at frame {frame}, resume with the same command"
    )]
    Interrupted { frame: u32 },
    #[error(
        "frame {frame} is not available from the simulate stage: {source}; run the simulate stage \
         again (`physsplat simulate` with this spec) to recompute it"
    )]
    FrameUnavailable { frame: u32, source: CheckpointError },
    #[error(
        "the simulate stage's output cannot be used: {source}; run the simulate stage again \
         (`physsplat simulate` with this spec) to recompute it"
    )]
    SimulationUnusable { source: CheckpointError },
    #[error("frame {frame} in `{}`: {source}", dir.display())]
    FrameMismatch { frame: u32, dir: PathBuf, source: SlotCountMismatch },
    #[error(
        "`{}` was written for a scene of {recorded} Gaussians, this job's scene has {loaded}; \
         the simulation was made from other inputs: run the simulate stage again",
        path.display()
    )]
    MapMismatch { path: PathBuf, recorded: u64, loaded: usize },
    #[error(
        "`{}` holds no simulation of these inputs (the spec or scene changed since, or it never \
         ran); run the simulate stage first",
        dir.display()
    )]
    NotSimulated { dir: PathBuf },
    #[error("--frames {first}-{last}: the job has frames 0..={}", frames - 1)]
    FrameRange { first: u32, last: u32, frames: u32 },
    #[error("frame {missing} of {frames} is not rendered in `{}`; run the render stage first", dir.display())]
    FramesMissing { missing: u32, frames: u32, dir: PathBuf },
    #[error(transparent)]
    Video(#[from] VideoError),
    #[error(
        "`{}` holds the outputs of another spec (spec hash {found}, this spec's is {this}); give \
         this job another `job.name` or `--out`, or pass `--fresh` to replace them",
        dir.display()
    )]
    FolderOfAnotherJob { dir: PathBuf, found: String, this: String },
    #[error(
        "another {stage} of this job is running in `{}`; wait for it to finish (two would \
         overwrite each other's files)",
        dir.display()
    )]
    StageRunning { stage: super::Stage, dir: PathBuf },
    #[error(
        "the file system of `{}` has {} free, and this job still writes up to {} (segments {}, \
         checkpoints {}, Gaussian map {}, frames {}, video {}); free space there, remove other \
         jobs' outputs with `physsplat clean JOB.toml`, or point `--out` (or `job.output_dir`) at \
         a file system with room",
        dir.display(),
        super::disk::human(*free),
        super::disk::human(needed.total()),
        super::disk::human(needed.segments),
        super::disk::human(needed.checkpoints),
        super::disk::human(needed.map),
        super::disk::human(needed.frames),
        super::disk::human(needed.video)
    )]
    NoSpace { dir: PathBuf, needed: super::disk::Estimate, free: u64 },
    #[error(
        "`{}` {why}, so it is not a physsplat job folder; nothing was removed. Check the spec's \
         `job.name` and `--out`, or remove it by hand",
        dir.display()
    )]
    NotAJobFolder { dir: PathBuf, why: &'static str },
    #[error(
        "`{}` holds the outputs of another spec (spec hash {found}, this spec's is {this}); \
         nothing was removed. Clean it with the spec that made it, or check `job.name` and `--out`",
        dir.display()
    )]
    CleanOtherJob { dir: PathBuf, found: String, this: String },
}

impl JobError {
    pub(crate) fn io(action: &'static str, path: impl Into<PathBuf>, source: io::Error) -> Self {
        Self::Io { action, path: path.into(), source }
    }
}

/// Whether an I/O error will recur on a retry without someone changing the file system: no
/// permission, a read-only file system, a file where a folder should be or the other way round.
pub fn permanent(kind: io::ErrorKind) -> bool {
    use io::ErrorKind::*;
    matches!(
        kind,
        PermissionDenied | ReadOnlyFilesystem | NotADirectory | IsADirectory | AlreadyExists
    )
}

/// Whether an I/O error may pass by itself: a full disk or quota can be freed, a network file
/// system can come back.
fn passing(kind: io::ErrorKind) -> bool {
    use io::ErrorKind::*;
    matches!(
        kind,
        StorageFull
            | QuotaExceeded
            | TimedOut
            | Interrupted
            | WouldBlock
            | ResourceBusy
            | StaleNetworkFileHandle
    )
}

impl ExitClass for JobError {
    fn exit(&self) -> Exit {
        use JobError::*;
        match self {
            OutputNotAFolder { .. } => Exit::BadInput,
            // The folder exists but takes no entries: whatever the reason, a retry finds the
            // same, unless the error is one that passes.
            OutputNotWritable { source, .. } if !passing(source.kind()) => Exit::BadInput,
            Io { source, .. } if permanent(source.kind()) => Exit::BadInput,
            Spec(_)
            | Keyframes { .. }
            | SimOrbit { .. }
            | Setup(_)
            | FrameRange { .. }
            | FolderOfAnotherJob { .. } => Exit::InvalidSpec,
            // The other run ends by itself; trying again later succeeds.
            StageRunning { .. } => Exit::Transient,
            // Freeing space makes a retry succeed.
            NoSpace { .. } => Exit::Transient,
            NotAJobFolder { .. } | CleanOtherJob { .. } => Exit::InvalidSpec,
            ReadInput { .. }
            | NotUtf8 { .. }
            | Scene(_)
            | InvalidGaussian { .. }
            | EmptyScene { .. }
            | CameraFile { .. } => Exit::BadInput,
            // A render cannot mend missing or damaged simulation output: retrying it is useless
            // until the simulate stage has run again.
            FrameUnavailable { .. }
            | SimulationUnusable { .. }
            | FrameMismatch { .. }
            | MapMismatch { .. }
            | NotSimulated { .. } => Exit::BadInput,
            Frame(e) => e.exit(),
            Backend(e) => e.exit(),
            Interrupted { .. } => Exit::Interrupted,
            OutputNotWritable { .. }
            | Io { .. }
            | Checkpoint(_)
            | Writer
            | FramesMissing { .. }
            | Video(_) => Exit::Transient,
        }
    }
}
