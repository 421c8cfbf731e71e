//! Checkpoints and per-frame output of the simulate stage, as MCAP files in `OUT/<job>/sim/`.
//!
//! - `seg-FIRST-LAST.mcap`: frames FIRST..=LAST; per frame a `/physsplat/frame` message (the
//!   render state), a `/physsplat/points` `foxglove.PointCloud` and a `/physsplat/stats` JSON.
//! - `state-FRAME.mcap`: one `/physsplat/state` message, the full solver state after FRAME, bit
//!   for bit, with its SHA-256 in the `physsplat.state` metadata record.
//!
//! Each file is written under `.NAME.partial`, finished, fsynced and renamed, so a final name always
//! means a complete file. docs/checkpoint-format.md describes the files for other readers.
//!
//! One of the modules allowed to touch the file system (with `cli`, `video`, `atomic_file`).

mod error;
mod foxglove;
mod layout;
mod map;
mod mcapio;
mod payload;
mod segment;

#[cfg(test)]
mod tests;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use mcap::records::{MessageHeader, Metadata};
use sha2::{Digest, Sha256};

pub use error::{CheckpointError, Unusable};
pub use layout::PayloadError;
pub use map::{GaussianMap, map_path, read_gaussian_map, write_gaussian_map};
pub use payload::{Precision, StateError};
pub use segment::{SegmentReader, SegmentWriter};

use crate::atomic_file::{self, partial_path};
use crate::physics::{IncrementalState, SimState};
use crate::scene::Covariance;
use mcapio::{Compression, McapIn, McapOut};

pub const FRAME_TOPIC: &str = "/physsplat/frame";
pub const POINTS_TOPIC: &str = "/physsplat/points";
pub const STATS_TOPIC: &str = "/physsplat/stats";
pub const STATE_TOPIC: &str = "/physsplat/state";
/// Schema names and encodings (the message encoding of our own channels is the same string).
pub const FRAME_SCHEMA: &str = "physsplat.Frame";
pub const FRAME_ENCODING: &str = "physsplat.frame.v1";
pub const STATE_SCHEMA: &str = "physsplat.State";
pub const STATE_ENCODING: &str = "physsplat.state.v2";
pub const STATS_SCHEMA: &str = "physsplat.Stats";
/// Metadata records: the run (caller's keys), a segment's frame table, a state's checksum.
pub const RUN_METADATA: &str = "physsplat";
pub const SEGMENT_METADATA: &str = "physsplat.segment";
pub const STATE_METADATA: &str = "physsplat.state";
/// The attachment holding the resolved job spec.
pub const SPEC_ATTACHMENT: &str = "job.toml";

/// zstd level 1 for both kinds of file: measured on 1M particles it made states 22% and frames
/// 12% smaller and writing no slower (less to write); reading costs about 0.2 s more per million.
/// See docs/checkpoint-format.md.
const SEGMENT_COMPRESSION: Compression = Compression::Zstd(1);
const STATE_COMPRESSION: Compression = Compression::Zstd(1);

/// The job whose files a reader accepts. Every file a job writes records its inputs hash in the
/// run metadata (key `inputs_hash`); a reader given [`Owner::job`] treats a file that records
/// other inputs, or none, as not usable, so a file copied in from another job is never resumed
/// from or rendered. [`Owner::ANY`] accepts any file (tools that inspect files, tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Owner<'a>(Option<&'a str>);

impl<'a> Owner<'a> {
    pub const ANY: Owner<'static> = Owner(None);

    /// Files of the job with this inputs hash.
    pub fn job(inputs_hash: &'a str) -> Self {
        Owner(Some(inputs_hash))
    }

    /// Checks the run metadata of an open file.
    fn check(&self, f: &mut McapIn) -> Result<(), Unusable> {
        let Some(expected) = self.0 else { return Ok(()) };
        let found = f.metadata(RUN_METADATA)?.and_then(|m| m.get("inputs_hash").cloned());
        if found.as_deref() == Some(expected) {
            return Ok(());
        }
        Err(Unusable::Foreign { found, expected: expected.to_string() })
    }
}

