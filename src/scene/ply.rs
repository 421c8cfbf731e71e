//! Reading and writing 3DGS PLY files (`binary_little_endian 1.0`, one `vertex` element), and
//! reading plain PLY point clouds.
//!
//! The scene reader ([`parse`]) takes the properties of a trained 3DGS scene in any order, skips
//! unknown extra properties by their byte size, accepts `float` or `double` for the known ones and
//! ignores any elements that follow the vertex data. Values are kept as stored (logit opacity, log
//! scale, unnormalised quaternion); `f_rest` is converted from the file's channel-major order to the
//! interleaved layout of [`GaussianScene::sh`].
//!
//! The point-cloud reader ([`parse_points`]) shares the header parsing and takes the `x y z` and
//! optional `red green blue` of the vertices, in ASCII or binary little-endian, as COLMAP's
//! `points3D.ply` and 3DGS's random `points3d.ply` store them.
//!
//! The writer emits the standard layout `x y z [nx ny nz] f_dc_0..2 f_rest_* opacity scale_0..2
//! rot_0..3`, all `float`, with normals only when the scene has them, so a write followed by a
//! read gives back an identical scene.

use rayon::prelude::*;

use super::{GaussianScene, MAX_SH_DEGREE, sh_coeffs_for_degree};
use crate::exit::{Exit, ExitClass};
use glam::Vec3;

/// Headers longer than this are refused; real 3DGS headers are a few KiB.
pub const MAX_HEADER_BYTES: usize = 1 << 20;
/// Properties per element above this are refused (degree 3 needs 62).
pub const MAX_PROPERTIES: usize = 1000;

const REQUIRED_HINT: &str = "a 3DGS PLY needs x y z f_dc_0..2 opacity scale_0..2 rot_0..3";

/// Why a byte buffer is not a readable 3DGS PLY.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlyError {
    #[error("the file is empty")]
    Empty,
    #[error("not a PLY file: it does not start with the line `ply`")]
    NotPly,
    #[error("the PLY header has no `end_header` line (the file is cut short or not a PLY)")]
    HeaderUnterminated,
    #[error("the PLY header is longer than {max} bytes without an `end_header` line")]
    HeaderTooLarge { max: usize },
    #[error("line {line} of the PLY header is not valid text")]
    HeaderNotText { line: usize },
    #[error("line {line} of the PLY header (`{text}`) cannot be read: {reason}")]
    BadHeaderLine { line: usize, text: String, reason: String },
    #[error("the PLY header has no `format` line")]
    MissingFormat,
    #[error(
        "unsupported PLY format `{0}`; only `binary_little_endian 1.0` is supported \
         (convert the file, e.g. by saving it as binary little-endian from your 3DGS tool)"
    )]
    UnsupportedFormat(String),
    #[error("element `{element}` has an unparsable count `{text}`")]
    BadElementCount { element: String, text: String },
    #[error("element `{element}` has more than {max} properties")]
    TooManyProperties { element: String, max: usize },
    #[error("property `{property}` has unknown type `{ty}`")]
    UnknownType { property: String, ty: String },
    #[error("property `{0}` appears twice in the vertex element")]
    DuplicateProperty(String),
    #[error("the PLY file has no `vertex` element, so it holds no Gaussians")]
    NoVertexElement,
    #[error(
        "the vertex element has a list property `{0}`; a 3DGS PLY holds only scalar properties"
    )]
    ListProperty(String),
    #[error(
        "this is a compressed PLY (it has `{0}`), which is not supported; decompress it to a \
         standard 3DGS PLY first"
    )]
    CompressedPly(String),
    #[error("missing property `{name}`; {hint}")]
    MissingProperty { name: String, hint: String },
    #[error("property `{property}` has type {found}, expected float")]
    WrongType { property: String, found: String },
    #[error(
        "the file has {0} `f_rest_*` properties; a 3DGS PLY has 0, 9, 24 or 45 \
         (SH degree 0, 1, 2 or 3)"
    )]
    BadRestCount(usize),
    #[error("normals are incomplete: `{present}` is present but `{missing}` is missing")]
    IncompleteNormals { present: String, missing: String },
    #[error(
        "element `{element}` before the vertex data is cut short, so the vertex data cannot be \
         located"
    )]
    TruncatedElement { element: String },
    #[error(
        "the header declares {count} Gaussians of {stride} bytes each, which is more data than \
         any file can hold"
    )]
    CountTooLarge { count: u64, stride: usize },
    #[error(
        "file ends after {complete} of {count} Gaussians (expected {expected} bytes of vertex \
         data, found {found})"
    )]
    Truncated { complete: usize, count: usize, expected: usize, found: usize },
}

/// Why a byte buffer is not a readable PLY point cloud.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PointCloudError {
    /// The header cannot be read (shared with the 3DGS reader).
    #[error(transparent)]
    Header(#[from] PlyError),
    #[error(
        "unsupported PLY format `{0}`; a point cloud must be `ascii` or `binary_little_endian` \
         (convert the file, e.g. by saving it as binary little-endian)"
    )]
    UnsupportedFormat(String),
    #[error(
        "the vertex element has a list property `{0}`; the vertices of a point cloud hold only \
         scalar properties"
    )]
    ListProperty(String),
    #[error(
        "the vertices have no `x y z` properties; a point cloud needs them (and may have \
         `red green blue`)"
    )]
    NoPositions,
    #[error("the ASCII vertex data is not text")]
    AsciiNotText,
    #[error("vertex {index} is not a list of numbers")]
    NotNumbers { index: usize },
    #[error("vertex {index} has {found} values, expected {expected}")]
    ShortRow { index: usize, found: usize, expected: usize },
    #[error(
        "the file ends before its {count} vertices: it holds {found} (it is cut short, or its \
         header declares more vertices than it has)"
    )]
    Truncated { found: usize, count: usize },
}

/// Bad input (exit 3): reading the same bytes again gives the same error.
impl ExitClass for PointCloudError {
    fn exit(&self) -> Exit {
        Exit::BadInput
    }
}

/// A PLY point cloud: positions, and colours in [0, 1] (grey where the file has none).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    pub positions: Vec<Vec3>,
    pub colors: Vec<Vec3>,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Reads an unsigned list length; `None` for a float type or a negative value.
    fn read_count(self, b: &[u8]) -> Option<usize> {
        let v: i64 = match self {
            Self::I8 => i8::from_le_bytes(b.get(..1)?.try_into().ok()?).into(),
            Self::U8 => (*b.first()?).into(),
            Self::I16 => i16::from_le_bytes(b.get(..2)?.try_into().ok()?).into(),
            Self::U16 => u16::from_le_bytes(b.get(..2)?.try_into().ok()?).into(),
            Self::I32 => i32::from_le_bytes(b.get(..4)?.try_into().ok()?).into(),
            Self::U32 => u32::from_le_bytes(b.get(..4)?.try_into().ok()?).into(),
            Self::F32 | Self::F64 => return None,
        };
        usize::try_from(v).ok()
    }

    /// Reads a little-endian value; `b` holds at least [`Scalar::size`] bytes.
    fn read_f64(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Self::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Self::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }

    /// The factor that maps a colour of this type to [0, 1]: integer colours span their type's
    /// range, as in COLMAP's `uchar` files; floats are taken as they are.
    fn color_scale(self) -> f64 {
        match self {
            Self::U8 => 1.0 / 255.0,
            Self::U16 => 1.0 / 65535.0,
            _ => 1.0,
        }
    }
}

