//! The self-describing binary layout of `/physsplat/frame` and `/physsplat/state` messages: a header
//! naming every array (type, components, element count, offset), then the raw little-endian arrays.
//! docs/checkpoint-format.md describes it byte by byte for readers in other languages.

use std::ops::Range;

/// First eight bytes of every payload.
pub const MAGIC: [u8; 8] = *b"PHYSSPLT";
/// Version of this layout (not of the messages' field sets, which the schema encoding names).
pub const VERSION: u32 = 1;
/// Arrays start on multiples of this, so a reader may map them in place.
const ALIGN: usize = 8;

/// Element type of an array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    U8 = 1,
    U32 = 2,
    U64 = 3,
    F32 = 4,
    F64 = 5,
    /// IEEE 754 binary16, for compact frames.
    F16 = 6,
}

impl DType {
    pub fn size(self) -> usize {
        match self {
            DType::U8 => 1,
            DType::F16 => 2,
            DType::U32 | DType::F32 => 4,
            DType::U64 | DType::F64 => 8,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DType::U8 => "u8",
            DType::U32 => "u32",
            DType::U64 => "u64",
            DType::F32 => "f32",
            DType::F64 => "f64",
            DType::F16 => "f16",
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            1 => DType::U8,
            2 => DType::U32,
            3 => DType::U64,
            4 => DType::F32,
            5 => DType::F64,
            6 => DType::F16,
            _ => return None,
        })
    }
}

/// One array of a payload as declared before encoding.
#[derive(Debug, Clone)]
pub struct Field {
    pub name: &'static str,
    pub dtype: DType,
    /// Numbers per element (3 for a position, 9 for a 3×3 matrix).
    pub components: u32,
    pub elements: u64,
}

impl Field {
    pub const fn new(name: &'static str, dtype: DType, components: u32, elements: u64) -> Self {
        Self { name, dtype, components, elements }
    }

    fn byte_len(&self) -> usize {
        self.dtype.size() * self.components as usize * self.elements as usize
    }
}

fn align_up(n: usize) -> usize {
    n.div_ceil(ALIGN) * ALIGN
}

/// Writes the header of a payload of `kind` holding `fields` into `buf` (cleared and sized to the
/// whole payload, zero-filled) and returns the byte range of each array, in order.
pub fn encode_header(buf: &mut Vec<u8>, kind: &str, fields: &[Field]) -> Vec<Range<usize>> {
    let mut header = Vec::with_capacity(64 + fields.len() * 40);
    header.extend_from_slice(&MAGIC);
    header.extend_from_slice(&VERSION.to_le_bytes());
    // Header length and total length are patched in below.
    header.extend_from_slice(&0u32.to_le_bytes());
    header.extend_from_slice(&0u64.to_le_bytes());
    header.extend_from_slice(&(kind.len() as u16).to_le_bytes());
    header.extend_from_slice(kind.as_bytes());
    header.extend_from_slice(&(fields.len() as u32).to_le_bytes());
    let mut offset_slots = Vec::with_capacity(fields.len());
    for f in fields {
        header.extend_from_slice(&(f.name.len() as u16).to_le_bytes());
        header.extend_from_slice(f.name.as_bytes());
        header.push(f.dtype as u8);
        header.push(0);
        header.extend_from_slice(&f.components.to_le_bytes());
        header.extend_from_slice(&f.elements.to_le_bytes());
        offset_slots.push(header.len());
        header.extend_from_slice(&0u64.to_le_bytes());
    }
    let header_len = align_up(header.len());
    let mut ranges = Vec::with_capacity(fields.len());
    let mut at = header_len;
    for (f, slot) in fields.iter().zip(offset_slots) {
        header[slot..slot + 8].copy_from_slice(&(at as u64).to_le_bytes());
        ranges.push(at..at + f.byte_len());
        at = align_up(at + f.byte_len());
    }
    header[12..16].copy_from_slice(&(header_len as u32).to_le_bytes());
    header[16..24].copy_from_slice(&(at as u64).to_le_bytes());
    buf.clear();
    buf.resize(at, 0);
    buf[..header.len()].copy_from_slice(&header);
    ranges
}

