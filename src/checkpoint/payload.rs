//! The two message payloads, `physsplat.frame.v1` and `physsplat.state.v2`, in the array layout of
//! [`super::layout`], and the JSON text registered as their MCAP schemas.

use glam::{Mat3, Quat, Vec3};

use super::layout::{self, DType, Field, Payload, PayloadError};
use super::{FrameState, SolverCheckpoint};
use crate::physics::{IncrementalState, Particles, PlasticState, SimState};
use crate::scene::Covariance;

pub const FRAME_KIND: &str = "frame";
pub const STATE_KIND: &str = "state";

/// (name, type, components, element count) of each array, for the schema text and the docs.
pub(super) type ArrayDoc = (&'static str, DType, u32, &'static str);

const FRAME_ARRAYS: [ArrayDoc; 6] = [
    ("frame", DType::U32, 1, "1"),
    ("time", DType::F64, 1, "1"),
    ("count", DType::U64, 1, "1"),
    ("positions", DType::F32, 3, "count"),
    ("covariances", DType::F32, 6, "count (f32 frames)"),
    (
        "rotations",
        DType::F32,
        4,
        "count, or 0 when the frame has no view rotations (f16 in f16 frames)",
    ),
];

/// The arrays an f16 frame has instead of `covariances`: Σ = s² L Lᵀ with L lower triangular.
const COMPACT_ARRAYS: [ArrayDoc; 2] = [
    (
        "covariance_scales",
        DType::F32,
        1,
        "count (f16 frames): s, the largest |entry| of Σ's Cholesky factor",
    ),
    (
        "covariance_factors",
        DType::F16,
        6,
        "count (f16 frames): L/s as L00, L10, L11, L20, L21, L22",
    ),
];

/// How a segment stores a frame's covariances and rotations (`output.segment_precision`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32 throughout: the render state exactly as simulated.
    #[default]
    F32,
    /// Positions in f32; covariances as an f32 scale and an f16 Cholesky factor (so a decoded
    /// covariance is positive semi-definite whatever the rounding), rotations in f16.
    F16,
}

/// The Cholesky factor of a covariance as (s, L/s): s the largest |entry| of L. A matrix that is
/// not positive definite (round-off on a flattened Gaussian) gets its failing pivots clamped to
/// a tiny positive value, keeping what it has of width.
pub fn cholesky_factor(c: &Covariance) -> (f32, [f32; 6]) {
    let [xx, xy, xz, yy, yz, zz] = c.0.map(f64::from);
    let floor = 1e-12 * xx.abs().max(yy.abs()).max(zz.abs()).max(f64::MIN_POSITIVE);
    let l00 = xx.max(floor).sqrt();
    let l10 = xy / l00;
    let l11 = (yy - l10 * l10).max(floor).sqrt();
    let l20 = xz / l00;
    let l21 = (yz - l20 * l10) / l11;
    let l22 = (zz - l20 * l20 - l21 * l21).max(floor).sqrt();
    let l = [l00, l10, l11, l20, l21, l22];
    let s = l.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if !(s > 0.0 && s.is_finite()) {
        return (0.0, [0.0; 6]);
    }
    (s as f32, l.map(|x| (x / s) as f32))
}

/// Σ = s² L Lᵀ from a factor as [`cholesky_factor`] gives it.
pub fn from_cholesky_factor(s: f32, l: [f32; 6]) -> Covariance {
    let [l00, l10, l11, l20, l21, l22] = l.map(f64::from);
    let s2 = f64::from(s) * f64::from(s);
    let e = |v: f64| (s2 * v) as f32;
    Covariance::new(
        e(l00 * l00),
        e(l10 * l00),
        e(l20 * l00),
        e(l10 * l10 + l11 * l11),
        e(l20 * l10 + l21 * l11),
        e(l20 * l20 + l21 * l21 + l22 * l22),
    )
}

const STATE_ARRAYS: [ArrayDoc; 16] = [
    ("frame", DType::U32, 1, "1"),
    ("substep", DType::U64, 1, "1"),
    ("time", DType::F64, 1, "1"),
    ("count", DType::U64, 1, "1"),
    ("x", DType::F32, 3, "count"),
    ("v", DType::F32, 3, "count"),
    ("c", DType::F32, 9, "count"),
    ("f", DType::F32, 9, "count"),
    ("yield_stress", DType::F32, 1, "count"),
    ("log_jp", DType::F32, 1, "count"),
    ("volume0", DType::F32, 1, "count"),
    ("mass", DType::F32, 1, "count"),
    ("material", DType::U32, 1, "count"),
    ("id", DType::U32, 1, "count"),
    ("incremental_covariances", DType::F32, 6, "ids (only with incremental kinematics)"),
    ("incremental_rotations", DType::F32, 9, "ids (only with incremental kinematics)"),
];

