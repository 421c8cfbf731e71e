//! Segment files: the per-frame render state, point cloud and statistics of frames first..=last.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use super::error::{CheckpointError, Unusable};
use super::mcapio::{Compression, McapIn, McapOut};
use super::{
    FRAME_ENCODING, FRAME_SCHEMA, FRAME_TOPIC, POINTS_TOPIC, SEGMENT_COMPRESSION, SEGMENT_METADATA,
    STATS_SCHEMA, STATS_TOPIC,
};
use super::{FrameState, Owner, RunInfo, foxglove, payload};
use crate::atomic_file::partial_path;

/// Log time of a simulated time: nanoseconds, rounded, clamped to be non-negative.
pub(super) fn log_time(time: f64) -> u64 {
    (time * 1e9).round().max(0.0) as u64
}

/// Writes the frames of one segment; [`SegmentWriter::finish`] renames it to `seg-FIRST-LAST.mcap`.
/// Dropped unfinished (an error, a panic), it deletes its partial file.
pub struct SegmentWriter {
    dir: PathBuf,
    first: u32,
    out: McapOut,
    frame_channel: u16,
    points_channel: u16,
    stats_channel: u16,
    log_times: Vec<u64>,
    buf: Vec<u8>,
    precision: payload::Precision,
}

impl SegmentWriter {
    /// Starts a segment whose first frame is `first_frame`, in `dir` (created if needed).
    pub fn create(dir: &Path, first_frame: u32, run: &RunInfo) -> Result<Self, CheckpointError> {
        Self::create_with(dir, first_frame, run, SEGMENT_COMPRESSION)
    }