#[derive(Debug, Clone)]
enum PropertyKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    ty_name: String,
    kind: PropertyKind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
}

impl Element {
    /// Bytes per record when every property is a scalar.
    fn scalar_stride(&self) -> Option<usize> {
        self.properties.iter().try_fold(0usize, |acc, p| match p.kind {
            PropertyKind::Scalar(s) => acc.checked_add(s.size()),
            PropertyKind::List { .. } => None,
        })
    }
}

/// How the records after the header are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLittleEndian,
}

/// Which reader parses the header, and so which formats it takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reader {
    /// 3DGS scenes: `binary_little_endian 1.0` only.
    Scene,
    /// Point clouds: `ascii` or `binary_little_endian`, any version.
    PointCloud,
}

struct Header {
    elements: Vec<Element>,
    encoding: Encoding,
    /// Offset of the first byte after `end_header\n`.
    data_start: usize,
}

/// Finds the end of the header and returns its text and the data offset.
fn split_header(bytes: &[u8]) -> Result<(&[u8], usize), PlyError> {
    if bytes.is_empty() {
        return Err(PlyError::Empty);
    }
    if !(bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")) {
        // A cut-short file may hold only a prefix of the magic line.
        return Err(if b"ply\n".starts_with(bytes) || b"ply\r\n".starts_with(bytes) {
            PlyError::HeaderUnterminated
        } else {
            PlyError::NotPly
        });
    }
    let window = &bytes[..bytes.len().min(MAX_HEADER_BYTES)];
    const END: &[u8] = b"end_header";
    let mut line_start = 0;
    while line_start < window.len() {
        let line_end = window[line_start..].iter().position(|&b| b == b'\n');
        let Some(rel) = line_end else { break };
        let line = &window[line_start..line_start + rel];
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line == END {
            return Ok((&window[..line_start], line_start + rel + 1));
        }
        line_start += rel + 1;
    }
    if bytes.len() > MAX_HEADER_BYTES {
        Err(PlyError::HeaderTooLarge { max: MAX_HEADER_BYTES })
    } else {
        Err(PlyError::HeaderUnterminated)
    }
}