pub(super) fn schema_json(kind: &str, arrays: &[ArrayDoc]) -> Vec<u8> {
    let arrays: Vec<serde_json::Value> = arrays
        .iter()
        .map(|(name, dtype, components, elements)| {
            serde_json::json!({
                "name": name,
                "type": dtype.name(),
                "components": components,
                "elements": elements,
            })
        })
        .collect();
    let doc = serde_json::json!({
        "layout": "physsplat arrays v1: magic PHYSSPLT, a table of named little-endian arrays \
                   (see docs/checkpoint-format.md)",
        "kind": kind,
        "arrays": arrays,
    });
    serde_json::to_vec_pretty(&doc).unwrap_or_default()
}

pub fn frame_schema() -> Vec<u8> {
    let arrays: Vec<ArrayDoc> = FRAME_ARRAYS.iter().chain(&COMPACT_ARRAYS).copied().collect();
    schema_json(FRAME_KIND, &arrays)
}

pub fn state_schema() -> Vec<u8> {
    schema_json(STATE_KIND, &STATE_ARRAYS)
}

fn put_scalar(buf: &mut [u8], bytes: &[u8]) {
    buf.copy_from_slice(bytes);
}

/// Encodes a frame into `buf` at `precision`; the caller has checked the array lengths.
pub fn encode_frame(buf: &mut Vec<u8>, f: &FrameState, precision: Precision) {
    let n = f.positions.len() as u64;
    let rotations = f.rotations.len() as u64;
    let mut fields = vec![
        Field::new("frame", DType::U32, 1, 1),
        Field::new("time", DType::F64, 1, 1),
        Field::new("count", DType::U64, 1, 1),
        Field::new("positions", DType::F32, 3, n),
    ];
    match precision {
        Precision::F32 => fields.extend([
            Field::new("covariances", DType::F32, 6, n),
            Field::new("rotations", DType::F32, 4, rotations),
        ]),
        Precision::F16 => fields.extend([
            Field::new("covariance_scales", DType::F32, 1, n),
            Field::new("covariance_factors", DType::F16, 6, n),
            Field::new("rotations", DType::F16, 4, rotations),
        ]),
    }
    let r = layout::encode_header(buf, FRAME_KIND, &fields);
    put_scalar(&mut buf[r[0].clone()], &f.frame.to_le_bytes());
    put_scalar(&mut buf[r[1].clone()], &f.time.to_le_bytes());
    put_scalar(&mut buf[r[2].clone()], &n.to_le_bytes());
    layout::put_f32s(&mut buf[r[3].clone()], f.positions.iter().map(|p| p.to_array()));
    let quat = |q: &Quat| [q.w, q.x, q.y, q.z];
    match precision {
        Precision::F32 => {
            layout::put_f32s(&mut buf[r[4].clone()], f.covariances.iter().map(|c| c.0));
            layout::put_f32s(&mut buf[r[5].clone()], f.rotations.iter().map(quat));
        }
        Precision::F16 => {
            use rayon::prelude::*;
            let factors: Vec<(f32, [f32; 6])> =
                f.covariances.par_iter().map(cholesky_factor).collect();
            layout::put_f32s(&mut buf[r[4].clone()], factors.iter().map(|(s, _)| [*s]));
            layout::put_f16s(&mut buf[r[5].clone()], factors.iter().map(|(_, l)| *l));
            layout::put_f16s(&mut buf[r[6].clone()], f.rotations.iter().map(quat));
        }
    }
}

fn kind_is(p: &Payload, kind: &'static str) -> Result<(), PayloadError> {
    if p.kind != kind {
        return Err(PayloadError::WrongKind { found: p.kind.into(), expected: kind });
    }
    Ok(())
}