    pub(super) fn create_with(
        dir: &Path,
        first_frame: u32,
        run: &RunInfo,
        compression: Compression,
    ) -> Result<Self, CheckpointError> {
        let tmp = partial_path(&dir.join(format!("seg-{first_frame:05}.mcap")));
        let mut out = McapOut::create(tmp, compression)?;
        let (frame_channel, points_channel, stats_channel) = {
            let w = out.writer();
            let ids = (|| {
                let s = w.add_schema(FRAME_SCHEMA, FRAME_ENCODING, &payload::frame_schema())?;
                let frame = w.add_channel(s, FRAME_TOPIC, FRAME_ENCODING, &BTreeMap::new())?;
                let s = w.add_schema(
                    foxglove::SCHEMA_NAME,
                    foxglove::ENCODING,
                    &foxglove::descriptor_set(),
                )?;
                let points =
                    w.add_channel(s, POINTS_TOPIC, foxglove::ENCODING, &BTreeMap::new())?;
                let s = w.add_schema(STATS_SCHEMA, "jsonschema", STATS_JSON_SCHEMA.as_bytes())?;
                let stats = w.add_channel(s, STATS_TOPIC, "json", &BTreeMap::new())?;
                Ok((frame, points, stats))
            })();
            ids.map_err(|e| out.err(e))?
        };
        super::write_run_info(&mut out, run)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            first: first_frame,
            out,
            frame_channel,
            points_channel,
            stats_channel,
            log_times: Vec::new(),
            buf: Vec::new(),
            precision: payload::Precision::F32,
        })
    }

    /// Stores this segment's frames at `precision` (f32 unless set).
    pub fn with_precision(mut self, precision: payload::Precision) -> Self {
        self.precision = precision;
        self
    }

    /// The frame the next [`write_frame`](Self::write_frame) must carry.
    pub fn next_frame(&self) -> u32 {
        self.first + self.log_times.len() as u32
    }

    /// Appends one frame: its render state, its point cloud (`colours`: RGBA per Gaussian, e.g.
    /// from the SH DC term) and its statistics. Frames must be consecutive.
    pub fn write_frame(
        &mut self,
        frame: &FrameState,
        colours: &[[u8; 4]],
        stats: &serde_json::Value,
    ) -> Result<(), CheckpointError> {
        let n = frame.positions.len();
        let bad = |what: String| CheckpointError::BadInput { path: self.out.tmp.clone(), what };
        if frame.frame != self.next_frame() {
            return Err(bad(format!(
                "frame {} given where frame {} comes next (a segment holds consecutive frames)",
                frame.frame,
                self.next_frame()
            )));
        }
        if frame.covariances.len() != n
            || !(frame.rotations.is_empty() || frame.rotations.len() == n)
        {
            return Err(bad(format!(
                "frame {}: {n} positions, {} covariances, {} rotations (rotations may be empty)",
                frame.frame,
                frame.covariances.len(),
                frame.rotations.len()
            )));
        }
        if colours.len() != n {
            return Err(bad(format!(
                "frame {}: {} colours for {n} Gaussians",
                frame.frame,
                colours.len()
            )));
        }
        let t = log_time(frame.time);
        if self.log_times.last().is_some_and(|&last| t <= last) {
            return Err(bad(format!(
                "frame {}: time {} does not advance",
                frame.frame, frame.time
            )));
        }
        let header = |channel_id| MessageHeader {
            channel_id,
            sequence: frame.frame,
            log_time: t,
            publish_time: t,
        };
        payload::encode_frame(&mut self.buf, frame, self.precision);
        let (fc, pc, sc) = (self.frame_channel, self.points_channel, self.stats_channel);
        let w = self.out.writer();
        let mut result = w.write_to_known_channel(&header(fc), &self.buf);
        if result.is_ok() {
            foxglove::encode_point_cloud(&mut self.buf, t, &frame.positions, colours);
            result = w.write_to_known_channel(&header(pc), &self.buf);
        }
        if result.is_ok() {
            let json = serde_json::to_vec(stats).unwrap_or_else(|_| b"{}".to_vec());
            result = w.write_to_known_channel(&header(sc), &json);
        }
        result.map_err(|e| self.out.err(e))?;
        self.log_times.push(t);
        Ok(())
    }

    /// Finishes the file (summary, indexes, fsync) and renames it to its final name, returned.
    pub fn finish(mut self) -> Result<PathBuf, CheckpointError> {
        let Some(last) = self.next_frame().checked_sub(1).filter(|_| !self.log_times.is_empty())
        else {
            return Err(CheckpointError::BadInput {
                path: self.out.tmp.clone(),
                what: "a segment needs at least one frame".into(),
            });
        };
        let path = super::segment_path(&self.dir, self.first, last);
        let meta = segment_metadata(self.first, last, &self.log_times);
        self.out.writer().write_metadata(&meta).map_err(|e| self.out.err(e))?;
        self.out.finish(&path)?;
        Ok(path)
    }
}

const STATS_JSON_SCHEMA: &str = r#"{
  "title": "physsplat.Stats",
  "description": "Per-frame simulation statistics (energy, max speed, particles clamped, ...)",
  "type": "object"
}"#;

fn segment_metadata(first: u32, last: u32, log_times: &[u64]) -> Metadata {
    let times: Vec<String> = log_times.iter().map(|t| t.to_string()).collect();
    Metadata {
        name: SEGMENT_METADATA.into(),
        metadata: BTreeMap::from([
            ("first_frame".into(), first.to_string()),
            ("last_frame".into(), last.to_string()),
            ("log_times_ns".into(), times.join(" ")),
        ]),
    }
}

/// A finished segment opened for reading frames through its chunk index.
pub struct SegmentReader {
    path: PathBuf,
    file: McapIn,
    first: u32,
    log_times: Vec<u64>,
    frame_channel: u16,
}

impl SegmentReader {
    /// Opens and checks a segment: footer, summary CRC, channels and schemas, frame table.
    pub fn open(path: &Path, owner: Owner) -> Result<Self, CheckpointError> {
        Self::open_checked(path, owner).map_err(|r| CheckpointError::unusable(path, r))
    }

