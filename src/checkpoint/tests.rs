//! Tests of the checkpoint files as a whole: round trips, what other MCAP readers see, and what
//! happens to damaged, partial and stale files.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use glam::{Mat3, Quat, Vec3};

use super::*;
use crate::physics::{Particles, PlasticState};

/// splitmix64: reproducible test data without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Any f32 bit pattern except NaN (infinities, subnormals and -0 included).
    fn bits(&mut self) -> f32 {
        loop {
            let f = f32::from_bits(self.next() as u32);
            if !f.is_nan() {
                return f;
            }
        }
    }

    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }

    fn vec3(&mut self) -> Vec3 {
        Vec3::new(self.bits(), self.bits(), self.bits())
    }

    fn mat3(&mut self) -> Mat3 {
        Mat3::from_cols(self.vec3(), self.vec3(), self.vec3())
    }
}

fn random_checkpoint(rng: &mut Rng, frame: u32, n: usize, incremental: bool) -> SolverCheckpoint {
    let mut p = Particles::default();
    for _ in 0..n {
        p.x.push(rng.vec3());
        p.v.push(rng.vec3());
        p.c.push(rng.mat3());
        p.f.push(rng.mat3());
        p.plastic.push(PlasticState { yield_stress: rng.bits(), log_jp: rng.bits() });
        p.volume0.push(rng.bits());
        p.mass.push(rng.bits());
        p.material.push(rng.next() as u32);
        p.id.push(rng.next() as u32);
    }
    let time = loop {
        let t = f64::from_bits(rng.next());
        if !t.is_nan() {
            break t;
        }
    };
    let incremental = incremental.then(|| IncrementalState {
        covariances: (0..n + 3).map(|_| Covariance([0; 6].map(|_| rng.bits()))).collect(),
        rotations: (0..n + 3).map(|_| rng.mat3()).collect(),
    });
    SolverCheckpoint {
        frame,
        state: SimState { particles: p, time, substep: rng.next() },
        incremental,
    }
}

/// Every number of a checkpoint as raw bits: equality here is bit-exactness (-0 ≠ 0).
fn fingerprint(c: &SolverCheckpoint) -> Vec<u64> {
    let p = &c.state.particles;
    let mut out = vec![c.frame as u64, c.state.substep, c.state.time.to_bits(), p.len() as u64];
    let mut f32s = |xs: &mut dyn Iterator<Item = f32>| out.extend(xs.map(|x| x.to_bits() as u64));
    f32s(&mut p.x.iter().chain(&p.v).flat_map(|v| v.to_array()));
    f32s(&mut p.c.iter().chain(&p.f).flat_map(|m| m.to_cols_array()));
    f32s(&mut p.plastic.iter().flat_map(|s| [s.yield_stress, s.log_jp]));
    f32s(&mut p.volume0.iter().chain(&p.mass).copied());
    if let Some(inc) = &c.incremental {
        f32s(&mut inc.covariances.iter().flat_map(|c| c.0));
        f32s(&mut inc.rotations.iter().flat_map(|m| m.to_cols_array()));
    }
    out.extend(p.material.iter().chain(&p.id).map(|&v| v as u64));
    out.push(c.incremental.is_some() as u64);
    out
}

fn run_info() -> RunInfo {
    RunInfo {
        spec_toml: "[output]\nname = \"test\"\n".into(),
        metadata: BTreeMap::from([
            ("inputs_hash".into(), "0123abcd".into()),
            ("backend".into(), "cpu".into()),
            ("device".into(), "test machine".into()),
        ]),
    }
}

fn random_frame(
    rng: &mut Rng,
    frame: u32,
    n: usize,
    rotations: bool,
) -> (FrameState, Vec<[u8; 4]>) {
    let f = FrameState {
        frame,
        time: frame as f64 / 24.0,
        positions: (0..n).map(|_| Vec3::new(rng.unit(), rng.unit(), rng.unit())).collect(),
        covariances: (0..n).map(|_| Covariance([0; 6].map(|_| rng.unit()))).collect(),
        rotations: if rotations {
            (0..n)
                .map(|_| {
                    Quat::from_xyzw(rng.unit(), rng.unit(), rng.unit(), rng.unit()).normalize()
                })
                .collect()
        } else {
            Vec::new()
        },
    };
    let colours = (0..n).map(|_| (rng.next() as u32).to_le_bytes()).collect();
    (f, colours)
}

fn stats_of(frame: u32) -> serde_json::Value {
    serde_json::json!({ "frame": frame, "max_speed": frame as f64 * 0.5, "clamped": 0 })
}

/// Writes frames first..=last (n Gaussians each) as one segment, returning the frames.
fn write_segment(dir: &Path, first: u32, last: u32, n: usize, rng: &mut Rng) -> Vec<FrameState> {
    let mut w = SegmentWriter::create(dir, first, &run_info()).unwrap();
    let mut frames = Vec::new();
    for k in first..=last {
        let (f, colours) = random_frame(rng, k, n, k % 2 == 0);
        w.write_frame(&f, &colours, &stats_of(k)).unwrap();
        frames.push(f);
    }
    assert_eq!(w.finish().unwrap(), segment_path(dir, first, last));
    frames
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into())
        .collect();
    v.sort();
    v
}

