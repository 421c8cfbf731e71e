//! `sim/gaussians.mcap`: how the simulate stage's particles map to the scene's Gaussians, so the
//! render stage can splat the recorded frames from the scene file alone, without preparing the
//! scene, filling it or setting the simulation up again.
//!
//! One `/physsplat/map` message (`physsplat.map.v1`, kind `map`) with its SHA-256 in the
//! `physsplat.map` metadata record; docs/checkpoint-format.md describes the arrays.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};
use mcap::records::{MessageHeader, Metadata};
use sha2::{Digest, Sha256};

use super::layout::{self, DType, Field, PayloadError};
use super::mcapio::{Compression, McapIn, McapOut};
use super::{CheckpointError, Owner, RunInfo, Unusable, hex, write_run_info};
use crate::atomic_file::partial_path;
use crate::scene::prepare::SimTransform;

pub const MAP_TOPIC: &str = "/physsplat/map";
pub const MAP_SCHEMA: &str = "physsplat.Map";
pub const MAP_ENCODING: &str = "physsplat.map.v1";
pub const MAP_METADATA: &str = "physsplat.map";
const MAP_KIND: &str = "map";
const MAP_FILE: &str = "gaussians.mcap";

/// The particle ↔ Gaussian map of a simulated job and its sim ↔ world transform.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianMap {
    /// Gaussians of the (repaired) scene the simulation was set up from: the render stage
    /// checks that it loads the same scene.
    pub scene_gaussians: u64,
    /// Particles simulated: the scene's simulated Gaussians and the filled ones.
    pub particles: u64,
    /// Gaussians the opacity threshold dropped (neither simulated nor rendered).
    pub dropped: u64,
    /// Scene Gaussians rendered as they are, in the order of the first slots of every frame.
    pub static_gaussians: Vec<u32>,
    /// For each moving slot (the rendered particles by id, the order of a recorded frame's
    /// arrays), the scene Gaussian whose colour and opacity it renders with.
    pub sources: Vec<u32>,
    /// x_sim = s·(Q x_world) + t.
    pub transform: SimTransform,
}

/// `dir/gaussians.mcap`.
pub fn map_path(dir: &Path) -> PathBuf {
    dir.join(MAP_FILE)
}

const MAP_ARRAYS: [(&str, DType, u32, &str); 8] = [
    ("scene_gaussians", DType::U64, 1, "1"),
    ("particles", DType::U64, 1, "1"),
    ("dropped", DType::U64, 1, "1"),
    ("static", DType::U32, 1, "static Gaussians"),
    ("sources", DType::U32, 1, "moving slots"),
    ("rotation", DType::F32, 9, "1 (Q, column-major)"),
    ("scale", DType::F32, 1, "1"),
    ("translation", DType::F32, 3, "1"),
];

fn encode(buf: &mut Vec<u8>, m: &GaussianMap) {
    let fields: Vec<Field> = MAP_ARRAYS
        .iter()
        .map(|&(name, dtype, components, _)| {
            let elements = match name {
                "static" => m.static_gaussians.len() as u64,
                "sources" => m.sources.len() as u64,
                _ => 1,
            };
            Field::new(name, dtype, components, elements)
        })
        .collect();
    let r = layout::encode_header(buf, MAP_KIND, &fields);
    buf[r[0].clone()].copy_from_slice(&m.scene_gaussians.to_le_bytes());
    buf[r[1].clone()].copy_from_slice(&m.particles.to_le_bytes());
    buf[r[2].clone()].copy_from_slice(&m.dropped.to_le_bytes());
    layout::put_u32s(&mut buf[r[3].clone()], &m.static_gaussians);
    layout::put_u32s(&mut buf[r[4].clone()], &m.sources);
    let t = &m.transform;
    layout::put_f32s(&mut buf[r[5].clone()], std::iter::once(t.rotation.to_cols_array()));
    layout::put_f32s(&mut buf[r[6].clone()], std::iter::once([t.scale]));
    layout::put_f32s(&mut buf[r[7].clone()], std::iter::once(t.translation.to_array()));
}

fn decode(bytes: &[u8]) -> Result<GaussianMap, PayloadError> {
    let p = layout::decode(bytes)?;
    if p.kind != MAP_KIND {
        return Err(PayloadError::WrongKind { found: p.kind.into(), expected: MAP_KIND });
    }
    let one = |name: &str, k: u32| p.array_n(name, DType::F32, k, 1).map(|a| a.bytes);
    let rotation = layout::get_f32s::<9, _>(one("rotation", 9)?, |a| Mat3::from_cols_array(&a));
    let scale = layout::get_f32s::<1, _>(one("scale", 1)?, |[s]| s);
    let translation = layout::get_f32s::<3, _>(one("translation", 3)?, Vec3::from_array);
    Ok(GaussianMap {
        scene_gaussians: p.scalar_u64("scene_gaussians")?,
        particles: p.scalar_u64("particles")?,
        dropped: p.scalar_u64("dropped")?,
        static_gaussians: layout::get_u32s(p.array("static", DType::U32, 1)?.bytes),
        sources: layout::get_u32s(p.array("sources", DType::U32, 1)?.bytes),
        transform: SimTransform {
            rotation: rotation[0],
            scale: scale[0],
            translation: translation[0],
        },
    })
}