pub fn decode_frame(bytes: &[u8]) -> Result<FrameState, PayloadError> {
    let p = layout::decode(bytes)?;
    kind_is(&p, FRAME_KIND)?;
    let n = p.scalar_u64("count")?;
    let positions = p.array_n("positions", DType::F32, 3, n)?;
    let covariances = if p.find("covariance_factors").is_some() {
        let scales = p.array_n("covariance_scales", DType::F32, 1, n)?;
        let factors = p.array_n("covariance_factors", DType::F16, 6, n)?;
        let scales = layout::get_f32s::<1, _>(scales.bytes, |[s]| s);
        let factors = layout::get_f16s::<6, _>(factors.bytes, |l| l);
        scales.into_iter().zip(factors).map(|(s, l)| from_cholesky_factor(s, l)).collect()
    } else {
        let c = p.array_n("covariances", DType::F32, 6, n)?;
        layout::get_f32s::<6, _>(c.bytes, Covariance)
    };
    let quat = |[w, x, y, z]: [f32; 4]| Quat::from_xyzw(x, y, z, w);
    let rotations = match p.find("rotations") {
        Some(a) if a.dtype == DType::F16 => p.array("rotations", DType::F16, 4)?,
        _ => p.array("rotations", DType::F32, 4)?,
    };
    if rotations.elements != 0 && rotations.elements != n {
        return Err(PayloadError::RotationCount { rotations: rotations.elements, gaussians: n });
    }
    let rotations = if rotations.dtype == DType::F16 {
        // Renormalised: rounding leaves the quaternion a few 1e-4 off unit length.
        layout::get_f16s::<4, _>(rotations.bytes, |q| quat(q).normalize())
    } else {
        layout::get_f32s::<4, _>(rotations.bytes, quat)
    };
    Ok(FrameState {
        frame: p.scalar_u32("frame")?,
        time: p.scalar_f64("time")?,
        positions: layout::get_f32s::<3, _>(positions.bytes, Vec3::from_array),
        covariances,
        rotations,
    })
}

/// Why a solver checkpoint cannot be written: its arrays disagree in length. The solver keeps them
/// in step, so this is a bug in the program that built the checkpoint, not a problem of the job.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StateError {
    #[error("particle array `{name}` has {len} entries for {particles} particles")]
    ParticleArray { name: &'static str, len: usize, particles: usize },
    #[error("the incremental state has {covariances} covariances but {rotations} rotations")]
    Incremental { covariances: usize, rotations: usize },
}

/// What is wrong with a checkpoint's array lengths, if anything.
pub fn check_state(c: &SolverCheckpoint) -> Result<(), StateError> {
    let p = &c.state.particles;
    let n = p.len();
    let lens = [
        ("v", p.v.len()),
        ("c", p.c.len()),
        ("f", p.f.len()),
        ("plastic", p.plastic.len()),
        ("volume0", p.volume0.len()),
        ("mass", p.mass.len()),
        ("material", p.material.len()),
        ("id", p.id.len()),
    ];
    for (name, len) in lens {
        if len != n {
            return Err(StateError::ParticleArray { name, len, particles: n });
        }
    }
    if let Some(inc) = &c.incremental {
        if inc.covariances.len() != inc.rotations.len() {
            return Err(StateError::Incremental {
                covariances: inc.covariances.len(),
                rotations: inc.rotations.len(),
            });
        }
    }
    Ok(())
}