#[test]
fn state_round_trip_is_bit_exact_with_and_without_incremental_state() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(1);
    for (frame, incremental) in [(3, false), (4, true)] {
        let c = random_checkpoint(&mut rng, frame, 257, incremental);
        let path = write_checkpoint(dir.path(), &c, &run_info()).unwrap();
        assert_eq!(path, state_path(dir.path(), frame));
        let back = read_checkpoint(&path, Owner::ANY).unwrap();
        assert_eq!(fingerprint(&back), fingerprint(&c));
        assert_eq!(back, c);
        assert_eq!(back.incremental.is_some(), incremental);
    }
    // Uncompressed chunks read the same (other tools may rewrite files without compression).
    let c = random_checkpoint(&mut rng, 6, 100, true);
    let path = write_checkpoint_with(dir.path(), &c, &run_info(), Compression::None).unwrap();
    assert_eq!(fingerprint(&read_checkpoint(&path, Owner::ANY).unwrap()), fingerprint(&c));
    fs::remove_file(path).unwrap();
    // An empty state is a state too.
    let mut c = random_checkpoint(&mut rng, 5, 0, true);
    c.incremental = Some(IncrementalState { covariances: vec![], rotations: vec![] });
    let back = read_checkpoint(&write_checkpoint(dir.path(), &c, &run_info()).unwrap(), Owner::ANY)
        .unwrap();
    assert_eq!(fingerprint(&back), fingerprint(&c));
    assert_eq!(names(dir.path()), ["state-00003.mcap", "state-00004.mcap", "state-00005.mcap"]);
}

#[test]
fn files_of_another_job_are_not_usable_for_this_one() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(7);
    let state =
        write_checkpoint(dir.path(), &random_checkpoint(&mut rng, 2, 10, false), &run_info())
            .unwrap();
    write_segment(dir.path(), 0, 2, 10, &mut rng);
    // The job that wrote them.
    read_checkpoint(&state, Owner::job("0123abcd")).unwrap();
    read_frame(dir.path(), 1, Owner::job("0123abcd")).unwrap();
    // Another job: every reader refuses, naming both hashes.
    let e = read_checkpoint(&state, Owner::job("ffff")).unwrap_err().to_string();
    assert!(e.contains("another job") && e.contains("0123abcd") && e.contains("ffff"), "{e}");
    assert!(read_frame(dir.path(), 1, Owner::job("ffff")).is_err());
    let resume = latest_valid_checkpoint(dir.path(), Owner::job("ffff")).unwrap();
    assert!(resume.checkpoint.is_none() && resume.frames_done.is_none());
    let listing = scan(dir.path(), Owner::job("ffff")).unwrap();
    assert_eq!(listing.problems().count(), 2);
    // A file that records no inputs hash cannot be shown to be this job's.
    let bare = RunInfo { spec_toml: String::new(), metadata: BTreeMap::new() };
    let c = random_checkpoint(&mut rng, 5, 10, false);
    let path = write_checkpoint(dir.path(), &c, &bare).unwrap();
    let e = read_checkpoint(&path, Owner::job("0123abcd")).unwrap_err().to_string();
    assert!(e.contains("records no inputs hash"), "{e}");
    read_checkpoint(&path, Owner::ANY).unwrap();
}

#[test]
fn mismatched_arrays_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = random_checkpoint(&mut Rng(2), 1, 10, false);
    c.state.particles.mass.pop();
    let err = write_checkpoint(dir.path(), &c, &run_info()).unwrap_err();
    assert!(err.to_string().contains("mass"), "{err}");
    assert!(names(dir.path()).is_empty());
}

#[test]
fn frame_round_trip_through_the_index() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(3);
    let frames = write_segment(dir.path(), 7, 11, 100, &mut rng);
    for f in &frames {
        assert_eq!(&read_frame(dir.path(), f.frame, Owner::ANY).unwrap(), f);
    }
    // The same without compression.
    let raw = tempfile::tempdir().unwrap();
    let mut w = SegmentWriter::create_with(raw.path(), 7, &run_info(), Compression::None).unwrap();
    let (f, colours) = random_frame(&mut rng, 7, 100, true);
    w.write_frame(&f, &colours, &stats_of(7)).unwrap();
    w.finish().unwrap();
    assert_eq!(read_frame(raw.path(), 7, Owner::ANY).unwrap(), f);
    let mut r = SegmentReader::open(&segment_path(dir.path(), 7, 11), Owner::ANY).unwrap();
    assert_eq!(r.frames(), 7..=11);
    assert_eq!(r.read_stats(9).unwrap(), stats_of(9));
    assert!(frames[0].rotations.is_empty() != frames[1].rotations.is_empty());
    assert!(matches!(
        read_frame(dir.path(), 12, Owner::ANY),
        Err(CheckpointError::NoSuchFrame { frame: 12, .. })
    ));
    assert!(matches!(r.read_frame(6), Err(CheckpointError::NoSuchFrame { .. })));
}