fn parse_header(bytes: &[u8], reader: Reader) -> Result<Header, PlyError> {
    let (text, data_start) = split_header(bytes)?;
    let mut elements: Vec<Element> = Vec::new();
    let mut encoding = None;
    for (idx, raw) in text.split(|&b| b == b'\n').enumerate() {
        let line_no = idx + 1;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let line =
            std::str::from_utf8(raw).map_err(|_| PlyError::HeaderNotText { line: line_no })?;
        let bad = |reason: &str| PlyError::BadHeaderLine {
            line: line_no,
            text: line.chars().take(80).collect(),
            reason: reason.to_string(),
        };
        let mut words = line.split_ascii_whitespace();
        let Some(keyword) = words.next() else { continue };
        match keyword {
            "ply" if idx == 0 => {}
            "comment" | "obj_info" => {}
            "format" => {
                let rest: Vec<&str> = words.collect();
                encoding = Some(match (reader, rest.as_slice()) {
                    (_, ["binary_little_endian", "1.0"]) => Encoding::BinaryLittleEndian,
                    (Reader::PointCloud, ["binary_little_endian", _]) => {
                        Encoding::BinaryLittleEndian
                    }
                    (Reader::PointCloud, ["ascii", _]) => Encoding::Ascii,
                    _ => return Err(PlyError::UnsupportedFormat(rest.join(" "))),
                });
            }
            "element" => {
                let (Some(name), Some(count), None) = (words.next(), words.next(), words.next())
                else {
                    return Err(bad("expected `element <name> <count>`"));
                };
                let count = count.parse::<u64>().map_err(|_| PlyError::BadElementCount {
                    element: name.to_string(),
                    text: count.to_string(),
                })?;
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(bad("a property comes before any element"));
                };
                if element.properties.len() >= MAX_PROPERTIES {
                    return Err(PlyError::TooManyProperties {
                        element: element.name.clone(),
                        max: MAX_PROPERTIES,
                    });
                }
                let ws: Vec<&str> = words.collect();
                let property = match ws.as_slice() {
                    ["list", count, item, name] => {
                        let scalar = |t: &str| {
                            Scalar::parse(t).ok_or_else(|| PlyError::UnknownType {
                                property: name.to_string(),
                                ty: t.to_string(),
                            })
                        };
                        Property {
                            name: name.to_string(),
                            ty_name: format!("list {count} {item}"),
                            kind: PropertyKind::List { count: scalar(count)?, item: scalar(item)? },
                        }
                    }
                    [ty, name] => Property {
                        name: name.to_string(),
                        ty_name: ty.to_string(),
                        kind: PropertyKind::Scalar(Scalar::parse(ty).ok_or_else(|| {
                            PlyError::UnknownType { property: name.to_string(), ty: ty.to_string() }
                        })?),
                    },
                    _ => {
                        return Err(bad("expected `property <type> <name>` or \
                             `property list <count type> <item type> <name>`"));
                    }
                };
                element.properties.push(property);
            }
            _ => return Err(bad("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or(PlyError::MissingFormat)?;
    Ok(Header { elements, encoding, data_start })
}

/// Skips one element's records starting at `pos`, returning the offset after them.
fn skip_element(bytes: &[u8], pos: usize, element: &Element) -> Result<usize, PlyError> {
    let truncated = || PlyError::TruncatedElement { element: element.name.clone() };
    if let Some(stride) = element.scalar_stride() {
        let len = usize::try_from(element.count)
            .ok()
            .and_then(|c| c.checked_mul(stride))
            .ok_or_else(truncated)?;
        let end = pos.checked_add(len).ok_or_else(truncated)?;
        return if end <= bytes.len() { Ok(end) } else { Err(truncated()) };
    }
    // Lists force a walk over every record; every step is bounds-checked.
    let mut pos = pos;
    for _ in 0..element.count {
        for p in &element.properties {
            match p.kind {
                PropertyKind::Scalar(s) => pos = pos.checked_add(s.size()).ok_or_else(truncated)?,
                PropertyKind::List { count, item } => {
                    let n =
                        bytes.get(pos..).and_then(|b| count.read_count(b)).ok_or_else(truncated)?;
                    let len = n.checked_mul(item.size()).ok_or_else(truncated)?;
                    pos = pos
                        .checked_add(count.size())
                        .and_then(|p| p.checked_add(len))
                        .ok_or_else(truncated)?;
                }
            }
            if pos > bytes.len() {
                return Err(truncated());
            }
        }
    }
    Ok(pos)
}

/// Where one known value sits in a vertex record.
#[derive(Debug, Clone, Copy)]
struct Field {
    offset: usize,
    double: bool,
}

impl Field {
    #[inline(always)]
    fn read(self, record: &[u8]) -> f32 {
        // Offsets are checked against the stride before any read, so the slices exist.
        if self.double {
            let mut b = [0u8; 8];
            if let Some(s) = record.get(self.offset..self.offset + 8) {
                b.copy_from_slice(s);
            }
            f64::from_le_bytes(b) as f32
        } else {
            let mut b = [0u8; 4];
            if let Some(s) = record.get(self.offset..self.offset + 4) {
                b.copy_from_slice(s);
            }
            f32::from_le_bytes(b)
        }
    }
}

/// Offsets of every known property in the vertex record.
struct Layout {
    stride: usize,
    position: [Field; 3],
    normal: Option<[Field; 3]>,
    dc: [Field; 3],
    /// In file order: `f_rest_0..`.
    rest: Vec<Field>,
    opacity: Field,
    scale: [Field; 3],
    rotation: [Field; 4],
    sh_degree: u32,
}

fn vertex_layout(element: &Element) -> Result<Layout, PlyError> {
    use std::collections::HashMap;
    let mut offsets: HashMap<&str, (usize, &Property)> = HashMap::new();
    // Repeated unknown properties are harmless; a repeated known one is ambiguous.
    let mut repeated: Vec<&str> = Vec::new();
    let mut offset = 0usize;
    for p in &element.properties {
        let PropertyKind::Scalar(s) = p.kind else {
            return Err(PlyError::ListProperty(p.name.clone()));
        };
        if offsets.contains_key(p.name.as_str()) {
            repeated.push(p.name.as_str());
        } else {
            offsets.insert(p.name.as_str(), (offset, p));
        }
        // At most MAX_PROPERTIES × 8 bytes, so this cannot overflow.
        offset += s.size();
    }
    let stride = offset;
    for packed in ["packed_position", "packed_rotation", "packed_scale", "packed_color"] {
        if offsets.contains_key(packed) {
            return Err(PlyError::CompressedPly(packed.to_string()));
        }
    }
    let field = |name: &str| -> Result<Option<Field>, PlyError> {
        if repeated.contains(&name) {
            return Err(PlyError::DuplicateProperty(name.to_string()));
        }
        let Some(&(offset, p)) = offsets.get(name) else { return Ok(None) };
        match p.kind {
            PropertyKind::Scalar(Scalar::F32) => Ok(Some(Field { offset, double: false })),
            PropertyKind::Scalar(Scalar::F64) => Ok(Some(Field { offset, double: true })),
            _ => Err(PlyError::WrongType { property: name.to_string(), found: p.ty_name.clone() }),
        }
    };
    let required = |name: &str| -> Result<Field, PlyError> {
        field(name)?.ok_or_else(|| PlyError::MissingProperty {
            name: name.to_string(),
            hint: REQUIRED_HINT.to_string(),
        })
    };
    let position = [required("x")?, required("y")?, required("z")?];
    let normal = {
        let n = [field("nx")?, field("ny")?, field("nz")?];
        match n {
            [Some(a), Some(b), Some(c)] => Some([a, b, c]),
            [None, None, None] => None,
            _ => {
                let names = ["nx", "ny", "nz"];
                let present = names[n.iter().position(Option::is_some).unwrap_or(0)];
                let missing = names[n.iter().position(Option::is_none).unwrap_or(0)];
                return Err(PlyError::IncompleteNormals {
                    present: present.to_string(),
                    missing: missing.to_string(),
                });
            }
        }
    };
    let dc = [required("f_dc_0")?, required("f_dc_1")?, required("f_dc_2")?];
    let rest_count = element.properties.iter().filter(|p| p.name.starts_with("f_rest_")).count();
    let sh_degree = (0..=MAX_SH_DEGREE)
        .find(|&d| 3 * (sh_coeffs_for_degree(d) - 1) == rest_count)
        .ok_or(PlyError::BadRestCount(rest_count))?;
    let rest = (0..rest_count)
        .map(|j| {
            field(&format!("f_rest_{j}"))?.ok_or_else(|| PlyError::MissingProperty {
                name: format!("f_rest_{j}"),
                hint: format!(
                    "the {rest_count} `f_rest_*` properties must be numbered 0..{}",
                    rest_count - 1
                ),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Layout {
        stride,
        position,
        normal,
        dc,
        rest,
        opacity: required("opacity")?,
        scale: [required("scale_0")?, required("scale_1")?, required("scale_2")?],
        rotation: [required("rot_0")?, required("rot_1")?, required("rot_2")?, required("rot_3")?],
        sh_degree,
    })
}

/// Parses a binary little-endian 3DGS PLY.
pub fn parse(bytes: &[u8]) -> Result<GaussianScene, PlyError> {
    parse_counting_unread(bytes).map(|(scene, _)| scene)
}

/// Parses a binary little-endian 3DGS PLY, and counts the bytes at its end that no element of
/// the header accounts for: a header that counts fewer vertices than the file holds drops the
/// rest without an error, so the caller can warn.
pub fn parse_counting_unread(bytes: &[u8]) -> Result<(GaussianScene, usize), PlyError> {
    let header = parse_header(bytes, Reader::Scene)?;
    let mut pos = header.data_start;
    let mut vertex = None;
    for (i, element) in header.elements.iter().enumerate() {
        if element.name == "vertex" {
            vertex = Some((i, element));
            break;
        }
        pos = skip_element(bytes, pos, element)?;
    }
    let (index, element) = vertex.ok_or(PlyError::NoVertexElement)?;
    let layout = vertex_layout(element)?;
    let stride = layout.stride;
    let available = bytes.len().saturating_sub(pos);
    let count = usize::try_from(element.count)
        .ok()
        .filter(|&c| c.checked_mul(stride).is_some())
        .ok_or(PlyError::CountTooLarge { count: element.count, stride })?;
    let expected = count * stride;
    if expected > available {
        return Err(PlyError::Truncated {
            complete: available.checked_div(stride).unwrap_or(0),
            count,
            expected,
            found: available,
        });
    }
    let data = &bytes[pos..pos + expected];
    // Elements after the vertices are not read, but they account for their bytes; when one of
    // them cannot be walked, nothing is said about the rest.
    let mut end = Some(pos + expected);
    for later in &header.elements[index + 1..] {
        end = end.and_then(|at| skip_element(bytes, at, later).ok());
    }
    let unread = end.map_or(0, |end| bytes.len() - end);
    Ok((decode_vertices(data, count, &layout), unread))
}

/// Gaussians decoded per parallel task.
const BLOCK: usize = 8192;

/// Mutable output slices for one block of Gaussians.
struct Block<'a> {
    records: &'a [u8],
    positions: &'a mut [Vec3],
    normals: Option<&'a mut [Vec3]>,
    sh: &'a mut [f32],
    opacity_logits: &'a mut [f32],
    log_scales: &'a mut [Vec3],
    rotations: &'a mut [[f32; 4]],
}

/// Decodes every record in one pass over the data, a block of Gaussians per task.
fn decode_vertices(data: &[u8], count: usize, layout: &Layout) -> GaussianScene {
    let k = sh_coeffs_for_degree(layout.sh_degree);
    let per = k * 3;
    // File order is channel-major: rest index j = c · (K − 1) + (k − 1).
    let rest: Vec<(Field, usize)> = layout
        .rest
        .iter()
        .enumerate()
        .map(|(j, &f)| (f, (1 + j % (k - 1)) * 3 + j / (k - 1)))
        .collect();
    let mut scene = GaussianScene {
        positions: vec![Vec3::ZERO; count],
        normals: layout.normal.map(|_| vec![Vec3::ZERO; count]),
        sh_degree: layout.sh_degree,
        sh: vec![0.0; count * per],
        opacity_logits: vec![0.0; count],
        log_scales: vec![Vec3::ZERO; count],
        rotations: vec![[0.0; 4]; count],
    };
    let stride = layout.stride;
    let mut normals = scene.normals.as_mut().map(|n| n.chunks_mut(BLOCK));
    let blocks: Vec<Block> = data
        .chunks(BLOCK * stride)
        .zip(scene.positions.chunks_mut(BLOCK))
        .zip(scene.sh.chunks_mut(BLOCK * per))
        .zip(scene.opacity_logits.chunks_mut(BLOCK))
        .zip(scene.log_scales.chunks_mut(BLOCK))
        .zip(scene.rotations.chunks_mut(BLOCK))
        .map(|(((((records, positions), sh), opacity_logits), log_scales), rotations)| Block {
            records,
            positions,
            normals: normals.as_mut().and_then(Iterator::next),
            sh,
            opacity_logits,
            log_scales,
            rotations,
        })
        .collect();
    let vec3 = |f: &[Field; 3], r: &[u8]| Vec3::new(f[0].read(r), f[1].read(r), f[2].read(r));
    blocks.into_par_iter().for_each(|mut b| {
        for (j, r) in b.records.chunks_exact(stride).enumerate() {
            b.positions[j] = vec3(&layout.position, r);
            if let (Some(n), Some(f)) = (b.normals.as_deref_mut(), &layout.normal) {
                n[j] = vec3(f, r);
            }
            let sh = &mut b.sh[j * per..(j + 1) * per];
            for (o, f) in sh.iter_mut().zip(&layout.dc) {
                *o = f.read(r);
            }
            for &(f, at) in &rest {
                sh[at] = f.read(r);
            }
            b.opacity_logits[j] = layout.opacity.read(r);
            b.log_scales[j] = vec3(&layout.scale, r);
            b.rotations[j] = layout.rotation.map(|f| f.read(r));
        }
    });
    scene
}

/// Parses a PLY point cloud: the `x y z` of its `vertex` element, and `red green blue` when the
/// vertices have all three (integer colours are scaled by their type's maximum, floats taken as
/// they are, then clamped to [0, 1]; grey without them). ASCII or binary little-endian; elements
/// before the vertices are skipped and elements after them ignored.
///
/// A 3DGS PLY reads too, as its centres; its colours are grey, since it has no `red green blue`.
pub fn parse_points(bytes: &[u8]) -> Result<PointCloud, PointCloudError> {
    let header = parse_header(bytes, Reader::PointCloud).map_err(|e| match e {
        PlyError::UnsupportedFormat(format) => PointCloudError::UnsupportedFormat(format),
        e => PointCloudError::Header(e),
    })?;
    let position =
        header.elements.iter().position(|e| e.name == "vertex").ok_or(PlyError::NoVertexElement)?;
    let (before, rest) = header.elements.split_at(position);
    let vertex = &rest[0];
    let mut scalars = Vec::with_capacity(vertex.properties.len());
    for p in &vertex.properties {
        match p.kind {
            PropertyKind::Scalar(s) => scalars.push(s),
            PropertyKind::List { .. } => return Err(PointCloudError::ListProperty(p.name.clone())),
        }
    }
    // The first property of each name is the one read.
    let find = |name: &str| vertex.properties.iter().position(|p| p.name == name);
    let (Some(x), Some(y), Some(z)) = (find("x"), find("y"), find("z")) else {
        return Err(PointCloudError::NoPositions);
    };
    let rgb = match (find("red"), find("green"), find("blue")) {
        (Some(r), Some(g), Some(b)) => Some([r, g, b]),
        _ => None,
    };
    // Vertex counts beyond the address space cannot fit in the file either.
    let count = usize::try_from(vertex.count).unwrap_or(usize::MAX);
    let mut cloud = PointCloud {
        positions: Vec::with_capacity(count.min(1 << 24)),
        colors: Vec::with_capacity(count.min(1 << 24)),
    };
    let mut push = |row: &dyn Fn(usize) -> f64| {
        cloud.positions.push(Vec3::new(row(x) as f32, row(y) as f32, row(z) as f32));
        cloud.colors.push(match rgb {
            Some(channels) => {
                let [r, g, b] = channels.map(|i| (row(i) * scalars[i].color_scale()) as f32);
                Vec3::new(r, g, b).clamp(Vec3::ZERO, Vec3::ONE)
            }
            None => Vec3::splat(0.5),
        });
    };
    let body = &bytes[header.data_start..];
    match header.encoding {
        Encoding::Ascii => {
            let text = std::str::from_utf8(body).map_err(|_| PointCloudError::AsciiNotText)?;
            // One record per line, so the elements before the vertices take one line each.
            let skip = before.iter().fold(0u64, |n, e| n.saturating_add(e.count));
            let skip = usize::try_from(skip).unwrap_or(usize::MAX);
            let lines = text.lines().filter(|l| !l.trim().is_empty());
            let mut found = 0;
            for (index, line) in lines.skip(skip).take(count).enumerate() {
                let row: Result<Vec<f64>, _> =
                    line.split_whitespace().map(str::parse::<f64>).collect();
                let row = row.map_err(|_| PointCloudError::NotNumbers { index })?;
                if row.len() < scalars.len() {
                    return Err(PointCloudError::ShortRow {
                        index,
                        found: row.len(),
                        expected: scalars.len(),
                    });
                }
                push(&|i| row[i]);
                found += 1;
            }
            if found < count {
                return Err(PointCloudError::Truncated { found, count });
            }
        }
        Encoding::BinaryLittleEndian => {
            let mut pos = header.data_start;
            for element in before {
                pos = skip_element(bytes, pos, element)?;
            }
            let mut offsets = Vec::with_capacity(scalars.len());
            let mut stride = 0;
            for s in &scalars {
                offsets.push(stride);
                stride += s.size();
            }
            let data = &bytes[pos..];
            let found = data.len().checked_div(stride).unwrap_or(0);
            if count.checked_mul(stride).is_none_or(|len| len > data.len()) {
                return Err(PointCloudError::Truncated { found, count });
            }
            for record in data.chunks_exact(stride).take(count) {
                push(&|i| scalars[i].read_f64(&record[offsets[i]..]));
            }
        }
    }
    Ok(cloud)
}

/// Writes the scene as a standard 3DGS PLY (all `float`, normals only when present).
///
/// # Panics
/// When the scene's arrays disagree in length; [`GaussianScene::check_lengths`] tells beforehand.
pub fn write(scene: &GaussianScene) -> Vec<u8> {
    let n = scene.len();
    let k = scene.sh_coeffs();
    let rest_count = 3 * (k - 1);
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    header.push_str(&format!("element vertex {n}\n"));
    let mut names: Vec<String> = ["x", "y", "z"].map(String::from).to_vec();
    if scene.normals.is_some() {
        names.extend(["nx", "ny", "nz"].map(String::from));
    }
    names.extend((0..3).map(|c| format!("f_dc_{c}")));
    names.extend((0..rest_count).map(|j| format!("f_rest_{j}")));
    names.push("opacity".into());
    names.extend((0..3).map(|c| format!("scale_{c}")));
    names.extend((0..4).map(|c| format!("rot_{c}")));
    for name in &names {
        header.push_str("property float ");
        header.push_str(name);
        header.push('\n');
    }
    header.push_str("end_header\n");

    let stride = names.len() * 4;
    let mut out = Vec::with_capacity(header.len() + n * stride);
    out.extend_from_slice(header.as_bytes());
    let body_start = out.len();
    out.resize(body_start + n * stride, 0);
    let per = k * 3;
    out[body_start..].par_chunks_exact_mut(stride.max(1)).enumerate().for_each(|(i, rec)| {
        let mut at = 0;
        let mut put = |v: f32| {
            rec[at..at + 4].copy_from_slice(&v.to_le_bytes());
            at += 4;
        };
        let p = scene.positions[i];
        put(p.x);
        put(p.y);
        put(p.z);
        if let Some(nrm) = &scene.normals {
            let v = nrm[i];
            put(v.x);
            put(v.y);
            put(v.z);
        }
        let sh = &scene.sh[i * per..(i + 1) * per];
        for &v in &sh[..3] {
            put(v);
        }
        for c in 0..3 {
            for kk in 1..k {
                put(sh[kk * 3 + c]);
            }
        }
        put(scene.opacity_logits[i]);
        let s = scene.log_scales[i];
        put(s.x);
        put(s.y);
        put(s.z);
        for q in scene.rotations[i] {
            put(q);
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRUIT: &str =
        concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/real/fruit_drops_minimal.ply");

    /// A small deterministic generator for test data.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            self.0 >> 33
        }
        fn f32(&mut self) -> f32 {
            (self.next() as f32 / (1u64 << 31) as f32) * 4.0 - 2.0
        }
    }

    fn sample_scene(n: usize, degree: u32, normals: bool, seed: u64) -> GaussianScene {
        let mut r = Lcg(seed);
        let k = sh_coeffs_for_degree(degree);
        let v3 = |r: &mut Lcg| Vec3::new(r.f32(), r.f32(), r.f32());
        GaussianScene {
            positions: (0..n).map(|_| v3(&mut r)).collect(),
            normals: normals.then(|| (0..n).map(|_| v3(&mut r)).collect()),
            sh_degree: degree,
            sh: (0..n * k * 3).map(|_| r.f32()).collect(),
            opacity_logits: (0..n).map(|_| r.f32() * 3.0).collect(),
            log_scales: (0..n).map(|_| v3(&mut r) - 4.0).collect(),
            rotations: (0..n).map(|_| [r.f32(), r.f32(), r.f32(), r.f32()]).collect(),
        }
    }

    fn bits(s: &GaussianScene) -> Vec<u32> {
        let mut out = vec![s.sh_degree, s.len() as u32];
        let v3 = |v: &Vec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
        out.extend(s.positions.iter().flat_map(v3));
        if let Some(n) = &s.normals {
            out.push(1);
            out.extend(n.iter().flat_map(v3));
        }
        out.extend(s.sh.iter().map(|v| v.to_bits()));
        out.extend(s.opacity_logits.iter().map(|v| v.to_bits()));
        out.extend(s.log_scales.iter().flat_map(v3));
        out.extend(s.rotations.iter().flatten().map(|v| v.to_bits()));
        out
    }

    #[test]
    fn round_trip_is_bit_identical() {
        for degree in 0..=3 {
            for normals in [false, true] {
                let mut scene = sample_scene(37, degree, normals, 7 + degree as u64);
                // Special values survive too.
                scene.positions[3].x = f32::NAN;
                scene.sh[5] = -0.0;
                scene.opacity_logits[4] = f32::INFINITY;
                let bytes = write(&scene);
                let back = parse(&bytes).unwrap();
                assert_eq!(back.normals.is_some(), normals);
                assert_eq!(bits(&back), bits(&scene), "degree {degree}, normals {normals}");
                back.check_lengths().unwrap();
                // And a second write gives the same bytes.
                assert_eq!(write(&back), bytes);
            }
        }
    }

    #[test]
    fn empty_scene_round_trips() {
        let scene = GaussianScene { sh_degree: 2, ..Default::default() };
        let back = parse(&write(&scene)).unwrap();
        assert_eq!(back, scene);
    }

    #[test]
    fn rest_coefficients_are_converted_from_channel_major() {
        let mut scene = sample_scene(1, 1, false, 1);
        // sh[(k)*3 + c] = 10 k + c for an easy check.
        for kk in 0..4 {
            for c in 0..3 {
                scene.sh[kk * 3 + c] = (10 * kk + c) as f32;
            }
        }
        let bytes = write(&scene);
        let text = String::from_utf8_lossy(&bytes);
        let start = text.find("end_header\n").unwrap() + "end_header\n".len();
        let floats: Vec<f32> = bytes[start..]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        // x y z, dc r g b, then red rest 1..3, green rest, blue rest.
        assert_eq!(&floats[3..6], &[0.0, 1.0, 2.0]);
        assert_eq!(&floats[6..15], &[10.0, 20.0, 30.0, 11.0, 21.0, 31.0, 12.0, 22.0, 32.0]);
    }

    /// One property of a hand-built header with the bytes of its value.
    #[derive(Clone)]
    enum Val {
        F(&'static str, f32),
        D(&'static str, f64),
        U8(&'static str, u8),
        I32(&'static str, i32),
        I16(&'static str, i16),
    }

    fn hand_built(props: &[Val], count: usize, extra_header: &str) -> Vec<u8> {
        let mut h = String::from("ply\nformat binary_little_endian 1.0\ncomment hand built\n");
        h.push_str(&format!("element vertex {count}\n"));
        for p in props {
            let (ty, name) = match p {
                Val::F(n, _) => ("float", n),
                Val::D(n, _) => ("double", n),
                Val::U8(n, _) => ("uchar", n),
                Val::I32(n, _) => ("int", n),
                Val::I16(n, _) => ("int16", n),
            };
            h.push_str(&format!("property {ty} {name}\n"));
        }
        h.push_str(extra_header);
        h.push_str("end_header\n");
        let mut out = h.into_bytes();
        for i in 0..count {
            for p in props {
                let bump = i as f32;
                match p {
                    Val::F(_, v) => out.extend((v + bump).to_le_bytes()),
                    Val::D(_, v) => out.extend((v + bump as f64).to_le_bytes()),
                    Val::U8(_, v) => out.push(*v),
                    Val::I32(_, v) => out.extend(v.to_le_bytes()),
                    Val::I16(_, v) => out.extend(v.to_le_bytes()),
                }
            }
        }
        out
    }

    fn shuffled_props() -> Vec<Val> {
        use Val::*;
        vec![
            U8("red", 200),
            F("rot_2", 0.25),
            F("opacity", 1.5),
            D("confidence", 0.125),
            F("f_dc_2", 0.3),
            F("scale_1", -3.0),
            I32("segment", -77),
            F("z", 3.0),
            F("rot_0", 1.0),
            F("f_dc_0", 0.1),
            F("scale_0", -2.0),
            I16("tag", 12),
            F("y", 2.0),
            F("rot_3", 0.5),
            F("rot_1", 0.125),
            D("x", 1.0),
            F("f_dc_1", 0.2),
            F("scale_2", -4.0),
            U8("flags", 255),
        ]
    }

    #[test]
    fn shuffled_and_extra_properties_are_handled() {
        let bytes = hand_built(&shuffled_props(), 3, "element face 0\nproperty list uchar int i\n");
        let s = parse(&bytes).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s.sh_degree, 0);
        assert!(s.normals.is_none());
        for i in 0..3 {
            let b = i as f32;
            assert_eq!(s.positions[i], Vec3::new(1.0 + b, 2.0 + b, 3.0 + b));
            assert_eq!(&s.sh[i * 3..i * 3 + 3], &[0.1 + b, 0.2 + b, 0.3 + b]);
            assert_eq!(s.opacity_logits[i], 1.5 + b);
            assert_eq!(s.log_scales[i], Vec3::new(-2.0 + b, -3.0 + b, -4.0 + b));
            assert_eq!(s.rotations[i], [1.0 + b, 0.125 + b, 0.25 + b, 0.5 + b]);
        }
    }

    #[test]
    fn elements_before_vertex_are_skipped() {
        let body = hand_built(&shuffled_props(), 2, "");
        let split = body.windows(15).position(|w| w == b"element vertex ").unwrap();
        // Insert an element with a list property ahead of the vertices.
        let mut bytes = body[..split].to_vec();
        bytes.extend_from_slice(
            b"element camera 2\nproperty list uchar float k\nproperty short id\n",
        );
        let header_end =
            body.windows(11).position(|w| w == b"end_header\n").unwrap() + "end_header\n".len();
        bytes.extend_from_slice(&body[split..header_end]);
        // Camera 0: three floats; camera 1: no floats. Each with a short id.
        bytes.push(3);
        bytes.extend([1.0f32, 2.0, 3.0].iter().flat_map(|v| v.to_le_bytes()));
        bytes.extend(5i16.to_le_bytes());
        bytes.push(0);
        bytes.extend(6i16.to_le_bytes());
        bytes.extend_from_slice(&body[header_end..]);
        let s = parse(&bytes).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s.positions[1], Vec3::new(2.0, 3.0, 4.0));
        // Cut inside the camera element: a specific error.
        let camera_data = 1 + 12 + 2 + 1 + 2;
        let cut = header_end + (bytes.len() - body.len() - camera_data) + 6;
        assert!(matches!(parse(&bytes[..cut]), Err(PlyError::TruncatedElement { .. })));
    }

    #[test]
    fn fruit_file_reads() {
        let Ok(bytes) = std::fs::read(FRUIT) else {
            println!("skipping: {FRUIT} is absent (../shared/data is not checked out)");
            return;
        };
        let s = parse(&bytes).unwrap();
        s.check_lengths().unwrap();
        assert_eq!(s.len(), 4721);
        assert_eq!(s.sh_degree, 3);
        assert_eq!(s.sh.len(), 4721 * 48);
        // The file has normals, all zero.
        let normals = s.normals.as_ref().unwrap();
        assert!(normals.iter().all(|n| *n == Vec3::ZERO));
        let (lo, hi) = s
            .opacity_logits
            .iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        assert!((-5.7..-5.5).contains(&lo) && (5.7..5.9).contains(&hi), "{lo} {hi}");
        let (lo, hi) = s.log_scales.iter().fold((f32::MAX, f32::MIN), |(lo, hi), v| {
            (lo.min(v.min_element()), hi.max(v.max_element()))
        });
        assert!((-11.0..-10.8).contains(&lo) && (-1.5..-1.3).contains(&hi), "{lo} {hi}");
        let norms: Vec<f32> =
            s.rotations.iter().map(|q| q.iter().map(|v| v * v).sum::<f32>().sqrt()).collect();
        assert!(norms.iter().any(|&n| (n - 1.0).abs() > 0.3), "quaternions look normalised");
        assert!(norms.iter().all(|&n| n > 0.1));
        assert!(s.sh.iter().all(|v| v.is_finite()));
        // Higher SH coefficients are present and not all zero.
        assert!(s.sh.chunks_exact(48).any(|c| c[3..].iter().any(|&v| v != 0.0)));
        // Written back without the `transform` property, it reads the same.
        let again = parse(&write(&s)).unwrap();
        assert_eq!(bits(&again), bits(&s));
    }

    /// A file shaped like the fruit scene (degree 3, normals, trailing `transform`).
    fn fruit_like(n: usize) -> Vec<u8> {
        let scene = sample_scene(n, 3, true, 99);
        let plain = write(&scene);
        let text_end = plain.windows(11).position(|w| w == b"end_header\n").unwrap();
        let mut bytes = plain[..text_end].to_vec();
        bytes.extend_from_slice(b"property float transform\nend_header\n");
        let body = &plain[text_end + 11..];
        let stride = body.len() / n;
        for rec in body.chunks_exact(stride) {
            bytes.extend_from_slice(rec);
            bytes.extend(0f32.to_le_bytes());
        }
        bytes
    }

    #[test]
    fn fruit_like_file_reads_and_skips_transform() {
        let bytes = fruit_like(5);
        let s = parse(&bytes).unwrap();
        assert_eq!(bits(&s), bits(&sample_scene(5, 3, true, 99)));
    }

    #[test]
    fn bytes_past_the_counted_vertices_are_counted() {
        let bytes = fruit_like(5);
        assert_eq!(parse_counting_unread(&bytes).unwrap().1, 0);
        // The header says 3 of the 5 records: 2 records' bytes are left unread.
        let text = String::from_utf8_lossy(&bytes[..200]).into_owned();
        let counted = text.replacen("element vertex 5\n", "element vertex 3\n", 1);
        let cut = text.len();
        let mut fewer = counted.into_bytes();
        fewer.extend_from_slice(&bytes[cut..]);
        let header_len =
            bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + "end_header\n".len();
        let stride = (bytes.len() - header_len) / 5;
        let (scene, unread) = parse_counting_unread(&fewer).unwrap();
        assert_eq!((scene.len(), unread), (3, 2 * stride));
        // An element after the vertices accounts for its bytes.
        let mut with_face = fewer.clone();
        let at = with_face.windows(11).position(|w| w == b"end_header\n").unwrap();
        with_face.splice(at..at, b"element extra 2\nproperty float w\n".iter().copied());
        let (_, unread) = parse_counting_unread(&with_face).unwrap();
        assert_eq!(unread, 2 * stride - 8);
    }

    #[test]
    fn truncated_files_give_specific_errors() {
        let bytes = fruit_like(10);
        let header_len =
            bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + "end_header\n".len();
        let stride = (bytes.len() - header_len) / 10;
        assert!(matches!(parse(&bytes[..2]), Err(PlyError::HeaderUnterminated)));
        for cut in [5, 40, header_len / 2, header_len - 3] {
            assert_eq!(parse(&bytes[..cut]), Err(PlyError::HeaderUnterminated), "cut at {cut}");
        }
        for (cut, complete) in
            [(header_len, 0), (header_len + stride * 3 + 7, 3), (bytes.len() - 1, 9)]
        {
            match parse(&bytes[..cut]) {
                Err(PlyError::Truncated { complete: c, count: 10, expected, found }) => {
                    assert_eq!(c, complete);
                    assert_eq!(expected, stride * 10);
                    assert_eq!(found, cut - header_len);
                }
                other => panic!("cut at {cut}: {other:?}"),
            }
        }
        let msg = parse(&bytes[..header_len + stride * 3 + 7]).unwrap_err().to_string();
        assert!(msg.starts_with("file ends after 3 of 10 Gaussians"), "{msg}");
    }

    #[test]
    fn missing_opacity_is_named() {
        let props: Vec<Val> =
            shuffled_props().into_iter().filter(|p| !matches!(p, Val::F("opacity", _))).collect();
        let err = parse(&hand_built(&props, 1, "")).unwrap_err();
        assert!(matches!(&err, PlyError::MissingProperty { name, .. } if name == "opacity"));
        assert!(err.to_string().starts_with("missing property `opacity`; a 3DGS PLY needs"));
    }

    #[test]
    fn integer_position_is_a_type_error() {
        let mut props = shuffled_props();
        for p in &mut props {
            if let Val::D("x", _) = p {
                *p = Val::I32("x", 1);
            }
        }
        let err = parse(&hand_built(&props, 1, "")).unwrap_err();
        assert_eq!(err, PlyError::WrongType { property: "x".into(), found: "int".into() });
        assert_eq!(err.to_string(), "property `x` has type int, expected float");
    }

    #[test]
    fn other_formats_are_rejected() {
        for fmt in ["ascii 1.0", "binary_big_endian 1.0", "binary_little_endian 2.0"] {
            let text =
                format!("ply\nformat {fmt}\nelement vertex 0\nproperty float x\nend_header\n");
            assert_eq!(parse(text.as_bytes()), Err(PlyError::UnsupportedFormat(fmt.into())));
        }
        let no_format = b"ply\nelement vertex 0\nproperty float x\nend_header\n";
        assert_eq!(parse(no_format), Err(PlyError::MissingFormat));
    }

    #[test]
    fn bad_rest_count_is_rejected() {
        let mut props = shuffled_props();
        props.extend([Val::F("f_rest_0", 0.0), Val::F("f_rest_1", 0.0), Val::F("f_rest_2", 0.0)]);
        assert_eq!(parse(&hand_built(&props, 1, "")), Err(PlyError::BadRestCount(3)));
        // Nine rest properties but one misnumbered.
        let names = [
            "f_rest_0",
            "f_rest_1",
            "f_rest_2",
            "f_rest_3",
            "f_rest_4",
            "f_rest_5",
            "f_rest_6",
            "f_rest_7",
            "f_rest_10",
        ];
        let mut props = shuffled_props();
        props.extend(names.iter().map(|n| Val::F(n, 0.0)));
        let err = parse(&hand_built(&props, 1, "")).unwrap_err();
        assert!(matches!(&err, PlyError::MissingProperty { name, .. } if name == "f_rest_8"));
    }

    #[test]
    fn garbage_and_empty_inputs_are_rejected() {
        assert_eq!(parse(b""), Err(PlyError::Empty));
        assert_eq!(parse(b"\x00\x01garbage\xff"), Err(PlyError::NotPly));
        assert_eq!(parse(b"solid cube\nfacet normal"), Err(PlyError::NotPly));
        let mut big = b"ply\nformat binary_little_endian 1.0\n".to_vec();
        big.resize(MAX_HEADER_BYTES + 10, b'a');
        assert_eq!(parse(&big), Err(PlyError::HeaderTooLarge { max: MAX_HEADER_BYTES }));
        let bad_count = b"ply\nformat binary_little_endian 1.0\nelement vertex -3\nend_header\n";
        assert!(matches!(parse(bad_count), Err(PlyError::BadElementCount { .. })));
        let huge = b"ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
            property float x\nproperty float y\nproperty float z\nproperty float f_dc_0\n\
            property float f_dc_1\nproperty float f_dc_2\nproperty float opacity\n\
            property float scale_0\nproperty float scale_1\nproperty float scale_2\n\
            property float rot_0\nproperty float rot_1\nproperty float rot_2\nproperty float rot_3\n\
            end_header\n";
        assert!(matches!(parse(huge), Err(PlyError::CountTooLarge { .. })));
        let no_vertex = b"ply\nformat binary_little_endian 1.0\nelement face 0\nend_header\n";
        assert_eq!(parse(no_vertex), Err(PlyError::NoVertexElement));
        let list = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n\
            property list uchar float x\nend_header\n";
        assert_eq!(parse(list), Err(PlyError::ListProperty("x".into())));
        let packed =
            b"ply\nformat binary_little_endian 1.0\nelement chunk 0\nproperty float min_x\n\
            element vertex 0\nproperty uint packed_position\nend_header\n";
        assert!(matches!(parse(packed), Err(PlyError::CompressedPly(_))));
        let mut many = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n".to_vec();
        for i in 0..=MAX_PROPERTIES {
            many.extend(format!("property float p{i}\n").bytes());
        }
        many.extend(b"end_header\n");
        assert!(matches!(parse(&many), Err(PlyError::TooManyProperties { .. })));
        let twice = [shuffled_props(), vec![Val::F("opacity", 0.0)]].concat();
        assert_eq!(
            parse(&hand_built(&twice, 1, "")),
            Err(PlyError::DuplicateProperty("opacity".into()))
        );
        let unknown_twice = [shuffled_props(), vec![Val::U8("red", 1)]].concat();
        assert!(parse(&hand_built(&unknown_twice, 1, "")).is_ok());
    }

    #[test]
    fn point_clouds_in_ascii_and_binary() {
        let ascii =
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n\
1 2 3 255 0 51\n-1 0.5 0 0 255 255\n";
        let c = parse_points(ascii).unwrap();
        assert_eq!(c.positions, [Vec3::new(1.0, 2.0, 3.0), Vec3::new(-1.0, 0.5, 0.0)]);
        assert!((c.colors[0] - Vec3::new(1.0, 0.0, 0.2)).length() < 1e-6);
        assert_eq!(c.colors[1], Vec3::new(0.0, 1.0, 1.0));

        // Binary with doubles, normals and no colour: grey.
        let mut bin = b"ply\nformat binary_little_endian 1.0\ncomment x\nelement vertex 1\n\
property double x\nproperty double y\nproperty double z\nproperty float nx\nend_header\n"
            .to_vec();
        for v in [0.25f64, -4.0, 8.0] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        bin.extend_from_slice(&1.0f32.to_le_bytes());
        let c = parse_points(&bin).unwrap();
        assert_eq!((c.positions[0], c.colors[0]), (Vec3::new(0.25, -4.0, 8.0), Vec3::splat(0.5)));
        // Truncated, or no positions: clear errors.
        let err = parse_points(&bin[..bin.len() - 3]).unwrap_err();
        assert_eq!(err, PointCloudError::Truncated { found: 0, count: 1 });
        assert!(err.to_string().contains("ends before"), "{err}");
        let err = parse_points(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float q\nend_header\n1\n",
        )
        .unwrap_err();
        assert_eq!(err, PointCloudError::NoPositions);
        assert!(err.to_string().contains("x y z"), "{err}");
        let err = parse_points(b"hello").unwrap_err();
        assert_eq!(err, PointCloudError::Header(PlyError::NotPly));
        assert!(err.to_string().contains("not a PLY"), "{err}");
    }

    #[test]
    fn point_cloud_types_elements_and_errors() {
        // Integer positions, ushort colours, and an element before the vertices in both encodings.
        let header = |format: &str| {
            format!(
                "ply\nformat {format} 1.0\nelement camera 2\nproperty float k\n\
                 element vertex 2\nproperty int x\nproperty short y\nproperty uchar z\n\
                 property ushort red\nproperty ushort green\nproperty ushort blue\n\
                 element face 1\nproperty list uchar int vertex_indices\nend_header\n"
            )
        };
        let ascii = header("ascii") + "9\n8\n-3 4 5 65535 0 13107\n1 -2 255 0 65535 0\n3 0 1 2\n";
        let mut bin = header("binary_little_endian").into_bytes();
        bin.extend([9.0f32, 8.0].iter().flat_map(|v| v.to_le_bytes()));
        for (x, y, z, rgb) in
            [(-3i32, 4i16, 5u8, [65535u16, 0, 13107]), (1, -2, 255, [0, 65535, 0])]
        {
            bin.extend(x.to_le_bytes());
            bin.extend(y.to_le_bytes());
            bin.push(z);
            bin.extend(rgb.iter().flat_map(|c| c.to_le_bytes()));
        }
        for bytes in [ascii.as_bytes(), &bin] {
            let c = parse_points(bytes).unwrap();
            assert_eq!(c.positions, [Vec3::new(-3.0, 4.0, 5.0), Vec3::new(1.0, -2.0, 255.0)]);
            assert!((c.colors[0] - Vec3::new(1.0, 0.0, 0.2)).length() < 1e-6, "{:?}", c.colors);
            assert_eq!(c.colors[1], Vec3::new(0.0, 1.0, 0.0));
        }
        // Float colours are taken as they are, then clamped.
        let floats = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                      property float z\nproperty float red\nproperty float green\n\
                      property float blue\nend_header\n0 0 0 0.25 2 -1\n";
        assert_eq!(parse_points(floats.as_bytes()).unwrap().colors, [Vec3::new(0.25, 1.0, 0.0)]);

        let xyz = "property float x\nproperty float y\nproperty float z\n";
        let text = |format: &str, props: &str, body: &str| {
            format!("ply\nformat {format}\nelement vertex 2\n{props}end_header\n{body}")
        };
        let big_endian = text("binary_big_endian 1.0", xyz, "");
        assert_eq!(
            parse_points(big_endian.as_bytes()),
            Err(PointCloudError::UnsupportedFormat("binary_big_endian 1.0".into()))
        );
        let list = text("ascii 1.0", &format!("{xyz}property list uchar int i\n"), "");
        assert_eq!(parse_points(list.as_bytes()), Err(PointCloudError::ListProperty("i".into())));
        let words = text("ascii 1.0", xyz, "1 2 3\n1 two 3\n");
        assert_eq!(parse_points(words.as_bytes()), Err(PointCloudError::NotNumbers { index: 1 }));
        let short = text("ascii 1.0", xyz, "1 2 3\n1 2\n");
        let want = PointCloudError::ShortRow { index: 1, found: 2, expected: 3 };
        assert_eq!(parse_points(short.as_bytes()), Err(want));
        let one = text("ascii 1.0", xyz, "1 2 3\n\n");
        assert_eq!(
            parse_points(one.as_bytes()),
            Err(PointCloudError::Truncated { found: 1, count: 2 })
        );
        let no_vertex = "ply\nformat ascii 1.0\nelement face 0\nend_header\n";
        assert_eq!(
            parse_points(no_vertex.as_bytes()),
            Err(PointCloudError::Header(PlyError::NoVertexElement))
        );
    }

    #[test]
    fn a_3dgs_scene_reads_as_a_grey_point_cloud() {
        let scene = sample_scene(5, 1, false, 3);
        let c = parse_points(&write(&scene)).unwrap();
        assert_eq!(c.positions, scene.positions);
        assert_eq!(c.colors, vec![Vec3::splat(0.5); 5]);
    }

    #[test]
    fn random_mutations_never_panic() {
        let base = fruit_like(6);
        let header_len =
            base.windows(11).position(|w| w == b"end_header\n").unwrap() + "end_header\n".len();
        let mut r = Lcg(2024);
        let mut errors = 0;
        for case in 0..600 {
            let mut bytes = base.clone();
            let flips = 1 + r.next() as usize % 8;
            for _ in 0..flips {
                // Bias mutations towards the header, where parsing decisions are made.
                let limit = if case % 2 == 0 { header_len } else { bytes.len() };
                let at = r.next() as usize % limit;
                bytes[at] = match r.next() % 4 {
                    0 => r.next() as u8,
                    1 => b'\n',
                    2 => b' ',
                    _ => bytes[at] ^ (1 << (r.next() % 8)),
                };
            }
            if case % 3 == 0 {
                let keep = r.next() as usize % (bytes.len() + 1);
                bytes.truncate(keep);
            }
            if let Ok(c) = parse_points(&bytes) {
                assert_eq!(c.positions.len(), c.colors.len());
            }
            match parse(&bytes) {
                Ok(s) => s.check_lengths().unwrap(),
                Err(e) => {
                    assert!(!e.to_string().is_empty());
                    errors += 1;
                }
            }
        }
        println!("{errors} of 600 mutated files rejected");
        // Most mutations of the header or truncations must be caught.
        assert!(errors > 100, "{errors}");
    }
}