    fn open_checked(path: &Path, owner: Owner) -> Result<Self, Unusable> {
        let mut file = McapIn::open(path)?;
        owner.check(&mut file)?;
        let invalid = |s: String| Unusable::Invalid(s);
        let expect = [
            (FRAME_TOPIC, FRAME_SCHEMA, FRAME_ENCODING),
            (POINTS_TOPIC, foxglove::SCHEMA_NAME, foxglove::ENCODING),
            (STATS_TOPIC, STATS_SCHEMA, "jsonschema"),
        ];
        let mut frame_channel = 0;
        for (topic, schema, encoding) in expect {
            let (id, name, enc) = file
                .channel(topic)
                .ok_or_else(|| invalid(format!("it has no `{topic}` channel")))?;
            if name != schema || enc != encoding {
                return Err(invalid(format!("`{topic}` has schema `{name}` ({enc})")));
            }
            if topic == FRAME_TOPIC {
                frame_channel = id;
            }
        }
        let meta = file
            .metadata(SEGMENT_METADATA)?
            .ok_or_else(|| invalid(format!("it has no `{SEGMENT_METADATA}` metadata")))?;
        let num = |key: &str| -> Result<u32, Unusable> {
            meta.get(key)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| invalid(format!("metadata `{key}` is missing or not a number")))
        };
        let (first, last) = (num("first_frame")?, num("last_frame")?);
        let log_times: Vec<u64> = meta
            .get("log_times_ns")
            .map(|s| s.split_whitespace().map(|t| t.parse().ok()).collect::<Option<Vec<u64>>>())
            .unwrap_or_default()
            .ok_or_else(|| invalid("metadata `log_times_ns` is not a list of numbers".into()))?;
        if last < first || log_times.len() as u64 != (last - first) as u64 + 1 {
            return Err(invalid(format!(
                "its frame table lists {} times for frames {first}..={last}",
                log_times.len()
            )));
        }
        let count = file
            .summary
            .stats
            .as_ref()
            .and_then(|s| s.channel_message_counts.get(&frame_channel).copied());
        if count != Some(log_times.len() as u64) {
            return Err(invalid(format!(
                "its statistics count {count:?} frame messages for {} frames",
                log_times.len()
            )));
        }
        Ok(Self { path: path.to_path_buf(), file, first, log_times, frame_channel })
    }

    pub fn frames(&self) -> RangeInclusive<u32> {
        self.first..=self.first + self.log_times.len() as u32 - 1
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads frame `frame` through the chunk index: only the chunks whose time range holds the
    /// frame's log time are read (and CRC-checked).
    pub fn read_frame(&mut self, frame: u32) -> Result<FrameState, CheckpointError> {
        let decoded = self.message(frame, self.frame_channel, payload::decode_frame)?;
        let f = decoded.map_err(|e| self.unusable(Unusable::Payload(e)))?;
        if f.frame != frame {
            let why = format!("the message for frame {frame} holds frame {}", f.frame);
            return Err(self.unusable(Unusable::Invalid(why)));
        }
        Ok(f)
    }

    /// The statistics JSON of frame `frame`.
    pub fn read_stats(&mut self, frame: u32) -> Result<serde_json::Value, CheckpointError> {
        let id = self.file.channel(STATS_TOPIC).map(|c| c.0).unwrap_or(0);
        self.message(frame, id, |d| serde_json::from_slice::<serde_json::Value>(d))?
            .map_err(|e| self.unusable(Unusable::Invalid(format!("stats of frame {frame}: {e}"))))
    }

    fn unusable(&self, reason: Unusable) -> CheckpointError {
        CheckpointError::unusable(&self.path, reason)
    }

    /// `decode` of the message of `channel` for `frame`, decoded where it lies in its chunk.
    fn message<T>(
        &mut self,
        frame: u32,
        channel: u16,
        decode: impl Fn(&[u8]) -> T,
    ) -> Result<T, CheckpointError> {
        if !self.frames().contains(&frame) {
            let dir = self.path.parent().unwrap_or(Path::new("")).to_path_buf();
            return Err(CheckpointError::NoSuchFrame { dir, frame });
        }
        let t = self.log_times[(frame - self.first) as usize];
        let mut chunks: Vec<_> = self
            .file
            .summary
            .chunk_indexes
            .iter()
            .filter(|c| c.message_start_time <= t && t <= c.message_end_time)
            .filter(|c| {
                c.message_index_offsets.is_empty() || c.message_index_offsets.contains_key(&channel)
            })
            .cloned()
            .collect();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        for c in &chunks {
            let mut found = None;
            self.file
                .visit_chunk(c, |h, data| {
                    let wanted = h.channel_id == channel && h.sequence == frame && h.log_time == t;
                    if wanted && found.is_none() {
                        found = Some(decode(data));
                    }
                })
                .map_err(|r| self.unusable(r))?;
            if let Some(decoded) = found {
                return Ok(decoded);
            }
        }
        let why = format!("frame {frame} is in its frame table but in none of its chunks");
        Err(self.unusable(Unusable::Invalid(why)))
    }

    /// Copies frames first..=`last` (and the run's attachment and metadata) into a new segment in
    /// `dir`, returning its path; used when a resume starts inside this segment.
    pub(super) fn copy_prefix(
        &mut self,
        dir: &Path,
        last: u32,
    ) -> Result<PathBuf, CheckpointError> {
        if !self.frames().contains(&last) {
            return Err(CheckpointError::NoSuchFrame { dir: self.path.clone(), frame: last });
        }
        let keep = (last - self.first) as usize + 1;
        let t_last = self.log_times[keep - 1];
        let path = super::segment_path(dir, self.first, last);
        let mut out = McapOut::create(partial_path(&path), SEGMENT_COMPRESSION)?;
        let mut channels: Vec<_> = self.file.summary.channels.values().cloned().collect();
        channels.sort_by_key(|c| c.id);
        let mut ids = HashMap::new();
        for c in channels {
            let w = out.writer();
            let added = (|| {
                let schema = match &c.schema {
                    Some(s) => w.add_schema(&s.name, &s.encoding, &s.data)?,
                    None => 0,
                };
                w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
            })();
            ids.insert(c.id, added.map_err(|e| out.err(e))?);
        }
        let names: Vec<String> =
            self.file.summary.attachment_indexes.iter().map(|a| a.name.clone()).collect();
        for name in names {
            if let Some((media_type, data)) =
                self.file.attachment(&name).map_err(|r| self.unusable(r))?
            {
                let a = mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name,
                    media_type,
                    data: Cow::Owned(data),
                };
                out.writer().attach(&a).map_err(|e| out.err(e))?;
            }
        }
        let names: Vec<String> =
            self.file.summary.metadata_indexes.iter().map(|m| m.name.clone()).collect();
        for name in names.into_iter().filter(|n| n != SEGMENT_METADATA) {
            if let Some(metadata) = self.file.metadata(&name).map_err(|r| self.unusable(r))? {
                out.writer()
                    .write_metadata(&Metadata { name, metadata })
                    .map_err(|e| out.err(e))?;
            }
        }
        let mut chunks: Vec<_> = self
            .file
            .summary
            .chunk_indexes
            .iter()
            .filter(|c| c.message_start_time <= t_last)
            .cloned()
            .collect();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        for c in &chunks {
            let msgs = self
                .file
                .chunk_messages(c, |h| h.sequence <= last && h.log_time <= t_last)
                .map_err(|r| self.unusable(r))?;
            for (h, data) in msgs {
                let Some(&channel_id) = ids.get(&h.channel_id) else { continue };
                let h = MessageHeader { channel_id, ..h };
                out.writer().write_to_known_channel(&h, &data).map_err(|e| out.err(e))?;
            }
        }
        let meta = segment_metadata(self.first, last, &self.log_times[..keep]);
        out.writer().write_metadata(&meta).map_err(|e| out.err(e))?;
        out.finish(&path)?;
        Ok(path)
    }
}