#[test]
fn segment_writer_refuses_bad_frames() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(4);
    let mut w = SegmentWriter::create(dir.path(), 1, &run_info()).unwrap();
    let (f, colours) = random_frame(&mut rng, 2, 5, true);
    assert!(w.write_frame(&f, &colours, &stats_of(2)).is_err(), "frame 2 before frame 1");
    let (f, colours) = random_frame(&mut rng, 1, 5, true);
    assert!(w.write_frame(&f, &colours[..4], &stats_of(1)).is_err(), "too few colours");
    w.write_frame(&f, &colours, &stats_of(1)).unwrap();
    let mut same_time = random_frame(&mut rng, 2, 5, true).0;
    same_time.time = f.time;
    assert!(w.write_frame(&same_time, &colours, &stats_of(2)).is_err(), "time must advance");
    assert_eq!(w.finish().unwrap(), segment_path(dir.path(), 1, 1));
    let empty = SegmentWriter::create(dir.path(), 2, &run_info()).unwrap();
    assert!(empty.finish().is_err());
    assert_eq!(names(dir.path()), ["seg-00001-00001.mcap"]);
}

/// (topic, schema name, schema encoding, message encoding) of every channel, by the mcap crate.
fn channel_table(summary: &mcap::Summary) -> BTreeSet<(String, String, String, String)> {
    summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().unwrap();
            (c.topic.clone(), s.name.clone(), s.encoding.clone(), c.message_encoding.clone())
        })
        .collect()
}

fn table(rows: &[(&str, &str, &str, &str)]) -> BTreeSet<(String, String, String, String)> {
    rows.iter().map(|r| (r.0.into(), r.1.into(), r.2.into(), r.3.into())).collect()
}

fn check_run_info(bytes: &[u8], summary: &mcap::Summary, extra_metadata: &str) {
    let attachments: Vec<&str> =
        summary.attachment_indexes.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(attachments, [SPEC_ATTACHMENT]);
    let a = mcap::read::attachment(bytes, &summary.attachment_indexes[0]).unwrap();
    assert_eq!(a.data.as_ref(), run_info().spec_toml.as_bytes());
    assert_eq!(a.media_type, "application/toml");
    let meta: BTreeSet<&str> = summary.metadata_indexes.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(meta, BTreeSet::from([RUN_METADATA, extra_metadata]));
    let idx = summary.metadata_indexes.iter().find(|m| m.name == RUN_METADATA).unwrap();
    let m = mcap::read::metadata(bytes, idx).unwrap().metadata;
    assert_eq!(m["inputs_hash"], "0123abcd");
    assert_eq!(m["device"], "test machine");
    assert_eq!(m["physsplat_version"], env!("CARGO_PKG_VERSION"));
}

/// All messages, read with the mcap crate's sans-io IndexedReader from the summary's indexes.
fn indexed_messages(bytes: &[u8], summary: &mcap::Summary) -> Vec<(String, u64, Vec<u8>)> {
    use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader};
    let mut reader = IndexedReader::new(summary).unwrap();
    let mut out = Vec::new();
    let mut pending = None;
    loop {
        if let Some((offset, length)) = pending.take() {
            let o = offset as usize;
            reader.insert_chunk_record_data(offset, &bytes[o..o + length]).unwrap();
        }
        match reader.next_event() {
            None => break,
            Some(Ok(IndexedReadEvent::ReadChunkRequest { offset, length })) => {
                pending = Some((offset, length))
            }
            Some(Ok(IndexedReadEvent::Message { header, data })) => {
                let topic = summary.channels[&header.channel_id].topic.clone();
                out.push((topic, header.log_time, data.to_vec()));
            }
            Some(Err(e)) => panic!("{e}"),
        }
    }
    out
}