/// The render state of every rendered Gaussian at one output frame, in the world frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameState {
    pub frame: u32,
    /// Simulated time in seconds.
    pub time: f64,
    pub positions: Vec<Vec3>,
    pub covariances: Vec<Covariance>,
    /// Per-Gaussian view rotations (paper Eq. 9) as unit quaternions; empty when not used.
    pub rotations: Vec<Quat>,
}

impl FrameState {
    /// Bytes a recorded Gaussian takes in memory (position, covariance, rotation).
    pub const BYTES_PER_GAUSSIAN: u64 = (std::mem::size_of::<Vec3>()
        + std::mem::size_of::<Covariance>()
        + std::mem::size_of::<Quat>()) as u64;
}

/// The full solver state after output frame `frame`: what a resumed run continues from.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverCheckpoint {
    pub frame: u32,
    pub state: SimState,
    pub incremental: Option<IncrementalState>,
}

/// What every file of a run records about the run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunInfo {
    /// The resolved job spec, stored as the `job.toml` attachment.
    pub spec_toml: String,
    /// The `physsplat` metadata record: job hash, physsplat version, backend, device, ...
    pub metadata: BTreeMap<String, String>,
}

/// The point-cloud colour of a Gaussian: RGB from its SH DC term, clamp(0.5 + C0·dc, 0, 1), and
/// its activated opacity as alpha, each scaled to 0–255.
pub fn point_colour(dc: Vec3, opacity: f32) -> [u8; 4] {
    let rgb = crate::render::sh::dc_to_rgb(dc).clamp(Vec3::ZERO, Vec3::ONE);
    let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [byte(rgb.x), byte(rgb.y), byte(rgb.z), byte(opacity)]
}

/// `dir/seg-FIRST-LAST.mcap`.
pub fn segment_path(dir: &Path, first: u32, last: u32) -> PathBuf {
    dir.join(format!("seg-{first:05}-{last:05}.mcap"))
}

/// `dir/state-FRAME.mcap`.
pub fn state_path(dir: &Path, frame: u32) -> PathBuf {
    dir.join(format!("state-{frame:05}.mcap"))
}

fn parse_segment_name(name: &str) -> Option<(u32, u32)> {
    let (a, b) = name.strip_prefix("seg-")?.strip_suffix(".mcap")?.split_once('-')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|c| c.is_ascii_digit());
    (digits(a) && digits(b)).then_some((a.parse().ok()?, b.parse().ok()?))
}

fn parse_state_name(name: &str) -> Option<u32> {
    let n = name.strip_prefix("state-")?.strip_suffix(".mcap")?;
    (!n.is_empty() && n.bytes().all(|c| c.is_ascii_digit())).then(|| n.parse().ok())?
}

fn write_run_info(out: &mut McapOut, run: &RunInfo) -> Result<(), CheckpointError> {
    let mut metadata = run.metadata.clone();
    metadata.entry("physsplat_version".into()).or_insert_with(|| env!("CARGO_PKG_VERSION").into());
    let attachment = mcap::Attachment {
        log_time: 0,
        create_time: 0,
        name: SPEC_ATTACHMENT.into(),
        media_type: "application/toml".into(),
        data: Cow::Borrowed(run.spec_toml.as_bytes()),
    };
    let w = out.writer();
    let r = w
        .attach(&attachment)
        .and_then(|_| w.write_metadata(&Metadata { name: RUN_METADATA.into(), metadata }));
    r.map_err(|e| out.err(e))
}