/// A parsed payload: its kind and arrays, borrowing the bytes.
#[derive(Debug)]
pub struct Payload<'a> {
    pub kind: &'a str,
    pub arrays: Vec<Array<'a>>,
}

/// One array of a parsed payload.
#[derive(Debug, Clone, Copy)]
pub struct Array<'a> {
    pub name: &'a str,
    pub dtype: DType,
    pub components: u32,
    pub elements: u64,
    pub bytes: &'a [u8],
}

/// Why a payload cannot be decoded. A payload is written whole and checksummed, so any of these
/// means the file was damaged or written by another program; simulate the frames again to replace it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PayloadError {
    #[error("the header ends early (byte {at})")]
    HeaderEndsEarly { at: usize },
    #[error("a name is not UTF-8")]
    NameNotUtf8,
    #[error("it does not start with the physsplat magic")]
    BadMagic,
    #[error("layout version {found} is not supported (this build reads {VERSION})")]
    UnsupportedVersion { found: u32 },
    #[error("it declares {declared} bytes but holds {actual}")]
    LengthMismatch { declared: u64, actual: usize },
    #[error("it declares {count} arrays, more than its size allows")]
    TooManyArrays { count: usize },
    #[error("array `{name}` has unknown element type {code}")]
    UnknownType { name: String, code: u8 },
    #[error("array `{name}` is impossibly large")]
    ArrayTooLarge { name: String },
    #[error("array `{name}` runs past the end of the payload")]
    ArrayPastEnd { name: String },
    #[error("array `{name}` has a bad offset {offset}")]
    BadOffset { name: String, offset: u64 },
    #[error("array `{name}` appears twice")]
    DuplicateArray { name: String },
    #[error("the array table runs past the declared header length")]
    TablePastHeader,
    #[error("array `{name}` is missing")]
    MissingArray { name: String },
    #[error(
        "array `{name}` is {}×{found_components} but should be {}×{components}",
        found.name(),
        dtype.name()
    )]
    WrongShape { name: String, found: DType, found_components: u32, dtype: DType, components: u32 },
    #[error("array `{name}` has {found} elements, expected {expected}")]
    WrongCount { name: String, found: u64, expected: u64 },
    #[error("the payload is a `{found}`, not a `{expected}`")]
    WrongKind { found: String, expected: &'static str },
    #[error("{rotations} rotations for {gaussians} Gaussians")]
    RotationCount { rotations: u64, gaussians: u64 },
    #[error("only one of the two incremental arrays is present")]
    HalfIncremental,
}

/// Reads a little cursor over untrusted bytes; every read is bounds-checked.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], PayloadError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or(PayloadError::HeaderEndsEarly { at: self.at })?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PayloadError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, PayloadError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32, PayloadError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, PayloadError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn str(&mut self) -> Result<&'a str, PayloadError> {
        let n = self.u16()? as usize;
        std::str::from_utf8(self.take(n)?).map_err(|_| PayloadError::NameNotUtf8)
    }
}

/// Parses a payload, checking every length and offset against the bytes.
pub fn decode(bytes: &[u8]) -> Result<Payload<'_>, PayloadError> {
    let mut c = Cursor { bytes, at: 0 };
    if c.take(8)? != MAGIC {
        return Err(PayloadError::BadMagic);
    }
    let version = c.u32()?;
    if version != VERSION {
        return Err(PayloadError::UnsupportedVersion { found: version });
    }
    let header_len = c.u32()? as usize;
    let total = c.u64()?;
    if total != bytes.len() as u64 {
        return Err(PayloadError::LengthMismatch { declared: total, actual: bytes.len() });
    }
    let kind = c.str()?;
    let count = c.u32()? as usize;
    if count > bytes.len() / 16 {
        return Err(PayloadError::TooManyArrays { count });
    }
    let mut arrays = Vec::with_capacity(count);
    for _ in 0..count {
        let name = c.str()?;
        let code = c.u8()?;
        let dtype = DType::from_code(code)
            .ok_or_else(|| PayloadError::UnknownType { name: name.into(), code })?;
        c.u8()?;
        let components = c.u32()?;
        let elements = c.u64()?;
        let offset = c.u64()?;
        let len = (dtype.size() as u64)
            .checked_mul(components as u64)
            .and_then(|n| n.checked_mul(elements))
            .ok_or_else(|| PayloadError::ArrayTooLarge { name: name.into() })?;
        let end = offset.checked_add(len).filter(|&e| e <= total);
        let end = end.ok_or_else(|| PayloadError::ArrayPastEnd { name: name.into() })?;
        if (offset as usize) < header_len || !(offset as usize).is_multiple_of(ALIGN) {
            return Err(PayloadError::BadOffset { name: name.into(), offset });
        }
        if arrays.iter().any(|a: &Array| a.name == name) {
            return Err(PayloadError::DuplicateArray { name: name.into() });
        }
        let bytes = &bytes[offset as usize..end as usize];
        arrays.push(Array { name, dtype, components, elements, bytes });
    }
    if c.at > header_len {
        return Err(PayloadError::TablePastHeader);
    }
    Ok(Payload { kind, arrays })
}