#[test]
fn segment_opens_with_the_mcap_crate_with_the_documented_channels() {
    let dir = tempfile::tempdir().unwrap();
    let frames = write_segment(dir.path(), 1, 3, 50, &mut Rng(5));
    let bytes = fs::read(segment_path(dir.path(), 1, 3)).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(
        channel_table(&summary),
        table(&[
            (FRAME_TOPIC, FRAME_SCHEMA, FRAME_ENCODING, FRAME_ENCODING),
            (POINTS_TOPIC, "foxglove.PointCloud", "protobuf", "protobuf"),
            (STATS_TOPIC, STATS_SCHEMA, "jsonschema", "json"),
        ])
    );
    assert_eq!(summary.schemas.len(), 3);
    check_run_info(&bytes, &summary, SEGMENT_METADATA);
    // The linear reader, with chunk CRCs checked, sees 3 messages a frame in log-time order.
    let options = mcap::read::Options::ValidateChunkCrcs.into();
    let linear: Vec<_> = mcap::MessageStream::new_with_options(&bytes, options)
        .unwrap()
        .map(|m| m.unwrap())
        .map(|m| (m.channel.topic.clone(), m.log_time, m.data.into_owned()))
        .collect();
    assert_eq!(linear.len(), 9);
    let mut indexed = indexed_messages(&bytes, &summary);
    indexed.sort_by_key(|m| m.1);
    let mut sorted = linear.clone();
    sorted.sort_by_key(|m| m.1);
    assert_eq!(
        indexed.iter().map(|m| (&m.0, m.1)).collect::<BTreeSet<_>>(),
        sorted.iter().map(|m| (&m.0, m.1)).collect::<BTreeSet<_>>()
    );
    for (topic, t, data) in &linear {
        let f = frames.iter().find(|f| segment::log_time(f.time) == *t).unwrap();
        match topic.as_str() {
            FRAME_TOPIC => {
                assert_eq!(&payload::decode_frame(data).unwrap(), f);
                // The documented order of a rotation is [w, x, y, z].
                let raw = layout::decode(data).unwrap().array("rotations", layout::DType::F32, 4);
                if let Some(q) = f.rotations.first() {
                    assert_eq!(layout::f32_at(raw.unwrap().bytes, 0), q.w);
                }
            }
            STATS_TOPIC => {
                assert_eq!(
                    serde_json::from_slice::<serde_json::Value>(data).unwrap(),
                    stats_of(f.frame)
                )
            }
            POINTS_TOPIC => {
                let mut want = Vec::new();
                let black = vec![[0; 4]; f.positions.len()];
                foxglove::encode_point_cloud(&mut want, *t, &f.positions, &black);
                // The same message but for the colour bytes: check the size and every point's xyz.
                assert_eq!(want.len(), data.len());
                let top = foxglove::wire::fields(data).unwrap();
                let points = foxglove::wire::bytes(&top, 6)[0];
                assert_eq!(points.len(), 16 * f.positions.len());
                for (pt, p) in points.chunks_exact(16).zip(&f.positions) {
                    let x = f32::from_le_bytes(pt[0..4].try_into().unwrap());
                    let z = f32::from_le_bytes(pt[8..12].try_into().unwrap());
                    assert_eq!((x, z), (p.x, p.z));
                }
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    // The schema data of the point cloud is the descriptor set.
    let points_schema = summary.schemas.values().find(|s| s.name == "foxglove.PointCloud").unwrap();
    assert_eq!(points_schema.data.as_ref(), foxglove::descriptor_set().as_slice());
}

#[test]
fn point_cloud_in_the_file_carries_the_callers_colours() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(6);
    let mut w = SegmentWriter::create(dir.path(), 0, &run_info()).unwrap();
    let (f, colours) = random_frame(&mut rng, 0, 9, false);
    w.write_frame(&f, &colours, &stats_of(0)).unwrap();
    let bytes = fs::read(w.finish().unwrap()).unwrap();
    let msg = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .find(|m| m.channel.topic == POINTS_TOPIC)
        .unwrap();
    let top = foxglove::wire::fields(&msg.data).unwrap();
    let points = foxglove::wire::bytes(&top, 6)[0];
    for (pt, c) in points.chunks_exact(16).zip(&colours) {
        assert_eq!(&pt[12..16], c);
    }
}

#[test]
fn state_file_opens_with_the_mcap_crate_with_the_documented_channel() {
    let dir = tempfile::tempdir().unwrap();
    let c = random_checkpoint(&mut Rng(7), 2, 40, true);
    let bytes = fs::read(write_checkpoint(dir.path(), &c, &run_info()).unwrap()).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(
        channel_table(&summary),
        table(&[(STATE_TOPIC, STATE_SCHEMA, STATE_ENCODING, STATE_ENCODING)])
    );
    check_run_info(&bytes, &summary, STATE_METADATA);
    let msgs = indexed_messages(&bytes, &summary);
    assert_eq!(msgs.len(), 1);
    let idx = summary.metadata_indexes.iter().find(|m| m.name == STATE_METADATA).unwrap();
    let meta = mcap::read::metadata(&bytes, idx).unwrap().metadata;
    assert_eq!(meta["sha256"], hex(&Sha256::digest(&msgs[0].2)));
    assert_eq!(meta["particles"], "40");
    let schema = summary.schemas.values().next().unwrap();
    let doc: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
    assert_eq!(doc["kind"], "state");
    assert_eq!(doc["arrays"].as_array().unwrap().len(), 16);
}

fn problem_of(dir: &Path, name: &str) -> Option<Unusable> {
    let listing = scan(dir, Owner::ANY).unwrap();
    let e = listing.segments.iter().chain(&listing.states).find(|e| e.path.ends_with(name));
    e.unwrap_or_else(|| panic!("{name} not listed")).problem.clone()
}

#[test]
fn scan_reports_truncated_files_at_every_cut() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(8);
    write_segment(dir.path(), 1, 2, 30, &mut rng);
    write_checkpoint(dir.path(), &random_checkpoint(&mut rng, 2, 30, false), &run_info()).unwrap();
    for name in ["seg-00001-00002.mcap", "state-00002.mcap"] {
        let path = dir.path().join(name);
        let full = fs::read(&path).unwrap();
        assert_eq!(problem_of(dir.path(), name), None);
        let cuts =
            [0, 1, 7, 8, 100, full.len() / 2, full.len() - 38, full.len() - 9, full.len() - 1];
        for cut in cuts {
            fs::write(&path, &full[..cut]).unwrap();
            let p = problem_of(dir.path(), name);
            assert!(matches!(p, Some(Unusable::Truncated)), "{name} cut at {cut}: {p:?}");
        }
        fs::write(&path, &full).unwrap();
    }
}

#[test]
fn scan_reports_a_flipped_payload_byte_as_a_bad_checksum() {
    let dir = tempfile::tempdir().unwrap();
    let c = random_checkpoint(&mut Rng(9), 1, 200, false);
    let path = write_checkpoint(dir.path(), &c, &run_info()).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    // A byte well inside the chunk holding the one big message.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = summary.chunk_indexes.iter().max_by_key(|c| c.chunk_length).unwrap();
    let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    bytes[at] ^= 0x10;
    fs::write(&path, &bytes).unwrap();
    let p = problem_of(dir.path(), "state-00001.mcap");
    assert!(matches!(p, Some(Unusable::BadChecksum(_))), "{p:?}");
    let err = read_checkpoint(&path, Owner::ANY).unwrap_err().to_string();
    assert!(err.contains("state-00001.mcap") && err.contains("checksum"), "{err}");

    // A flipped byte in the summary (the index): the summary CRC catches it.
    let path = write_checkpoint(dir.path(), &c, &run_info()).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    let footer = bytes.len() - 37;
    let summary_start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap());
    bytes[summary_start as usize + 12] ^= 0x01;
    fs::write(&path, &bytes).unwrap();
    let p = problem_of(dir.path(), "state-00001.mcap");
    assert!(matches!(&p, Some(Unusable::BadChecksum(s)) if s.contains("summary")), "{p:?}");
}