fn schema() -> Vec<u8> {
    super::payload::schema_json(MAP_KIND, &MAP_ARRAYS)
}

/// Writes `dir/gaussians.mcap` atomically and returns its path.
pub fn write_gaussian_map(
    dir: &Path,
    map: &GaussianMap,
    run: &RunInfo,
) -> Result<PathBuf, CheckpointError> {
    let path = map_path(dir);
    let mut buf = Vec::new();
    encode(&mut buf, map);
    let sha = hex(&Sha256::digest(&buf));
    let mut out = McapOut::create(partial_path(&path), Compression::Zstd(1))?;
    write_run_info(&mut out, run)?;
    let metadata = BTreeMap::from([
        ("sha256".to_string(), sha),
        ("payload_bytes".to_string(), buf.len().to_string()),
    ]);
    let w = out.writer();
    let r = (|| {
        let schema = w.add_schema(MAP_SCHEMA, MAP_ENCODING, &schema())?;
        let channel = w.add_channel(schema, MAP_TOPIC, MAP_ENCODING, &BTreeMap::new())?;
        let header =
            MessageHeader { channel_id: channel, sequence: 0, log_time: 0, publish_time: 0 };
        w.write_to_known_channel(&header, &buf)?;
        w.write_metadata(&Metadata { name: MAP_METADATA.into(), metadata })
    })();
    r.map_err(|e| out.err(e))?;
    out.finish(&path)?;
    Ok(path)
}

/// Reads and verifies `dir/gaussians.mcap`.
pub fn read_gaussian_map(dir: &Path, owner: Owner) -> Result<GaussianMap, CheckpointError> {
    let path = map_path(dir);
    read(&path, owner).map_err(|r| CheckpointError::unusable(&path, r))
}

fn read(path: &Path, owner: Owner) -> Result<GaussianMap, Unusable> {
    let invalid = Unusable::Invalid;
    let mut f = McapIn::open(path)?;
    owner.check(&mut f)?;
    let (channel, schema, encoding) =
        f.channel(MAP_TOPIC).ok_or_else(|| invalid(format!("it has no `{MAP_TOPIC}` channel")))?;
    if schema != MAP_SCHEMA || encoding != MAP_ENCODING {
        return Err(invalid(format!("`{MAP_TOPIC}` has schema `{schema}` ({encoding})")));
    }
    let meta = f
        .metadata(MAP_METADATA)?
        .ok_or_else(|| invalid(format!("it has no `{MAP_METADATA}` metadata")))?;
    let want = meta.get("sha256").cloned().unwrap_or_default();
    let data = super::single_message(&mut f, channel)?;
    let got = hex(&Sha256::digest(&data));
    if got != want {
        return Err(Unusable::BadChecksum(format!(
            "SHA-256 of the map is {got}, its metadata says {want:?}"
        )));
    }
    decode(&data).map_err(Unusable::Payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> GaussianMap {
        GaussianMap {
            scene_gaussians: 7,
            particles: 9,
            dropped: 1,
            static_gaussians: vec![5, 6],
            sources: vec![0, 1, 2, 3, 4, 4, 0],
            transform: SimTransform {
                rotation: Mat3::from_rotation_x(0.3),
                scale: 0.25,
                translation: Vec3::new(1.0, -2.0, 0.5),
            },
        }
    }

    #[test]
    fn map_round_trips_and_a_changed_byte_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunInfo { spec_toml: "x = 1".into(), metadata: BTreeMap::new() };
        let path = write_gaussian_map(dir.path(), &map(), &run).unwrap();
        assert_eq!(read_gaussian_map(dir.path(), Owner::ANY).unwrap(), map());
        // Corrupt the payload's static list (uncompressed bytes would be found; zstd frames fail
        // their checksum): either way the file is refused, never misread.
        let mut bytes = std::fs::read(&path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x40;
        std::fs::write(&path, bytes).unwrap();
        assert!(read_gaussian_map(dir.path(), Owner::ANY).is_err());
        std::fs::remove_file(&path).unwrap();
        let e = read_gaussian_map(dir.path(), Owner::ANY).unwrap_err().to_string();
        assert!(e.contains("gaussians.mcap"), "{e}");
    }
}