impl<'a> Payload<'a> {
    /// The array `name`, which must have the given type and component count.
    pub fn array(
        &self,
        name: &str,
        dtype: DType,
        components: u32,
    ) -> Result<Array<'a>, PayloadError> {
        let a = self.find(name).ok_or_else(|| PayloadError::MissingArray { name: name.into() })?;
        if a.dtype != dtype || a.components != components {
            return Err(PayloadError::WrongShape {
                name: name.into(),
                found: a.dtype,
                found_components: a.components,
                dtype,
                components,
            });
        }
        Ok(a)
    }

    pub fn find(&self, name: &str) -> Option<Array<'a>> {
        self.arrays.iter().find(|a| a.name == name).copied()
    }

    /// An array of `elements` elements, or an error naming the mismatch.
    pub fn array_n(
        &self,
        name: &str,
        dtype: DType,
        components: u32,
        elements: u64,
    ) -> Result<Array<'a>, PayloadError> {
        let a = self.array(name, dtype, components)?;
        if a.elements != elements {
            return Err(PayloadError::WrongCount {
                name: name.into(),
                found: a.elements,
                expected: elements,
            });
        }
        Ok(a)
    }

    pub fn scalar_u32(&self, name: &str) -> Result<u32, PayloadError> {
        let a = self.array_n(name, DType::U32, 1, 1)?;
        Ok(u32::from_le_bytes([a.bytes[0], a.bytes[1], a.bytes[2], a.bytes[3]]))
    }

    pub fn scalar_u64(&self, name: &str) -> Result<u64, PayloadError> {
        Ok(u64_at(self.array_n(name, DType::U64, 1, 1)?.bytes, 0))
    }

    pub fn scalar_f64(&self, name: &str) -> Result<f64, PayloadError> {
        Ok(f64::from_bits(u64_at(self.array_n(name, DType::F64, 1, 1)?.bytes, 0)))
    }
}

fn u64_at(b: &[u8], i: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[i..i + 8]);
    u64::from_le_bytes(a)
}

/// f32 `i` (in numbers, not bytes) of a little-endian byte slice.
#[inline]
pub fn f32_at(b: &[u8], i: usize) -> f32 {
    let j = 4 * i;
    f32::from_le_bytes([b[j], b[j + 1], b[j + 2], b[j + 3]])
}

/// Writes `values` as little-endian f32s into `dst`, `K` numbers per element.
#[inline]
pub fn put_f32s<const K: usize>(dst: &mut [u8], values: impl Iterator<Item = [f32; K]>) {
    for (d, v) in dst.chunks_exact_mut(4 * K).zip(values) {
        for (dd, x) in d.chunks_exact_mut(4).zip(v) {
            dd.copy_from_slice(&x.to_le_bytes());
        }
    }
}

/// Writes `values` as little-endian f16s (rounded to nearest) into `dst`, `K` numbers per element.
#[inline]
pub fn put_f16s<const K: usize>(dst: &mut [u8], values: impl Iterator<Item = [f32; K]>) {
    for (d, v) in dst.chunks_exact_mut(2 * K).zip(values) {
        for (dd, x) in d.chunks_exact_mut(2).zip(v) {
            dd.copy_from_slice(&half::f16::from_f32(x).to_le_bytes());
        }
    }
}