#[test]
fn a_state_whose_sha256_disagrees_is_rejected() {
    // Written with a wrong checksum in its metadata, bypassing the CRCs: only SHA-256 can tell.
    let dir = tempfile::tempdir().unwrap();
    let path = state_path(dir.path(), 1);
    let c = random_checkpoint(&mut Rng(10), 1, 20, false);
    let mut buf = Vec::new();
    payload::encode_state(&mut buf, &c);
    let mut out = McapOut::create(partial_path(&path), Compression::None).unwrap();
    write_run_info(&mut out, &run_info()).unwrap();
    let w = out.writer();
    let s = w.add_schema(STATE_SCHEMA, STATE_ENCODING, &payload::state_schema()).unwrap();
    let ch = w.add_channel(s, STATE_TOPIC, STATE_ENCODING, &BTreeMap::new()).unwrap();
    let h = MessageHeader { channel_id: ch, sequence: 1, log_time: 0, publish_time: 0 };
    w.write_to_known_channel(&h, &buf).unwrap();
    let wrong = hex(&Sha256::digest(b"something else"));
    let metadata = BTreeMap::from([("sha256".to_string(), wrong)]);
    w.write_metadata(&Metadata { name: STATE_METADATA.into(), metadata }).unwrap();
    out.finish(&path).unwrap();
    let p = problem_of(dir.path(), "state-00001.mcap");
    assert!(matches!(&p, Some(Unusable::BadChecksum(s)) if s.contains("SHA-256")), "{p:?}");
}

#[test]
fn scan_reports_a_missing_summary_or_index() {
    let dir = tempfile::tempdir().unwrap();
    let c = random_checkpoint(&mut Rng(11), 1, 10, false);
    let path = write_checkpoint(dir.path(), &c, &run_info()).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    // Footer: opcode, length, summary_start (8 bytes at +9), ...; zero means "no summary".
    let footer = bytes.len() - 37;
    bytes[footer + 9..footer + 17].fill(0);
    fs::write(&path, &bytes).unwrap();
    assert_eq!(problem_of(dir.path(), "state-00001.mcap"), Some(Unusable::IndexMissing));

    // A proper MCAP file with a summary but without chunk indexes.
    let path = state_path(dir.path(), 2);
    let mut w = mcap::WriteOptions::new()
        .emit_chunk_indexes(false)
        .create(std::io::BufWriter::new(fs::File::create(&path).unwrap()))
        .unwrap();
    let s = w.add_schema(STATE_SCHEMA, STATE_ENCODING, b"{}").unwrap();
    let ch = w.add_channel(s, STATE_TOPIC, STATE_ENCODING, &BTreeMap::new()).unwrap();
    let h = MessageHeader { channel_id: ch, sequence: 2, log_time: 0, publish_time: 0 };
    w.write_to_known_channel(&h, b"x").unwrap();
    w.finish().unwrap();
    drop(w);
    assert_eq!(problem_of(dir.path(), "state-00002.mcap"), Some(Unusable::IndexMissing));
}

#[test]
fn latest_valid_checkpoint_skips_a_corrupt_newer_state() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(12);
    write_segment(dir.path(), 1, 4, 10, &mut rng);
    let older = random_checkpoint(&mut rng, 2, 50, true);
    write_checkpoint(dir.path(), &older, &run_info()).unwrap();
    let newer = random_checkpoint(&mut rng, 4, 50, true);
    let newer_path = write_checkpoint(dir.path(), &newer, &run_info()).unwrap();
    let r = latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap();
    assert_eq!(fingerprint(&r.checkpoint.unwrap().1), fingerprint(&newer));
    assert!(r.skipped.is_empty());

    let mut bytes = fs::read(&newer_path).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 1;
    fs::write(&newer_path, &bytes).unwrap();
    let r = latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap();
    let (path, c) = r.checkpoint.unwrap();
    assert_eq!(path, state_path(dir.path(), 2));
    assert_eq!(fingerprint(&c), fingerprint(&older));
    assert_eq!(r.skipped.len(), 1);
    assert_eq!(r.skipped[0].path, newer_path);
    assert!(matches!(r.skipped[0].problem, Some(Unusable::BadChecksum(_))), "{:?}", r.skipped);
    assert_eq!(r.frames_done, Some(1..=4));
}