/// The run information recorded in a segment or state file.
pub fn read_run_info(path: &Path) -> Result<RunInfo, CheckpointError> {
    let unusable = |r| CheckpointError::unusable(path, r);
    let mut f = McapIn::open(path).map_err(unusable)?;
    let spec = f.attachment(SPEC_ATTACHMENT).map_err(unusable)?;
    let metadata = f.metadata(RUN_METADATA).map_err(unusable)?;
    let (Some((_, spec)), Some(metadata)) = (spec, metadata) else {
        return Err(unusable(Unusable::Invalid("it has no job spec or run metadata".into())));
    };
    let spec_toml = String::from_utf8(spec)
        .map_err(|_| unusable(Unusable::Invalid("its job spec is not UTF-8".into())))?;
    Ok(RunInfo { spec_toml, metadata })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes `dir/state-FRAME.mcap` atomically and returns its path.
pub fn write_checkpoint(
    dir: &Path,
    checkpoint: &SolverCheckpoint,
    run: &RunInfo,
) -> Result<PathBuf, CheckpointError> {
    write_checkpoint_with(dir, checkpoint, run, STATE_COMPRESSION)
}

fn write_checkpoint_with(
    dir: &Path,
    checkpoint: &SolverCheckpoint,
    run: &RunInfo,
    compression: Compression,
) -> Result<PathBuf, CheckpointError> {
    let path = state_path(dir, checkpoint.frame);
    payload::check_state(checkpoint)
        .map_err(|problem| CheckpointError::BadState { path: path.clone(), problem })?;
    let mut buf = Vec::new();
    payload::encode_state(&mut buf, checkpoint);
    let sha = hex(&Sha256::digest(&buf));
    let mut out = McapOut::create(partial_path(&path), compression)?;
    write_run_info(&mut out, run)?;
    let t = segment::log_time(checkpoint.state.time);
    let s = &checkpoint.state;
    let metadata = BTreeMap::from([
        ("sha256".to_string(), sha),
        ("frame".to_string(), checkpoint.frame.to_string()),
        ("substep".to_string(), s.substep.to_string()),
        ("time".to_string(), format!("{:?}", s.time)),
        ("particles".to_string(), s.particles.len().to_string()),
        ("incremental".to_string(), checkpoint.incremental.is_some().to_string()),
        ("payload_bytes".to_string(), buf.len().to_string()),
    ]);
    let w = out.writer();
    let r = (|| {
        let schema = w.add_schema(STATE_SCHEMA, STATE_ENCODING, &payload::state_schema())?;
        let channel = w.add_channel(schema, STATE_TOPIC, STATE_ENCODING, &BTreeMap::new())?;
        let header = MessageHeader {
            channel_id: channel,
            sequence: checkpoint.frame,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, &buf)?;
        w.write_metadata(&Metadata { name: STATE_METADATA.into(), metadata })
    })();
    r.map_err(|e| out.err(e))?;
    drop(buf);
    out.finish(&path)?;
    Ok(path)
}

/// Reads and verifies one state file (SHA-256 of the payload against its metadata).
pub fn read_checkpoint(path: &Path, owner: Owner) -> Result<SolverCheckpoint, CheckpointError> {
    read_state(path, owner).map_err(|r| CheckpointError::unusable(path, r))
}

fn read_state(path: &Path, owner: Owner) -> Result<SolverCheckpoint, Unusable> {
    let invalid = |s: String| Unusable::Invalid(s);
    let mut f = McapIn::open(path)?;
    owner.check(&mut f)?;
    let (channel, schema, encoding) = f
        .channel(STATE_TOPIC)
        .ok_or_else(|| invalid(format!("it has no `{STATE_TOPIC}` channel")))?;
    if schema != STATE_SCHEMA || encoding != STATE_ENCODING {
        return Err(invalid(format!("`{STATE_TOPIC}` has schema `{schema}` ({encoding})")));
    }
    let meta = f
        .metadata(STATE_METADATA)?
        .ok_or_else(|| invalid(format!("it has no `{STATE_METADATA}` metadata")))?;
    let want = meta.get("sha256").cloned().unwrap_or_default();
    let data = single_message(&mut f, channel)?;
    let got = hex(&Sha256::digest(&data));
    if got != want {
        return Err(Unusable::BadChecksum(format!(
            "SHA-256 of the state is {got}, its metadata says {want:?}"
        )));
    }
    payload::decode_state(&data).map_err(Unusable::Payload)
}

/// The data of the one message of `channel` in a file that must hold exactly one.
fn single_message(f: &mut McapIn, channel: u16) -> Result<Vec<u8>, Unusable> {
    let mut chunks = f.summary.chunk_indexes.clone();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    let mut messages = Vec::new();
    for c in chunks.iter().filter(|c| {
        c.message_index_offsets.is_empty() || c.message_index_offsets.contains_key(&channel)
    }) {
        messages.extend(f.chunk_messages(c, |h| h.channel_id == channel)?);
    }
    let [(_, data)] = <[_; 1]>::try_from(messages)
        .map_err(|m| Unusable::Invalid(format!("it holds {} messages, not one", m.len())))?;
    Ok(data)
}

/// What a file in a run's folder is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    Segment { first: u32, last: u32 },
    State { frame: u32 },
}