/// Reads little-endian f16s from `src` as f32s, `K` numbers per element, mapping each element
/// with `f`.
#[inline]
pub fn get_f16s<const K: usize, T>(src: &[u8], f: impl Fn([f32; K]) -> T) -> Vec<T> {
    src.chunks_exact(2 * K)
        .map(|c| {
            let mut v = [0f32; K];
            for (x, b) in v.iter_mut().zip(c.chunks_exact(2)) {
                *x = half::f16::from_le_bytes([b[0], b[1]]).to_f32();
            }
            f(v)
        })
        .collect()
}

/// Reads little-endian f32s from `src`, `K` numbers per element, mapping each element with `f`.
#[inline]
pub fn get_f32s<const K: usize, T>(src: &[u8], f: impl Fn([f32; K]) -> T) -> Vec<T> {
    src.chunks_exact(4 * K)
        .map(|c| {
            let mut v = [0f32; K];
            for (k, x) in v.iter_mut().enumerate() {
                *x = f32_at(c, k);
            }
            f(v)
        })
        .collect()
}

/// Writes u32s little-endian into `dst`.
pub fn put_u32s(dst: &mut [u8], values: &[u32]) {
    for (d, v) in dst.chunks_exact_mut(4).zip(values) {
        d.copy_from_slice(&v.to_le_bytes());
    }
}

pub fn get_u32s(src: &[u8]) -> Vec<u32> {
    src.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        let fields = [
            Field::new("frame", DType::U32, 1, 1),
            Field::new("time", DType::F64, 1, 1),
            Field::new("x", DType::F32, 3, 2),
            Field::new("empty", DType::F32, 4, 0),
        ];
        let mut buf = Vec::new();
        let r = encode_header(&mut buf, "test", &fields);
        buf[r[0].clone()].copy_from_slice(&7u32.to_le_bytes());
        buf[r[1].clone()].copy_from_slice(&0.25f64.to_le_bytes());
        put_f32s(&mut buf[r[2].clone()], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]].into_iter());
        buf
    }

    #[test]
    fn header_round_trip_and_alignment() {
        let buf = sample();
        let p = decode(&buf).unwrap();
        assert_eq!(p.kind, "test");
        assert_eq!(p.scalar_u32("frame").unwrap(), 7);
        assert_eq!(p.scalar_f64("time").unwrap(), 0.25);
        let x = p.array_n("x", DType::F32, 3, 2).unwrap();
        assert_eq!(get_f32s::<3, _>(x.bytes, |v| v), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(p.array("empty", DType::F32, 4).unwrap().elements, 0);
        for a in &p.arrays {
            let off = a.bytes.as_ptr() as usize - buf.as_ptr() as usize;
            assert_eq!(off % 8, 0, "{}", a.name);
        }
        assert_eq!(buf.len() % 8, 0);
        assert!(matches!(
            p.array("x", DType::F32, 4),
            Err(PayloadError::WrongShape { found: DType::F32, found_components: 3, .. })
        ));
        assert_eq!(
            p.array("nope", DType::F32, 3).unwrap_err(),
            PayloadError::MissingArray { name: "nope".into() }
        );
        assert!(matches!(
            p.array_n("x", DType::F32, 3, 5),
            Err(PayloadError::WrongCount { found: 2, expected: 5, .. })
        ));
    }

    #[test]
    fn corrupt_payloads_are_errors_not_panics() {
        let buf = sample();
        for cut in 0..buf.len() {
            assert!(decode(&buf[..cut]).is_err(), "cut at {cut}");
        }
        assert_eq!(decode(&buf[..4]).unwrap_err(), PayloadError::HeaderEndsEarly { at: 0 });
        let mut wrong_magic = buf.clone();
        wrong_magic[0] = b'X';
        assert_eq!(decode(&wrong_magic).unwrap_err(), PayloadError::BadMagic);
        for i in 0..buf.len() {
            for bit in [0x01u8, 0x80] {
                let mut b = buf.clone();
                b[i] ^= bit;
                // Flips in the arrays' bytes decode (the checksum catches those); none may panic.
                let _ = decode(&b).map(|p| {
                    let _ = p.scalar_u32("frame");
                    let _ = p.array_n("x", DType::F32, 3, 2);
                });
            }
        }
    }
}