#[test]
fn a_state_past_the_finished_segments_is_not_resumed_from() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(13);
    write_segment(dir.path(), 1, 3, 10, &mut rng);
    write_checkpoint(dir.path(), &random_checkpoint(&mut rng, 3, 5, false), &run_info()).unwrap();
    // State 6 was written while the segment of frames 4.. was still open.
    write_checkpoint(dir.path(), &random_checkpoint(&mut rng, 6, 5, false), &run_info()).unwrap();
    fs::write(dir.path().join(".seg-00004.mcap.partial"), b"half a file").unwrap();
    let r = latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap();
    assert_eq!(r.checkpoint.unwrap().1.frame, 3);
    assert_eq!(r.skipped.len(), 1);
    // No segments at all: nothing to resume from.
    fs::remove_file(segment_path(dir.path(), 1, 3)).unwrap();
    let r = latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap();
    assert!(r.checkpoint.is_none());
    assert_eq!(r.skipped.len(), 2);
    // A folder that does not exist yet is a fresh start.
    let r = latest_valid_checkpoint(&dir.path().join("missing"), Owner::ANY).unwrap();
    assert!(r.checkpoint.is_none() && r.skipped.is_empty());
}

#[test]
fn frames_done_stops_at_a_gap_or_a_broken_first_segment() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(14);
    write_segment(dir.path(), 1, 2, 5, &mut rng);
    write_segment(dir.path(), 3, 5, 5, &mut rng);
    write_segment(dir.path(), 8, 9, 5, &mut rng);
    let listing = scan(dir.path(), Owner::ANY).unwrap();
    assert_eq!(listing.frames_done(), Some(1..=5));
    assert_eq!(listing.segment_for(4).unwrap().path, segment_path(dir.path(), 3, 5));
    assert!(listing.segment_for(6).is_none());
    fs::write(segment_path(dir.path(), 1, 2), b"broken").unwrap();
    let listing = scan(dir.path(), Owner::ANY).unwrap();
    assert_eq!(listing.frames_done(), None);
    assert_eq!(listing.problems().count(), 1);
}

#[test]
fn prune_states_keeps_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(15);
    write_segment(dir.path(), 1, 5, 5, &mut rng);
    for frame in 1..=5 {
        write_checkpoint(dir.path(), &random_checkpoint(&mut rng, frame, 5, false), &run_info())
            .unwrap();
    }
    assert!(prune_states(dir.path(), 0, Owner::ANY).unwrap().is_empty());
    assert_eq!(prune_states(dir.path(), 2, Owner::ANY).unwrap().len(), 3);
    let states: Vec<String> =
        names(dir.path()).into_iter().filter(|n| n.starts_with("state")).collect();
    assert_eq!(states, ["state-00004.mcap", "state-00005.mcap"]);
    // A corrupt newest state does not count as kept and is itself left for scan to report.
    let newest = state_path(dir.path(), 5);
    let mut bytes = fs::read(&newest).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 4;
    fs::write(&newest, &bytes).unwrap();
    assert!(prune_states(dir.path(), 1, Owner::ANY).unwrap().is_empty());
    assert!(newest.exists() && state_path(dir.path(), 4).exists());
    assert_eq!(
        latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap().checkpoint.unwrap().1.frame,
        4
    );
}

#[test]
fn partial_files_are_never_taken_as_complete() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(16);
    let mut w = SegmentWriter::create(dir.path(), 1, &run_info()).unwrap();
    let (f, colours) = random_frame(&mut rng, 1, 20, true);
    w.write_frame(&f, &colours, &stats_of(1)).unwrap();
    // While it is being written: a partial file, which no listing takes for a segment.
    let listing = scan(dir.path(), Owner::ANY).unwrap();
    assert!(listing.segments.is_empty());
    assert_eq!(listing.partials, [dir.path().join(".seg-00001.mcap.partial")]);
    assert!(matches!(
        read_frame(dir.path(), 1, Owner::ANY),
        Err(CheckpointError::NoSuchFrame { .. })
    ));
    // Abandoned (an error or a panic in the caller): the partial file goes with it.
    drop(w);
    assert!(names(dir.path()).is_empty());
    // One left by a crash is listed as partial and removed by clean.
    fs::write(dir.path().join(".state-00002.mcap.partial"), b"MCAP").unwrap();
    fs::write(dir.path().join("notes.txt"), b"kept").unwrap();
    let listing = scan(dir.path(), Owner::ANY).unwrap();
    assert!(listing.states.is_empty() && listing.partials.len() == 1);
    assert_eq!(clean(dir.path()).unwrap(), 1);
    assert_eq!(names(dir.path()), ["notes.txt"]);
}