/// One segment or state file and, when it cannot be used, why.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub path: PathBuf,
    pub kind: FileKind,
    pub problem: Option<Unusable>,
}

impl Entry {
    pub fn is_valid(&self) -> bool {
        self.problem.is_none()
    }
}

/// The files of a run's folder, each checked: segments by structure (footer, summary CRC,
/// channels, frame table; chunk CRCs are checked whenever a frame is read), states in full
/// (every byte against the SHA-256).
#[derive(Debug, Clone, Default)]
pub struct Listing {
    /// Sorted by first frame.
    pub segments: Vec<Entry>,
    /// Sorted by frame.
    pub states: Vec<Entry>,
    /// Leftovers of interrupted writes; [`clean`] deletes them.
    pub partials: Vec<PathBuf>,
}

impl Listing {
    /// Every unusable file.
    pub fn problems(&self) -> impl Iterator<Item = &Entry> {
        self.segments.iter().chain(&self.states).filter(|e| !e.is_valid())
    }

    /// The frames held without a gap by valid segments, starting at the first frame of the
    /// earliest segment file (valid or not: a broken first segment means nothing is done).
    pub fn frames_done(&self) -> Option<RangeInclusive<u32>> {
        let start =
            self.segments.iter().filter_map(|e| segment_range(e).map(|r| *r.start())).min()?;
        let mut end: Option<u32> = None;
        for e in self.segments.iter().filter(|e| e.is_valid()) {
            let Some(r) = segment_range(e) else { continue };
            let next = end.map_or(start, |x| x.saturating_add(1));
            if *r.start() > next {
                break;
            }
            end = Some(end.map_or(*r.end(), |x| x.max(*r.end())));
        }
        end.map(|e| start..=e)
    }

    /// The valid segment holding `frame`; of several, the one starting last (the newest write).
    pub fn segment_for(&self, frame: u32) -> Option<&Entry> {
        self.segments
            .iter()
            .rev()
            .filter(|e| e.is_valid())
            .find(|e| segment_range(e).is_some_and(|r| r.contains(&frame)))
    }
}

fn segment_range(e: &Entry) -> Option<RangeInclusive<u32>> {
    match e.kind {
        FileKind::Segment { first, last } => Some(first..=last),
        FileKind::State { .. } => None,
    }
}