/// Encodes a checkpoint into `buf`; the caller has run [`check_state`].
pub fn encode_state(buf: &mut Vec<u8>, c: &SolverCheckpoint) {
    let p = &c.state.particles;
    let n = p.len() as u64;
    let m = c.incremental.as_ref().map(|i| i.covariances.len() as u64);
    let mut fields = vec![
        Field::new("frame", DType::U32, 1, 1),
        Field::new("substep", DType::U64, 1, 1),
        Field::new("time", DType::F64, 1, 1),
        Field::new("count", DType::U64, 1, 1),
        Field::new("x", DType::F32, 3, n),
        Field::new("v", DType::F32, 3, n),
        Field::new("c", DType::F32, 9, n),
        Field::new("f", DType::F32, 9, n),
        Field::new("yield_stress", DType::F32, 1, n),
        Field::new("log_jp", DType::F32, 1, n),
        Field::new("volume0", DType::F32, 1, n),
        Field::new("mass", DType::F32, 1, n),
        Field::new("material", DType::U32, 1, n),
        Field::new("id", DType::U32, 1, n),
    ];
    if let Some(m) = m {
        fields.push(Field::new("incremental_covariances", DType::F32, 6, m));
        fields.push(Field::new("incremental_rotations", DType::F32, 9, m));
    }
    let r = layout::encode_header(buf, STATE_KIND, &fields);
    put_scalar(&mut buf[r[0].clone()], &c.frame.to_le_bytes());
    put_scalar(&mut buf[r[1].clone()], &c.state.substep.to_le_bytes());
    put_scalar(&mut buf[r[2].clone()], &c.state.time.to_le_bytes());
    put_scalar(&mut buf[r[3].clone()], &n.to_le_bytes());
    layout::put_f32s(&mut buf[r[4].clone()], p.x.iter().map(|v| v.to_array()));
    layout::put_f32s(&mut buf[r[5].clone()], p.v.iter().map(|v| v.to_array()));
    layout::put_f32s(&mut buf[r[6].clone()], p.c.iter().map(|m| m.to_cols_array()));
    layout::put_f32s(&mut buf[r[7].clone()], p.f.iter().map(|m| m.to_cols_array()));
    layout::put_f32s(&mut buf[r[8].clone()], p.plastic.iter().map(|s| [s.yield_stress]));
    layout::put_f32s(&mut buf[r[9].clone()], p.plastic.iter().map(|s| [s.log_jp]));
    layout::put_f32s(&mut buf[r[10].clone()], p.volume0.iter().map(|&v| [v]));
    layout::put_f32s(&mut buf[r[11].clone()], p.mass.iter().map(|&v| [v]));
    layout::put_u32s(&mut buf[r[12].clone()], &p.material);
    layout::put_u32s(&mut buf[r[13].clone()], &p.id);
    if let Some(inc) = &c.incremental {
        layout::put_f32s(&mut buf[r[14].clone()], inc.covariances.iter().map(|c| c.0));
        layout::put_f32s(&mut buf[r[15].clone()], inc.rotations.iter().map(|m| m.to_cols_array()));
    }
}

pub fn decode_state(bytes: &[u8]) -> Result<SolverCheckpoint, PayloadError> {
    let p = layout::decode(bytes)?;
    kind_is(&p, STATE_KIND)?;
    let n = p.scalar_u64("count")?;
    let f32s = |name: &str, k: u32| p.array_n(name, DType::F32, k, n).map(|a| a.bytes);
    let scalars = |name: &str| -> Result<Vec<f32>, PayloadError> {
        Ok(layout::get_f32s::<1, _>(f32s(name, 1)?, |[v]| v))
    };
    let yield_stress = scalars("yield_stress")?;
    let log_jp = scalars("log_jp")?;
    let plastic = yield_stress
        .into_iter()
        .zip(log_jp)
        .map(|(yield_stress, log_jp)| PlasticState { yield_stress, log_jp })
        .collect();
    let particles = Particles {
        x: layout::get_f32s::<3, _>(f32s("x", 3)?, Vec3::from_array),
        v: layout::get_f32s::<3, _>(f32s("v", 3)?, Vec3::from_array),
        c: layout::get_f32s::<9, _>(f32s("c", 9)?, |a| Mat3::from_cols_array(&a)),
        f: layout::get_f32s::<9, _>(f32s("f", 9)?, |a| Mat3::from_cols_array(&a)),
        plastic,
        volume0: scalars("volume0")?,
        mass: scalars("mass")?,
        material: layout::get_u32s(p.array_n("material", DType::U32, 1, n)?.bytes),
        id: layout::get_u32s(p.array_n("id", DType::U32, 1, n)?.bytes),
    };
    let incremental = match (p.find("incremental_covariances"), p.find("incremental_rotations")) {
        (None, None) => None,
        (Some(_), Some(_)) => {
            let covs = p.array("incremental_covariances", DType::F32, 6)?;
            let rots = p.array_n("incremental_rotations", DType::F32, 9, covs.elements)?;
            Some(IncrementalState {
                covariances: layout::get_f32s::<6, _>(covs.bytes, Covariance),
                rotations: layout::get_f32s::<9, _>(rots.bytes, |a| Mat3::from_cols_array(&a)),
            })
        }
        _ => return Err(PayloadError::HalfIncremental),
    };
    Ok(SolverCheckpoint {
        frame: p.scalar_u32("frame")?,
        state: SimState {
            particles,
            time: p.scalar_f64("time")?,
            substep: p.scalar_u64("substep")?,
        },
        incremental,
    })
}
