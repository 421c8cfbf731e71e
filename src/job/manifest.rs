//! `manifest.json`: what the job is, which backends ran it, and how far each stage got.

use std::collections::BTreeMap;
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::JobError;
use super::inputs::JobInputs;
use super::output::{OutputLayout, write_file};
use crate::backend::BackendInfo;
use crate::lock::FileLock;

/// A stage of a job, run as `physsplat <stage> SPEC --out OUT` (the scheduler's unit of work).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Simulate,
    Render,
    Encode,
}

impl Stage {
    /// The subcommand that runs the stage.
    pub fn command(self) -> &'static str {
        match self {
            Stage::Simulate => "simulate",
            Stage::Render => "render",
            Stage::Encode => "encode",
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.command())
    }
}

/// Where a stage got to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageStatus {
    Running,
    Done,
    /// Stopped by a signal after a checkpoint (simulate).
    Interrupted,
    /// Some frames rendered, not all (a farm's frame range).
    Partial,
}

/// One stage's record: its status and what it measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    pub status: StageStatus,
    /// Wall-clock seconds of the stage's last run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
    /// The backend and device that ran it (`cpu`, `2 threads`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// Why that backend ran when the spec left the choice open (`auto` without a GPU).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend_note: Option<String>,
    /// Simulate: substeps of this run, and particle clamps into the grid's safe region.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub substeps: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clamped: Option<usize>,
    /// Simulate, interrupted: the frame of the checkpoint it wrote.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_frame: Option<u32>,
    /// Render: frames rendered by this run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rendered: Option<u32>,
    /// Encode: the video's path, size and SHA-256 as written, checked before a run is skipped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video_bytes: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video_sha256: Option<String>,
}

impl StageRecord {
    pub fn new(status: StageStatus) -> Self {
        Self {
            status,
            seconds: None,
            backend: None,
            device: None,
            backend_note: None,
            substeps: None,
            clamped: None,
            checkpoint_frame: None,
            rendered: None,
            video: None,
            video_bytes: None,
            video_sha256: None,
        }
    }

    /// Records the backend that ran the stage.
    pub fn on(mut self, info: &BackendInfo) -> Self {
        self.backend = Some(info.backend.to_string());
        self.device = Some(info.device.clone());
        self.backend_note = info.note.clone();
        self
    }

    pub fn seconds(mut self, seconds: f64) -> Self {
        self.seconds = Some(seconds);
        self
    }
}

/// The content of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub physsplat_version: String,
    pub job: String,
    pub spec_hash: String,
    pub inputs_hash: String,
    pub scene: String,
    pub gaussians: usize,
    pub gaussians_dropped: usize,
    pub frames: u32,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub simulated: bool,
    #[serde(default)]
    pub stages: BTreeMap<Stage, StageRecord>,
}

/// The manifest of an open job and where it is written.
#[derive(Debug, Clone)]
pub struct ManifestFile {
    path: PathBuf,
    pub manifest: Manifest,
}

impl Manifest {
    /// The manifest at `path`, or `None` when it is missing or not a manifest this version reads.
    pub fn read(path: &Path) -> Option<Self> {
        fs::read(path).ok().and_then(|b| serde_json::from_slice(&b).ok())
    }
}

impl ManifestFile {
    /// The manifest of `inputs`, keeping the stage records of a run with the same inputs
    /// unless `fresh`.
    pub fn open(layout: &OutputLayout, inputs: &JobInputs, fresh: bool) -> Self {
        let stages = Manifest::read(&layout.manifest)
            .filter(|m| !fresh && m.inputs_hash == inputs.inputs_hash)
            .map(|m| m.stages)
            .unwrap_or_default();
        let (width, height) = inputs.image_size();
        let spec = &inputs.spec;
        let manifest = Manifest {
            physsplat_version: env!("CARGO_PKG_VERSION").to_string(),
            job: spec.job.name.clone(),
            spec_hash: inputs.spec_hash.clone(),
            inputs_hash: inputs.inputs_hash.clone(),
            scene: inputs.scene_source.clone(),
            gaussians: inputs.scene.len(),
            gaussians_dropped: inputs.repair.dropped(),
            frames: spec.output.frames,
            width,
            height,
            fps: spec.output.fps,
            simulated: inputs.simulated(),
            stages,
        };
        Self { path: layout.manifest.clone(), manifest }
    }

    /// The recorded status of a stage, if any.
    pub fn status(&self, stage: Stage) -> Option<StageStatus> {
        self.manifest.stages.get(&stage).map(|r| r.status)
    }

    /// Records a stage and writes the manifest. Render frame ranges of one job run at once, each
    /// with the manifest it opened: the file is read again under a lock, so one run's record
    /// never erases another's.
    pub fn set(&mut self, stage: Stage, record: StageRecord) -> Result<(), JobError> {
        let _lock = Self::lock(&self.path)?;
        if let Some(on_disk) = self.stages_on_disk() {
            for (s, r) in on_disk {
                if s != stage {
                    self.manifest.stages.insert(s, r);
                }
            }
        }
        self.manifest.stages.insert(stage, record);
        self.save()
    }

    /// Drops a stage's record (its output is gone) and writes the manifest.
    pub fn forget(&mut self, stage: Stage) -> Result<(), JobError> {
        let _lock = Self::lock(&self.path)?;
        if let Some(on_disk) = self.stages_on_disk() {
            self.manifest.stages = on_disk;
        }
        self.manifest.stages.remove(&stage);
        self.save()
    }

    /// The stage records on disk, when they are of the same inputs (another run of this job may
    /// have written some since this one opened the manifest).
    fn stages_on_disk(&self) -> Option<BTreeMap<Stage, StageRecord>> {
        Manifest::read(&self.path)
            .filter(|m| m.inputs_hash == self.manifest.inputs_hash)
            .map(|m| m.stages)
    }

    /// Holds the lock of the job's shared files (`manifest.json`, `job.resolved.toml`), whose
    /// manifest is at `manifest`, while the value lives: runs of one job that may overlap
    /// (render frame ranges) write them one at a time.
    pub fn lock(manifest: &Path) -> Result<FileLock, JobError> {
        let path = manifest.with_file_name(".manifest.lock");
        FileLock::acquire(&path).map_err(|e| JobError::io("lock", &path, e))
    }

    pub fn save(&self) -> Result<(), JobError> {
        let bytes = serde_json::to_vec_pretty(&self.manifest)
            .map_err(|e| JobError::io("encode", &self.path, e.into()))?;
        write_file(&self.path, &bytes)
    }
}