/// The segment, state and partial files of `dir` by name, unchecked; an absent folder is empty.
fn list(dir: &Path) -> Result<Listing, CheckpointError> {
    let mut listing = Listing::default();
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(listing),
        Err(e) => return Err(CheckpointError::io("list", dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| CheckpointError::io("list", dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        if name.ends_with(atomic_file::PARTIAL_SUFFIX) {
            listing.partials.push(path);
        } else if let Some((first, last)) = parse_segment_name(&name) {
            listing.segments.push(Entry {
                path,
                kind: FileKind::Segment { first, last },
                problem: None,
            });
        } else if let Some(frame) = parse_state_name(&name) {
            listing.states.push(Entry { path, kind: FileKind::State { frame }, problem: None });
        }
    }
    listing.segments.sort_by_key(|e| match e.kind {
        FileKind::Segment { first, last } => (first, last),
        FileKind::State { frame } => (frame, frame),
    });
    listing.states.sort_by_key(state_frame);
    listing.partials.sort();
    Ok(listing)
}

fn state_frame(e: &Entry) -> u32 {
    match e.kind {
        FileKind::State { frame } => frame,
        FileKind::Segment { last, .. } => last,
    }
}

fn check_segment(e: &Entry, owner: Owner) -> Option<Unusable> {
    let FileKind::Segment { first, last } = e.kind else { return None };
    match SegmentReader::open(&e.path, owner) {
        Ok(r) if r.frames() == (first..=last) => None,
        Ok(r) => Some(Unusable::Invalid(format!(
            "it holds frames {}..={}, its name says {first}..={last}",
            r.frames().start(),
            r.frames().end()
        ))),
        Err(CheckpointError::Unusable { reason, .. }) => Some(reason),
        Err(other) => Some(Unusable::Unreadable(other.to_string())),
    }
}

fn check_state_file(e: &Entry, owner: Owner) -> (Option<Unusable>, Option<SolverCheckpoint>) {
    let frame = state_frame(e);
    match read_state(&e.path, owner) {
        Ok(c) if c.frame == frame => (None, Some(c)),
        Ok(c) => {
            let why = format!("it holds frame {}, its name says {frame}", c.frame);
            (Some(Unusable::Invalid(why)), None)
        }
        Err(reason) => (Some(reason), None),
    }
}

/// The run metadata a file records (backend, device, hashes, version), if it can be read.
pub fn run_metadata(path: &Path) -> Option<BTreeMap<String, String>> {
    McapIn::open(path).ok()?.metadata(RUN_METADATA).ok()?
}

/// Lists and checks every segment and state file in `dir` (an absent folder lists nothing).
pub fn scan(dir: &Path, owner: Owner) -> Result<Listing, CheckpointError> {
    let mut listing = list(dir)?;
    for e in &mut listing.segments {
        e.problem = check_segment(e, owner);
    }
    for e in &mut listing.states {
        e.problem = check_state_file(e, owner).0;
    }
    Ok(listing)
}

/// What a resume can start from.
#[derive(Debug, Clone)]
pub struct Resume {
    /// The newest usable state and its file.
    pub checkpoint: Option<(PathBuf, SolverCheckpoint)>,
    /// Newer states passed over, each with its reason (also logged as warnings).
    pub skipped: Vec<Entry>,
    /// The frames finished segments hold (see [`Listing::frames_done`]).
    pub frames_done: Option<RangeInclusive<u32>>,
}

/// Why a verified state at `frame` still cannot be resumed from: some frame up to it is in no
/// valid segment, so continuing would leave a gap in the output.
fn coverage_problem(frame: u32, done: &Option<RangeInclusive<u32>>) -> Option<Unusable> {
    match done {
        Some(d) if frame <= *d.end() => None,
        Some(d) => Some(Unusable::Invalid(format!(
            "frames {}..={frame} are not all in finished segments (done: {}..={})",
            d.end() + 1,
            d.start(),
            d.end()
        ))),
        None => {
            Some(Unusable::Invalid(format!("no finished segment holds the frames up to {frame}")))
        }
    }
}

/// The newest state that verifies and whose frames are all in finished segments. Newer states
/// that fail are returned in `skipped` and logged as warnings, never passed over silently.
pub fn latest_valid_checkpoint(dir: &Path, owner: Owner) -> Result<Resume, CheckpointError> {
    let mut listing = list(dir)?;
    for e in &mut listing.segments {
        e.problem = check_segment(e, owner);
    }
    let frames_done = listing.frames_done();
    let mut skipped = Vec::new();
    for mut e in listing.states.into_iter().rev() {
        let problem = match coverage_problem(state_frame(&e), &frames_done) {
            Some(p) => Some(p),
            None => match check_state_file(&e, owner) {
                (None, Some(c)) => {
                    return Ok(Resume { checkpoint: Some((e.path, c)), skipped, frames_done });
                }
                (p, _) => p,
            },
        };
        tracing::warn!(
            path = %e.path.display(),
            reason = %problem.as_ref().map(|p| p.to_string()).unwrap_or_default(),
            "skipping a checkpoint that cannot be resumed from"
        );
        e.problem = problem;
        skipped.push(e);
    }
    Ok(Resume { checkpoint: None, skipped, frames_done })
}

/// Reads frame `frame` from the finished segment of `dir` that holds it. Of several segments
/// holding it, the one starting last wins: a resumed run's segment over a stale one left by an
/// interrupted [`remove_after`]. To read many frames, open a [`SegmentReader`] once instead.
pub fn read_frame(dir: &Path, frame: u32, owner: Owner) -> Result<FrameState, CheckpointError> {
    let listing = list(dir)?;
    let mut last_err = None;
    for e in listing.segments.iter().rev() {
        let FileKind::Segment { first, last } = e.kind else { continue };
        if !(first..=last).contains(&frame) {
            continue;
        }
        match SegmentReader::open(&e.path, owner).and_then(|mut r| r.read_frame(frame)) {
            Ok(f) => return Ok(f),
            Err(err) => last_err = Some(err),
        }
    }
    Err(last_err.unwrap_or(CheckpointError::NoSuchFrame { dir: dir.to_path_buf(), frame }))
}

/// Deletes all but the newest `keep` resumable states (`keep` = 0 keeps all). Only states older
/// than the oldest kept one go, so the newest file is never deleted, and unusable newer states
/// stay for [`scan`] to report. Returns the deleted files.
pub fn prune_states(
    dir: &Path,
    keep: usize,
    owner: Owner,
) -> Result<Vec<PathBuf>, CheckpointError> {
    if keep == 0 {
        return Ok(Vec::new());
    }
    let mut listing = list(dir)?;
    for e in &mut listing.segments {
        e.problem = check_segment(e, owner);
    }
    let done = listing.frames_done();
    let mut kept = 0;
    let mut deleted = Vec::new();
    for e in listing.states.iter().rev() {
        if kept < keep {
            let usable = coverage_problem(state_frame(e), &done).is_none()
                && check_state_file(e, owner).0.is_none();
            kept += usable as usize;
        } else {
            fs::remove_file(&e.path).map_err(|err| CheckpointError::io("delete", &e.path, err))?;
            deleted.push(e.path.clone());
        }
    }
    Ok(deleted)
}

/// Deletes leftover partial files in `dir`, returning how many.
pub fn clean(dir: &Path) -> Result<usize, CheckpointError> {
    atomic_file::remove_partials(dir).map_err(|e| CheckpointError::io("clean", dir, e))
}

/// Prepares `dir` for a resume after `frame`: deletes states after it and segments that start
/// after it, and cuts a segment that runs past it down to its frames up to `frame` (a new file,
/// written atomically, before the old one is deleted). Returns the deleted files.
pub fn remove_after(dir: &Path, frame: u32, owner: Owner) -> Result<Vec<PathBuf>, CheckpointError> {
    let listing = list(dir)?;
    let mut deleted = Vec::new();
    let mut delete = |path: &Path| -> Result<(), CheckpointError> {
        fs::remove_file(path).map_err(|e| CheckpointError::io("delete", path, e))?;
        deleted.push(path.to_path_buf());
        Ok(())
    };
    for e in &listing.states {
        if state_frame(e) > frame {
            delete(&e.path)?;
        }
    }
    for e in &listing.segments {
        let FileKind::Segment { first, last } = e.kind else { continue };
        if first > frame {
            delete(&e.path)?;
        } else if last > frame {
            SegmentReader::open(&e.path, owner)?.copy_prefix(dir, frame)?;
            delete(&e.path)?;
        }
    }
    Ok(deleted)
}