#[test]
fn remove_after_cuts_back_to_a_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(17);
    let a = write_segment(dir.path(), 1, 3, 8, &mut rng);
    let b = write_segment(dir.path(), 4, 6, 8, &mut rng);
    write_segment(dir.path(), 7, 9, 8, &mut rng);
    for frame in [3, 6, 9] {
        write_checkpoint(dir.path(), &random_checkpoint(&mut rng, frame, 5, false), &run_info())
            .unwrap();
    }
    let deleted = remove_after(dir.path(), 4, Owner::ANY).unwrap();
    assert_eq!(deleted.len(), 4, "{deleted:?}");
    assert_eq!(
        names(dir.path()),
        ["seg-00001-00003.mcap", "seg-00004-00004.mcap", "state-00003.mcap"]
    );
    for f in a.iter().chain(&b[..1]) {
        assert_eq!(&read_frame(dir.path(), f.frame, Owner::ANY).unwrap(), f);
    }
    let mut r = SegmentReader::open(&segment_path(dir.path(), 4, 4), Owner::ANY).unwrap();
    assert_eq!(r.read_stats(4).unwrap(), stats_of(4));
    assert_eq!(read_run_info(r.path()).unwrap(), {
        let mut info = run_info();
        info.metadata.insert("physsplat_version".into(), env!("CARGO_PKG_VERSION").into());
        info
    });
    assert!(read_frame(dir.path(), 5, Owner::ANY).is_err());
    assert_eq!(scan(dir.path(), Owner::ANY).unwrap().frames_done(), Some(1..=4));
    // A stale segment beside a resumed run's new one: the one starting later wins.
    let stale = write_segment(dir.path(), 3, 5, 8, &mut rng);
    let fresh = write_segment(dir.path(), 5, 6, 8, &mut rng);
    assert_eq!(read_frame(dir.path(), 5, Owner::ANY).unwrap(), fresh[0]);
    assert_ne!(stale[2], fresh[0]);
    let listing = scan(dir.path(), Owner::ANY).unwrap();
    assert_eq!(listing.segment_for(5).unwrap().path, segment_path(dir.path(), 5, 6));
}

#[test]
fn a_damaged_chunk_fails_only_the_frames_in_it() {
    // Frames big enough for a chunk each: reading frame 2 must not touch frame 1's chunk.
    let dir = tempfile::tempdir().unwrap();
    let frames = write_segment(dir.path(), 1, 3, 30_000, &mut Rng(18));
    let path = segment_path(dir.path(), 1, 3);
    let mut bytes = fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let t1 = segment::log_time(frames[0].time);
    let chunk = summary.chunk_indexes.iter().find(|c| c.message_start_time == t1).unwrap();
    let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    bytes[at] ^= 0xff;
    fs::write(&path, &bytes).unwrap();
    assert!(read_frame(dir.path(), 1, Owner::ANY).is_err());
    assert_eq!(read_frame(dir.path(), 2, Owner::ANY).unwrap(), frames[1]);
    assert_eq!(read_frame(dir.path(), 3, Owner::ANY).unwrap(), frames[2]);
    // The structural scan does not read chunks, so the segment still lists as valid.
    assert_eq!(problem_of(dir.path(), "seg-00001-00003.mcap"), None);
}

#[test]
fn damaged_files_give_errors_or_the_exact_data_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(19);
    let frames = write_segment(dir.path(), 1, 2, 6, &mut rng);
    let c = random_checkpoint(&mut rng, 2, 6, true);
    write_checkpoint(dir.path(), &c, &run_info()).unwrap();
    let seg = segment_path(dir.path(), 1, 2);
    let state = state_path(dir.path(), 2);
    let seg_bytes = fs::read(&seg).unwrap();
    let state_bytes = fs::read(&state).unwrap();
    let check = || {
        let _ = scan(dir.path(), Owner::ANY).unwrap();
        for f in &frames {
            if let Ok(got) = read_frame(dir.path(), f.frame, Owner::ANY) {
                assert_eq!(&got, f);
            }
        }
        if let Ok(got) = read_checkpoint(&state, Owner::ANY) {
            assert_eq!(fingerprint(&got), fingerprint(&c));
        }
        let _ = latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap();
    };
    for (path, full) in [(&seg, &seg_bytes), (&state, &state_bytes)] {
        for i in (0..full.len()).step_by(3) {
            for bit in [0x01u8, 0x80] {
                let mut b = full.clone();
                b[i] ^= bit;
                fs::write(path, &b).unwrap();
                check();
            }
        }
        for cut in (0..full.len()).step_by(11) {
            fs::write(path, &full[..cut]).unwrap();
            check();
        }
        fs::write(path, full).unwrap();
    }
}

#[test]
fn a_failed_rename_leaves_no_file_and_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    // A non-empty folder where the state file should go: the rename fails.
    let target = state_path(dir.path(), 1);
    fs::create_dir(&target).unwrap();
    fs::write(target.join("x"), b"x").unwrap();
    let c = random_checkpoint(&mut Rng(20), 1, 10, false);
    let err = write_checkpoint(dir.path(), &c, &run_info()).unwrap_err();
    assert!(err.to_string().contains("state-00001.mcap"), "{err}");
    assert!(err.io_kind().is_some());
    assert_eq!(names(dir.path()), ["state-00001.mcap"]);
    assert!(target.is_dir());
}

