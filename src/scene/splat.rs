//! Reading the antimatter15 `.splat` format.
//!
//! Each splat is 32 bytes: position `f32 × 3`, linear scale `f32 × 3`, RGBA `u8 × 4` and a
//! quaternion `u8 × 4` in the order w x y z, each byte mapping to `(q − 128) / 128`. The format
//! has no header and holds colour only (SH degree 0), so the reader converts back to the stored
//! 3DGS values: `log_scale = ln(scale)`, `dc = (rgb / 255 − 0.5) / C0`, `logit = logit(a / 255)`.
//! A scale of zero or below gives a non-finite log scale, which the reader keeps as it is so
//! that [`super::repair`] can report and drop it.

use glam::Vec3;
use rayon::prelude::*;

use super::{GaussianScene, logit};

/// Bytes per splat.
pub const SPLAT_BYTES: usize = 32;

/// The degree-0 SH basis constant.
pub const SH_C0: f32 = 0.282_094_8;

/// Why a byte buffer is not a readable `.splat` file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SplatError {
    #[error("the file contains no splats (it is empty)")]
    Empty,
    #[error(
        "the file is {len} bytes long, which is not a multiple of {SPLAT_BYTES} bytes per splat \
         ({whole} whole splats and {left} bytes left over); it is cut short or not a .splat file"
    )]
    BadSize { len: usize, whole: usize, left: usize },
}

/// Parses a `.splat` buffer into a degree-0 scene.
pub fn parse(bytes: &[u8]) -> Result<GaussianScene, SplatError> {
    if bytes.is_empty() {
        return Err(SplatError::Empty);
    }
    if !bytes.len().is_multiple_of(SPLAT_BYTES) {
        return Err(SplatError::BadSize {
            len: bytes.len(),
            whole: bytes.len() / SPLAT_BYTES,
            left: bytes.len() % SPLAT_BYTES,
        });
    }
    let records = || bytes.par_chunks_exact(SPLAT_BYTES);
    let f = |r: &[u8], at: usize| {
        let mut b = [0u8; 4];
        b.copy_from_slice(&r[at..at + 4]);
        f32::from_le_bytes(b)
    };
    let positions = records().map(|r| Vec3::new(f(r, 0), f(r, 4), f(r, 8))).collect();
    let log_scales =
        records().map(|r| Vec3::new(f(r, 12), f(r, 16), f(r, 20)).map(f32::ln)).collect();
    let sh = records()
        .flat_map_iter(|r| (0..3).map(move |c| (r[24 + c] as f32 / 255.0 - 0.5) / SH_C0))
        .collect();
    let opacity_logits = records().map(|r| logit(r[27] as f32 / 255.0)).collect();
    let rotations = records()
        .map(|r| [r[28], r[29], r[30], r[31]].map(|q| (q as f32 - 128.0) / 128.0))
        .collect();
    Ok(GaussianScene {
        positions,
        normals: None,
        sh_degree: 0,
        sh,
        opacity_logits,
        log_scales,
        rotations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::sigmoid;

    fn splat(pos: [f32; 3], scale: [f32; 3], rgba: [u8; 4], rot: [u8; 4]) -> Vec<u8> {
        let mut out = Vec::new();
        for v in pos.iter().chain(&scale) {
            out.extend(v.to_le_bytes());
        }
        out.extend(rgba);
        out.extend(rot);
        out
    }

    #[test]
    fn two_splats_decode() {
        let mut bytes =
            splat([1.0, -2.0, 3.5], [0.5, 1.0, 2.0], [255, 0, 128, 204], [255, 128, 128, 128]);
        bytes.extend(splat([0.0; 3], [0.01, 0.02, 0.03], [10, 20, 30, 0], [128, 0, 192, 64]));
        assert_eq!(bytes.len(), 64);
        let s = parse(&bytes).unwrap();
        s.check_lengths().unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s.sh_degree, 0);
        assert_eq!(s.positions[0], Vec3::new(1.0, -2.0, 3.5));
        assert_eq!(s.positions[1], Vec3::ZERO);
        assert!((s.scale(0) - Vec3::new(0.5, 1.0, 2.0)).abs().max_element() < 1e-6);
        assert!((s.scale(1) - Vec3::new(0.01, 0.02, 0.03)).abs().max_element() < 1e-7);
        // Colour round trip: 0.5 + C0 · dc gives back the bytes.
        let rgb = |i: usize| {
            s.sh_of(i)
                .iter()
                .map(|&d| ((0.5 + SH_C0 * d) * 255.0).round() as u8)
                .collect::<Vec<_>>()
        };
        assert_eq!(rgb(0), vec![255, 0, 128]);
        assert_eq!(rgb(1), vec![10, 20, 30]);
        assert!((s.opacity(0) - 0.8).abs() < 1e-5);
        // Alpha 0 clamps to a finite, very negative logit.
        assert!(s.opacity_logits[1].is_finite() && s.opacity(1) < 1e-5);
        assert!(sigmoid(s.opacity_logits[1]) >= 0.0);
        assert_eq!(s.rotations[0], [127.0 / 128.0, 0.0, 0.0, 0.0]);
        assert_eq!(s.rotations[1], [0.0, -1.0, 0.5, -0.5]);
    }

    #[test]
    fn non_positive_scale_does_not_panic() {
        let bytes = splat([0.0; 3], [0.0, -1.0, 1.0], [0; 4], [128; 4]);
        let s = parse(&bytes).unwrap();
        assert_eq!(s.log_scales[0].x, f32::NEG_INFINITY);
        assert!(s.log_scales[0].y.is_nan());
        assert_eq!(s.log_scales[0].z, 0.0);
    }

    #[test]
    fn bad_sizes_are_errors() {
        assert_eq!(parse(&[]), Err(SplatError::Empty));
        assert!(parse(&[]).unwrap_err().to_string().contains("contains no splats"));
        let err = parse(&[0u8; 70]).unwrap_err();
        assert_eq!(err, SplatError::BadSize { len: 70, whole: 2, left: 6 });
        assert!(err.to_string().contains("70 bytes"), "{err}");
    }
}