#[test]
fn a_full_disk_propagates_and_leaves_no_final_file() {
    let full = Path::new("/dev/full");
    if !full.exists() {
        eprintln!("skipping: no /dev/full here");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // The partial name links to /dev/full, where every write fails with ENOSPC.
    let link: PathBuf = partial_path(&state_path(dir.path(), 1));
    std::os::unix::fs::symlink(full, &link).unwrap();
    let c = random_checkpoint(&mut Rng(21), 1, 20_000, false);
    let err = write_checkpoint(dir.path(), &c, &run_info()).unwrap_err();
    assert_eq!(err.io_kind(), Some(std::io::ErrorKind::StorageFull), "{err}");
    assert!(err.to_string().contains(".state-00001.mcap.partial"), "{err}");
    assert!(names(dir.path()).is_empty(), "{:?}", names(dir.path()));
    assert!(full.exists());
}

#[test]
fn point_colour_is_the_clamped_dc_colour_and_opacity() {
    let c0 = crate::render::sh::C0;
    assert_eq!(point_colour(Vec3::ZERO, 1.0), [128, 128, 128, 255]);
    assert_eq!(point_colour(Vec3::new(0.5 / c0, -0.5 / c0, 10.0), 0.0), [255, 0, 255, 0]);
    assert_eq!(point_colour(Vec3::new(f32::NAN, 0.25 / c0, 0.0), 0.5)[1..], [191, 128, 128]);
}

/// A random positive definite covariance with axis ratios up to `ratio`: R diag(s²) Rᵀ.
fn random_covariance(rng: &mut Rng, ratio: f32) -> Covariance {
    let q = Quat::from_xyzw(rng.unit(), rng.unit(), rng.unit(), rng.unit() + 0.1).normalize();
    let base = 1e-3 * (1.0 + rng.unit().abs());
    let s =
        Vec3::new(base, base * ratio.powf(rng.unit().abs()), base / ratio.powf(rng.unit().abs()));
    Covariance::from_scale_rotation(s, Mat3::from_quat(q))
}

/// Largest |a − b| over the entries, relative to a's largest |entry|.
fn covariance_gap(a: &Covariance, b: &Covariance) -> f32 {
    let scale = a.0.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    a.0.iter().zip(&b.0).fold(0.0f32, |m, (x, y)| m.max((x - y).abs() / scale))
}

#[test]
fn f16_frames_round_to_within_their_precision_and_stay_positive_semi_definite() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng(11);
    let n = 2000;
    let (mut f, colours) = random_frame(&mut rng, 3, n, true);
    f.covariances =
        (0..n).map(|i| random_covariance(&mut rng, [3.0, 30.0, 300.0][i % 3])).collect();
    // Degenerate ones: flat to round-off, and zero.
    f.covariances[0] = Covariance::from_scale_rotation(Vec3::new(1e-3, 1e-3, 0.0), Mat3::IDENTITY);
    f.covariances[1] = Covariance::default();
    let mut w =
        SegmentWriter::create(dir.path(), 3, &run_info()).unwrap().with_precision(Precision::F16);
    w.write_frame(&f, &colours, &stats_of(3)).unwrap();
    w.finish().unwrap();
    let g = read_frame(dir.path(), 3, Owner::ANY).unwrap();
    assert_eq!(g.positions, f.positions, "positions stay f32");
    let (mut cov, mut rot) = (0.0f32, 0.0f32);
    for i in 0..n {
        cov = cov.max(if i == 1 {
            0.0
        } else {
            covariance_gap(&f.covariances[i], &g.covariances[i])
        });
        let m = g.covariances[i].to_mat3().as_dmat3();
        // Σ = s² L Lᵀ is positive semi-definite whatever the f16 rounding (up to the f32
        // rounding of its entries).
        let top = g.covariances[i].0.iter().fold(0.0f64, |a, x| a.max(x.abs() as f64));
        assert!(m.x_axis.x >= 0.0 && m.determinant() >= -1e-6 * top.powi(3), "{i}: {m:?}");
        rot = rot.max((f.rotations[i].dot(g.rotations[i]).abs() - 1.0).abs());
        assert!((g.rotations[i].length() - 1.0).abs() < 1e-6);
    }
    assert_eq!(g.covariances[1], Covariance::default());
    println!("f16 frame: covariance entries within {cov:e} of the largest, rotations {rot:e}");
    // f16 has an 11-bit significand: half an ulp is 2.4e-4 of L's largest entry, a few of
    // those in Σ = s² L Lᵀ (6e-4 measured).
    assert!(cov < 2e-3, "covariances differ by {cov}");
    assert!(rot < 1e-3, "rotations differ by {rot}");
    // An f32 frame is still exact.
    let exact = tempfile::tempdir().unwrap();
    let mut w = SegmentWriter::create(exact.path(), 3, &run_info()).unwrap();
    w.write_frame(&f, &colours, &stats_of(3)).unwrap();
    w.finish().unwrap();
    assert_eq!(read_frame(exact.path(), 3, Owner::ANY).unwrap(), f);
}

#[test]
fn the_cholesky_factor_reproduces_the_covariance() {
    let mut rng = Rng(5);
    for _ in 0..500 {
        let c = random_covariance(&mut rng, 100.0);
        let (s, l) = payload::cholesky_factor(&c);
        assert!(l.iter().all(|x| x.abs() <= 1.0));
        let back = payload::from_cholesky_factor(s, l);
        assert!(covariance_gap(&c, &back) < 1e-5, "{c:?} {back:?}");
    }
}
