//! Converting an official PhysGaussian scene config (the JSON its `utils/decode_param.py` reads)
//! and a trained model folder into a job spec.
//!
//! [`convert`] is pure: config text and a listing of the model folder in, a [`JobSpec`] and the
//! comments that explain it out; [`Imported::to_toml`] writes the spec as TOML with the comments
//! attached. Every key the official code reads is mapped, with the official defaults written out
//! where it has them, so the job does not depend on physsplat's own defaults for them. Keys
//! physsplat has no equivalent for are kept as comments. Positions stay in simulation space
//! (`frame = "sim"`), as in the official code.

use std::fmt;
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use self::KeyPart::{Index as I, Key as K};
use super::physics::{
    Axis, BoundaryKind, BoundarySpec, FillSection, MaterialModel, MaterialSpec, RotationSpec,
    SimulationSection, SpaceFrame, SurfaceKind, TimeStep,
};
use super::{
    CameraSection, CamerasJsonSpec, Frame, JobSection, JobSpec, OrbitConvention, OrbitSpec,
    OutputSection, RenderSection, SceneSection,
};
use crate::exit::{Exit, ExitClass};

/// What [`convert`] needs to know about the model folder.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelListing {
    /// The folder, as the job spec should name it (absolute, so the spec can live anywhere).
    pub root: PathBuf,
    /// Names of the `point_cloud/` entries that hold a `point_cloud.ply` (e.g. `iteration_30000`).
    pub point_cloud_entries: Vec<String>,
    /// The text of `cameras.json`, when the folder has one.
    pub cameras_json: Option<String>,
}

/// A converted config: the job spec and the comments that explain its keys.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    pub spec: JobSpec,
    pub comments: Vec<Comment>,
}

/// One step of the path from the top of the spec to a key or table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyPart {
    Key(&'static str),
    /// An entry of an array of tables (`[[boundary]]`).
    Index(usize),
}

/// Where a comment sits relative to what its path names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// On lines of its own above the key or table header (above everything for an empty path).
    Above,
    /// After the key's value, on the same line.
    After,
}

/// A comment for the TOML text of an [`Imported`] spec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Comment {
    pub path: Vec<KeyPart>,
    pub placement: Placement,
    pub text: String,
}

/// What a config key should hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Expected {
    Number,
    /// True/false, or 0/1 as the official configs write flags.
    Flag,
    Text,
    List,
    /// A list of this many numbers.
    Numbers(usize),
    Object,
}

impl fmt::Display for Expected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Expected::Number => f.write_str("a number"),
            Expected::Flag => f.write_str("true/false or 0/1"),
            Expected::Text => f.write_str("a string"),
            Expected::List => f.write_str("a list"),
            Expected::Numbers(n) => write!(f, "a list of {n} numbers"),
            Expected::Object => f.write_str("an object"),
        }
    }
}

/// What a config key holds, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Found {
    Null,
    Flag,
    Number,
    Text,
    /// A list of `len` entries; `numbers` when all of them are numbers.
    List {
        len: usize,
        numbers: bool,
    },
    Object,
}

impl Found {
    fn of(v: &Value) -> Self {
        match v {
            Value::Null => Found::Null,
            Value::Bool(_) => Found::Flag,
            Value::Number(_) => Found::Number,
            Value::String(_) => Found::Text,
            Value::Array(a) => {
                Found::List { len: a.len(), numbers: a.iter().all(Value::is_number) }
            }
            Value::Object(_) => Found::Object,
        }
    }
}

impl fmt::Display for Found {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Found::Null => f.write_str("null"),
            Found::Flag => f.write_str("true/false"),
            Found::Number => f.write_str("a number"),
            Found::Text => f.write_str("a string"),
            Found::List { len, numbers: true } => write!(f, "a list of {len} numbers"),
            Found::List { len, numbers: false } => {
                write!(f, "a list of {len} entries that are not all numbers")
            }
            Found::Object => f.write_str("an object"),
        }
    }
}

/// What is wrong with one of the config's `boundary_conditions`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BoundaryProblem {
    #[error("it is not an object; each boundary condition is an object with a `type`")]
    NotObject,
    #[error("it has no `type`; give one of {BOUNDARY_TYPES}")]
    NoType,
    #[error("unknown type `{0}`; the official code knows {BOUNDARY_TYPES}")]
    UnknownType(String),
    #[error("{kind} needs `{key}`; add it to the condition")]
    Missing { kind: String, key: &'static str },
    #[error(
        "release_particles_sequentially has a zero normal; give the axis to release along, \
         e.g. [1, 0, 0]"
    )]
    ZeroNormal,
}

const BOUNDARY_TYPES: &str = "bounding_box, cuboid, particle_impulse, \
    enforce_particle_translation, enforce_particle_velocity_rotation, surface_collider or \
    release_particles_sequentially";

/// What is wrong with the model's `cameras.json` for the config's camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CamerasProblem {
    #[error(
        "`default_camera_index` is {index} but {} does not exist; put the model's cameras.json \
         there, or set `default_camera_index` to -1 for an orbit",
        path.display()
    )]
    Missing { index: i64, path: PathBuf },
    #[error(
        "`default_camera_index` is {index} but the file has {count} cameras; give an index below \
         {count}"
    )]
    IndexTooLarge { index: i64, count: usize },
    #[error("it is not valid JSON ({0})")]
    NotJson(String),
    #[error("it should be a list of cameras, as 3DGS training writes it")]
    NotList,
    #[error("it has no cameras; the orbit takes its resolution and field of view from camera 0")]
    Empty,
    #[error("camera 0 has no numeric `{0}`")]
    NoField(&'static str),
    #[error("camera 0 has width {width}, height {height} and fy {fy}; all must be positive")]
    Intrinsics { width: f64, height: f64, fy: f64 },
}

/// Why a config cannot be converted: a problem of the config or the model folder, apart from the
/// last two variants, which would be a bug of the converter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImportError {
    #[error("the config is not valid JSON ({0}); fix the syntax at that place")]
    Json(String),
    #[error("the config must be a JSON object of keys, as PhysGaussian's config/*.json files are")]
    NotObject,
    #[error("`{key}` should be {expected}, but the config gives {found}")]
    WrongType { key: String, expected: Expected, found: Found },
    #[error("`{key}` should be a whole number, but the config gives {value}")]
    NotWhole { key: String, value: f64 },
    #[error("`{key}` is {value}; give a whole number from {min} to {max}")]
    OutOfRange { key: String, value: i64, min: i64, max: i64 },
    #[error(
        "`rotation_degree` has {degrees} entries but `rotation_axis` has {axes}; give one axis \
         per rotation"
    )]
    RotationCounts { degrees: usize, axes: usize },
    #[error("`rotation_axis[{index}]` must be 0, 1 or 2 (the x, y or z axis)")]
    RotationAxis { index: usize },
    #[error("`nu` is {0}, but Poisson's ratio must be in [0, 0.5)")]
    PoissonRatio(f64),
    #[error(
        "`additional_material_params[{index}]` has no `{key}`; each region needs point, size, E \
         and nu"
    )]
    RegionMissing { index: usize, key: &'static str },
    #[error(
        "an orbit (`default_camera_index` -1) needs `{0}`; add it, or give a camera of \
         cameras.json by its index"
    )]
    OrbitMissing(&'static str),
    #[error(
        "`g` is the scalar {0}; give gravity as a vector in simulation space, e.g. \
         \"g\": [0.0, 0.0, -9.8] (the official solver indexes g[0], g[1], g[2] and crashes on a scalar)"
    )]
    ScalarGravity(f64),
    #[error(
        "the config has no `g`; the official default is the scalar 9.8, which crashes the official \
         solver, so give gravity as a vector in simulation space, e.g. \"g\": [0.0, 0.0, -9.8]"
    )]
    MissingGravity,
    #[error(
        "unknown material `{0}`; give one of jelly, metal, sand, foam, snow, plasticine or fluid"
    )]
    Material(String),
    #[error("`boundary_conditions[{index}]`: {problem}")]
    Boundary { index: usize, problem: BoundaryProblem },
    #[error(
        "{} has no point_cloud/iteration_N/point_cloud.ply; give the folder a 3DGS training run \
         wrote",
        root.display()
    )]
    NoPointCloud { root: PathBuf },
    #[error("cameras.json: {0}")]
    Cameras(CamerasProblem),
    #[error("the converted job spec cannot be written as TOML: {0}")]
    Serialize(toml::ser::Error),
    #[error("the converted job spec does not read back as TOML: {0}")]
    Reparse(toml_edit::TomlError),
}

/// Bad input (exit 3): a config that cannot be converted will not convert on a retry either.
impl ExitClass for ImportError {
    fn exit(&self) -> Exit {
        Exit::BadInput
    }
}

/// The comments being collected.
#[derive(Default)]
struct Notes(Vec<Comment>);

impl Notes {
    fn above(&mut self, path: &[KeyPart], text: impl Into<String>) {
        self.push(path, Placement::Above, text.into());
    }
    fn after(&mut self, path: &[KeyPart], text: impl Into<String>) {
        self.push(path, Placement::After, text.into());
    }
    fn push(&mut self, path: &[KeyPart], placement: Placement, text: String) {
        self.0.push(Comment { path: path.to_vec(), placement, text });
    }
}

/// Typed reads from a JSON object, with errors that name the key as the config spells it.
struct Obj<'a> {
    map: &'a Map<String, Value>,
    /// Prefix for error messages (`particle_filling.`, `boundary_conditions[2].`).
    prefix: String,
}

impl<'a> Obj<'a> {
    fn top(map: &'a Map<String, Value>) -> Self {
        Self { map, prefix: String::new() }
    }
    fn name(&self, key: &str) -> String {
        format!("{}{key}", self.prefix)
    }
    fn get(&self, key: &str) -> Option<&'a Value> {
        self.map.get(key).filter(|v| !v.is_null())
    }
    fn wrong(&self, key: &str, expected: Expected, v: &Value) -> ImportError {
        ImportError::WrongType { key: self.name(key), expected, found: Found::of(v) }
    }
    fn num(&self, key: &str) -> Result<Option<f64>, ImportError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => v.as_f64().map(Some).ok_or_else(|| self.wrong(key, Expected::Number, v)),
        }
    }
    fn num_or(&self, key: &str, default: f64) -> Result<f64, ImportError> {
        Ok(self.num(key)?.unwrap_or(default))
    }
    fn int(&self, key: &str) -> Result<Option<i64>, ImportError> {
        match self.num(key)? {
            None => Ok(None),
            Some(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(Some(x as i64)),
            Some(value) => Err(ImportError::NotWhole { key: self.name(key), value }),
        }
    }
    /// A whole number in `min..=max`.
    fn int_in(&self, key: &str, min: i64, max: i64) -> Result<Option<i64>, ImportError> {
        match self.int(key)? {
            Some(value) if !(min..=max).contains(&value) => {
                Err(ImportError::OutOfRange { key: self.name(key), value, min, max })
            }
            v => Ok(v),
        }
    }
    fn u32(&self, key: &str) -> Result<Option<u32>, ImportError> {
        Ok(self.int_in(key, 0, u32::MAX.into())?.map(|v| v as u32))
    }
    fn u32_or(&self, key: &str, default: u32) -> Result<u32, ImportError> {
        Ok(self.u32(key)?.unwrap_or(default))
    }
    fn i32_or(&self, key: &str, default: i32) -> Result<i32, ImportError> {
        let v = self.int_in(key, i32::MIN.into(), i32::MAX.into())?;
        Ok(v.map_or(default, |v| v as i32))
    }
    /// A boolean, also given as 0/1 as the official configs do.
    fn flag(&self, key: &str) -> Result<Option<bool>, ImportError> {
        match self.get(key) {
            None => Ok(None),
            Some(Value::Bool(b)) => Ok(Some(*b)),
            Some(v) => {
                v.as_f64().map(|x| Some(x != 0.0)).ok_or_else(|| self.wrong(key, Expected::Flag, v))
            }
        }
    }
    fn string(&self, key: &str) -> Result<Option<&'a str>, ImportError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => v.as_str().map(Some).ok_or_else(|| self.wrong(key, Expected::Text, v)),
        }
    }
    fn nums(&self, key: &str, n: usize) -> Result<Option<Vec<f64>>, ImportError> {
        let Some(v) = self.get(key) else { return Ok(None) };
        let bad = || self.wrong(key, Expected::Numbers(n), v);
        let arr = v.as_array().filter(|a| a.len() == n).ok_or_else(bad)?;
        arr.iter().map(|x| x.as_f64().ok_or_else(bad)).collect::<Result<Vec<_>, _>>().map(Some)
    }
    /// `nums(key, 3)` as f32s.
    fn vec3(&self, key: &str) -> Result<Option<[f32; 3]>, ImportError> {
        Ok(self.nums(key, 3)?.map(|v| f32s(&v)))
    }
    fn list(&self, key: &str) -> Result<Option<&'a Vec<Value>>, ImportError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => v.as_array().map(Some).ok_or_else(|| self.wrong(key, Expected::List, v)),
        }
    }
}

/// The spec stores f32s; the config's f64s are rounded to them once, here.
fn f32s<const N: usize>(v: &[f64]) -> [f32; N] {
    std::array::from_fn(|i| v[i] as f32)
}

/// Every key `decode_param.py` reads at the top level.
const KNOWN_KEYS: &[&str] = &[
    "material",
    "grid_lim",
    "n_grid",
    "nu",
    "E",
    "yield_stress",
    "hardening",
    "xi",
    "friction_angle",
    "plastic_viscosity",
    "g",
    "density",
    "rpic_damping",
    "pic_damping",
    "softening",
    "opacity_threshold",
    "grid_v_damping_scale",
    "additional_material_params",
    "boundary_conditions",
    "substep_dt",
    "frame_dt",
    "frame_num",
    "rotation_degree",
    "rotation_axis",
    "sim_area",
    "scale",
    "particle_filling",
    "mpm_space_viewpoint_center",
    "mpm_space_vertical_upward_axis",
    "default_camera_index",
    "show_hint",
    "init_azimuthm",
    "init_azimuth",
    "init_elevation",
    "init_radius",
    "delta_a",
    "delta_e",
    "delta_r",
    "move_camera",
];

/// A job name from the config's file name: letters, digits, `-`, `_`, `.`.
fn job_name(source: &str) -> String {
    let file = Path::new(source).file_stem().map(|s| s.to_string_lossy().into_owned());
    let name: String = file
        .unwrap_or_default()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' })
        .collect();
    if name.is_empty() || name.starts_with('.') { format!("physgaussian{name}") } else { name }
}

/// The `point_cloud/iteration_N` with the largest N.
pub fn latest_iteration(model: &ModelListing) -> Result<String, ImportError> {
    model
        .point_cloud_entries
        .iter()
        .filter_map(|e| e.strip_prefix("iteration_")?.parse::<u64>().ok().map(|n| (n, e)))
        .max_by_key(|&(n, _)| n)
        .map(|(_, e)| e.clone())
        .ok_or_else(|| ImportError::NoPointCloud { root: model.root.clone() })
}

/// A path as the spec writes it: TOML text is UTF-8, so other bytes are replaced.
fn spec_path(p: &Path) -> PathBuf {
    PathBuf::from(p.to_string_lossy().into_owned())
}

/// Converts an official config (its text, its file name for the header) into a job spec.
pub fn convert(
    config_json: &str,
    source: &str,
    model: &ModelListing,
) -> Result<Imported, ImportError> {
    let value: Value =
        serde_json::from_str(config_json).map_err(|e| ImportError::Json(e.to_string()))?;
    let map = value.as_object().ok_or(ImportError::NotObject)?;
    let c = Obj::top(map);
    let mut notes = Notes::default();

    let mut header = format!(
        "Converted from the PhysGaussian config `{source}` by `physsplat import-physgaussian`.\n\
         Positions and sizes in [[boundary]], [[material.region]], [scene.fill] and the orbit\n\
         centre are in simulation space ([0, domain_size]³), as in the official code."
    );
    let unknown: Vec<&str> =
        map.keys().map(String::as_str).filter(|k| !KNOWN_KEYS.contains(k)).collect();
    if !unknown.is_empty() {
        header.push_str(&format!(
            "\nNot read by the official code either, so not converted: {}.",
            unknown.join(", ")
        ));
    }
    notes.above(&[], header);

    let job = JobSection { name: job_name(source), output_dir: PathBuf::from("out") };
    let scene = scene_section(&c, model, &mut notes)?;
    let (material, bounding_box) = material_section(&c, &mut notes)?;
    let simulation = simulation_section(&c, bounding_box, &mut notes)?;
    let boundary = boundaries(&c, &mut notes)?;
    let camera = camera_section(&c, model, &mut notes)?;

    let frame_dt = c.num_or("frame_dt", 1e-2)?;
    let output = OutputSection {
        frames: c.u32_or("frame_num", 100)?,
        fps: 1.0 / frame_dt,
        ..OutputSection::default()
    };
    notes.after(&[K("output"), K("fps")], "1 / frame_dt: real time");

    let spec = JobSpec {
        job,
        scene,
        camera,
        render: RenderSection::default(),
        output,
        material: Some(material),
        simulation: Some(simulation),
        boundary,
    };
    Ok(Imported { spec, comments: notes.0 })
}

fn scene_section(
    c: &Obj,
    model: &ModelListing,
    notes: &mut Notes,
) -> Result<SceneSection, ImportError> {
    let iteration = latest_iteration(model)?;
    let ply = model.root.join("point_cloud").join(&iteration).join("point_cloud.ply");
    notes.after(&[K("scene"), K("up_axis")], "PhysGaussian turns the scene by `rotations` only");
    let degrees = c.list("rotation_degree")?.cloned().unwrap_or_default();
    let axes = c.list("rotation_axis")?.cloned().unwrap_or_default();
    if degrees.len() != axes.len() {
        return Err(ImportError::RotationCounts { degrees: degrees.len(), axes: axes.len() });
    }
    let mut rotations = Vec::new();
    for (index, (deg, axis)) in degrees.iter().zip(&axes).enumerate() {
        let degrees = deg.as_f64().ok_or_else(|| ImportError::WrongType {
            key: format!("rotation_degree[{index}]"),
            expected: Expected::Number,
            found: Found::of(deg),
        })?;
        let axis = axis
            .as_f64()
            .filter(|a| [0.0, 1.0, 2.0].contains(a))
            .ok_or(ImportError::RotationAxis { index })?;
        rotations.push(RotationSpec { axis: axis as u32, degrees: degrees as f32 });
    }
    notes.after(&[K("scene"), K("scale")], "largest extent of the selection, centred at (1, 1, 1)");
    Ok(SceneSection {
        path: Some(spec_path(&ply)),
        opacity_threshold: c.num_or("opacity_threshold", 0.02)? as f32,
        up_axis: Axis::Z,
        rotations,
        sim_region: c.nums("sim_area", 6)?.map(|a| f32s(&a)),
        scale: Some(c.num_or("scale", 1.0)? as f32),
        fill: fill_section(c, notes)?,
        ..SceneSection::default()
    })
}

fn fill_section(c: &Obj, notes: &mut Notes) -> Result<FillSection, ImportError> {
    let Some(fill) = c.get("particle_filling") else {
        return Ok(FillSection { enabled: false, ..FillSection::default() });
    };
    let map =
        fill.as_object().ok_or_else(|| c.wrong("particle_filling", Expected::Object, fill))?;
    let f = Obj { map, prefix: "particle_filling.".into() };
    let n_grid = c.u32_or("n_grid", 50)?;
    let grid_lim = c.num_or("grid_lim", 2.0)? as f32;
    let path = |key| [K("scene"), K("fill"), K(key)];
    let note = "0 +x, 1 −x, 2 +y, 3 −y, 4 +z, 5 −z; anything else: none";
    notes.after(&path("search_exclude_direction"), note);
    notes.after(&path("ray_cast_direction"), note);
    let particles_per_cell = match f.u32("max_partciels_per_cell")? {
        Some(n) => n,
        None => f.u32_or("max_particles_per_cell", 1)?,
    };
    let boundary = match f.nums("boundary", 6)? {
        Some(b) => f32s(&b),
        // Without one the official grid spans the whole domain, with n_grid cells per axis.
        None => {
            notes.after(&path("boundary"), "the official default: the whole domain");
            [0.0, grid_lim, 0.0, grid_lim, 0.0, grid_lim]
        }
    };
    if f.flag("smooth")? == Some(true) {
        notes.above(
            &[K("scene"), K("fill")],
            "`smooth: true` in the source: physsplat has no constrained smoothing of the field.",
        );
    }
    Ok(FillSection {
        enabled: true,
        grid_resolution: f.u32_or("n_grid", n_grid.saturating_mul(4))?,
        density_threshold: f.num_or("density_threshold", 5.0)? as f32,
        search_threshold: f.num_or("search_threshold", 3.0)? as f32,
        search_exclude_direction: f.i32_or("search_exclude_direction", 5)?,
        ray_cast_direction: f.i32_or("ray_cast_direction", 4)?,
        max_particles: f.int_in("max_particles_num", 0, i64::MAX)?.unwrap_or(2_000_000) as u64,
        particles_per_cell,
        boundary: Some(boundary),
        visible: f.flag("visualize")?.unwrap_or(false),
    })
}

/// `[material]` and its regions, and whether the config has a `bounding_box`.
fn material_section(c: &Obj, notes: &mut Notes) -> Result<(MaterialSpec, bool), ImportError> {
    let name = c.string("material")?.unwrap_or("jelly");
    let model = match name {
        "jelly" => MaterialModel::Elastic,
        "metal" => MaterialModel::Metal,
        "sand" => MaterialModel::Sand,
        "foam" => MaterialModel::Foam,
        "snow" => MaterialModel::Snow,
        "plasticine" => MaterialModel::Plasticine,
        "fluid" => MaterialModel::Fluid,
        other => return Err(ImportError::Material(other.to_string())),
    };
    let nu = c.num_or("nu", 0.4)?;
    if !(0.0..=0.5).contains(&nu) {
        return Err(ImportError::PoissonRatio(nu));
    }
    let density = c.num_or("density", 200.0)?;
    let mut m = MaterialSpec {
        model: Some(model),
        youngs_modulus: Some(c.num_or("E", 1e5)? as f32),
        poisson_ratio: Some(nu as f32),
        density: Some(density as f32),
        ..MaterialSpec::default()
    };

    let yield_stress = c.num("yield_stress")?;
    let hardening = c.flag("hardening")?;
    let xi = c.num("xi")?;
    let friction = c.num("friction_angle")?;
    let viscosity = c.num("plastic_viscosity")?;
    let softening = c.num("softening")?;
    let mut unused: Vec<String> = Vec::new();
    let mut note_unused = |key: &str, v: Option<String>| {
        if let Some(v) = v {
            unused.push(format!("{key} = {v}"));
        }
    };
    let mut defaulted: Vec<(&'static str, &'static str)> = Vec::new();
    let default_note = "the official default";
    // A model parameter from the config, or the official default with a note saying so.
    let mut or_default = |key: &'static str, v: Option<f64>, default: f64, note: &'static str| {
        if v.is_none() {
            defaulted.push((key, note));
        }
        Some(v.unwrap_or(default) as f32)
    };
    if matches!(model, MaterialModel::Metal | MaterialModel::Foam | MaterialModel::Plasticine) {
        m.yield_stress = or_default("yield_stress", yield_stress, 0.0, default_note);
    } else {
        note_unused("yield_stress", yield_stress.map(|v| v.to_string()));
    }
    if model == MaterialModel::Metal && hardening == Some(true) {
        m.hardening = or_default("hardening", xi, 0.0, "hardening is on but xi is not set");
    } else {
        note_unused("hardening", hardening.map(|v| v.to_string()));
        note_unused("xi", xi.map(|v| v.to_string()));
    }
    if model == MaterialModel::Sand {
        m.friction_angle_deg = or_default("friction_angle_deg", friction, 25.0, default_note);
    } else {
        note_unused("friction_angle", friction.map(|v| v.to_string()));
    }
    if model == MaterialModel::Foam {
        m.viscosity = or_default("viscosity", viscosity, 0.0, default_note);
    } else {
        note_unused("plastic_viscosity", viscosity.map(|v| v.to_string()));
    }
    if model == MaterialModel::Plasticine {
        m.softening = or_default("softening", softening, 0.1, default_note);
    } else {
        note_unused("softening", softening.map(|v| v.to_string()));
    }
    for (key, note) in defaulted {
        notes.after(&[K("material"), K(key)], note);
    }
    if !unused.is_empty() {
        let text =
            format!("In the source but not read by `{}`: {}.", model.name(), unused.join(", "));
        notes.above(&[K("material")], text);
    }

    let regions = c.list("additional_material_params")?.into_iter().flatten();
    for (index, region) in regions.enumerate() {
        let map = region.as_object().ok_or_else(|| ImportError::WrongType {
            key: format!("additional_material_params[{index}]"),
            expected: Expected::Object,
            found: Found::of(region),
        })?;
        let r = Obj { map, prefix: format!("additional_material_params[{index}].") };
        let missing = |key| ImportError::RegionMissing { index, key };
        let center = r.vec3("point")?.ok_or_else(|| missing("point"))?;
        let half_size = r.vec3("size")?.ok_or_else(|| missing("size"))?;
        let e = r.num("E")?.ok_or_else(|| missing("E"))?;
        let nu = r.num("nu")?.ok_or_else(|| missing("nu"))?;
        notes.after(
            &[K("material"), K("region"), I(index), K("half_size")],
            "official `size`: half extents",
        );
        m.region.push(MaterialSpec {
            center: Some(center),
            half_size: Some(half_size),
            youngs_modulus: Some(e as f32),
            poisson_ratio: Some(nu as f32),
            density: Some(r.num_or("density", density)? as f32),
            frame: Some(SpaceFrame::Sim),
            ..MaterialSpec::default()
        });
    }

    let bcs = c.list("boundary_conditions")?.cloned().unwrap_or_default();
    let bounding_box =
        bcs.iter().any(|b| b.get("type").and_then(Value::as_str) == Some("bounding_box"));
    Ok((m, bounding_box))
}

fn simulation_section(
    c: &Obj,
    bounding_box: bool,
    notes: &mut Notes,
) -> Result<SimulationSection, ImportError> {
    let gravity = match c.get("g") {
        None => return Err(ImportError::MissingGravity),
        Some(Value::Number(n)) => {
            return Err(ImportError::ScalarGravity(n.as_f64().unwrap_or(0.0)));
        }
        Some(_) => c.vec3("g")?.ok_or(ImportError::MissingGravity)?,
    };
    let path = |key| [K("simulation"), K(key)];
    let damping = c.num_or("grid_v_damping_scale", 1.1)?;
    let grid_velocity_damping = if damping < 1.0 {
        damping as f32
    } else {
        notes.after(&path("grid_velocity_damping"), format!("source {damping}: off"));
        1.0
    };
    let rpic = c.num_or("rpic_damping", 0.0)?;
    let rpic_damping = if rpic < -0.001 {
        notes.after(&path("rpic_damping"), format!("source {rpic}: PIC"));
        -1.0
    } else {
        rpic as f32
    };
    if let Some(p) = c.num("pic_damping")? {
        notes.above(
            &path("walls"),
            format!("pic_damping = {p} in the source: the official solver ignores it."),
        );
    }
    Ok(SimulationSection {
        grid_resolution: c.u32_or("n_grid", 50)?,
        domain_size: c.num_or("grid_lim", 2.0)? as f32,
        substep_dt: TimeStep::Seconds(c.num_or("substep_dt", 1e-4)?),
        frame_dt: Some(c.num_or("frame_dt", 1e-2)?),
        gravity,
        grid_velocity_damping,
        rpic_damping,
        // The official domain has walls only with a `bounding_box` condition (3 nodes thick).
        walls: if bounding_box { 3 } else { 0 },
        ..SimulationSection::default()
    })
}

/// A `[[boundary]]` of `kind` in simulation space with nothing else set.
fn boundary_of(kind: BoundaryKind) -> BoundarySpec {
    BoundarySpec {
        kind,
        frame: SpaceFrame::Sim,
        start_time: 0.0,
        end_time: None,
        thickness: None,
        surface: None,
        friction: None,
        center: None,
        normal: None,
        half_size: None,
        radius: None,
        half_height: None,
        velocity: None,
        force: None,
        delta_v: None,
        substeps: None,
        angular_speed: None,
        translation_speed: None,
        start_position: None,
        end_position: None,
        layers: None,
        reset: None,
    }
}

fn boundaries(c: &Obj, notes: &mut Notes) -> Result<Vec<BoundarySpec>, ImportError> {
    let list = c.list("boundary_conditions")?.cloned().unwrap_or_default();
    let mut out = Vec::with_capacity(list.len());
    for (index, bc) in list.iter().enumerate() {
        let err = |problem| ImportError::Boundary { index, problem };
        let map = bc.as_object().ok_or_else(|| err(BoundaryProblem::NotObject))?;
        let b = Obj { map, prefix: format!("boundary_conditions[{index}].") };
        let kind = b.string("type")?.ok_or_else(|| err(BoundaryProblem::NoType))?;
        let missing = |key| err(BoundaryProblem::Missing { kind: kind.to_string(), key });
        let v3 = |key: &'static str| -> Result<[f32; 3], ImportError> {
            b.vec3(key)?.ok_or_else(|| missing(key))
        };
        let n = |key: &'static str| -> Result<f32, ImportError> {
            Ok(b.num(key)?.ok_or_else(|| missing(key))? as f32)
        };
        let note = |notes: &mut Notes, key: &'static str, text: &str| {
            notes.after(&[K("boundary"), I(index), K(key)], text);
        };
        let spec = match kind {
            "bounding_box" => {
                note(notes, "surface", "only motion into a wall is removed");
                BoundarySpec {
                    thickness: Some(3),
                    surface: Some(SurfaceKind::Separate),
                    ..boundary_of(BoundaryKind::Walls)
                }
            }
            "cuboid" => {
                note(notes, "half_size", "official `size`: half extents");
                let reset = b.flag("reset")? == Some(true);
                if reset {
                    note(notes, "reset", "zero the grid velocity for 15 substeps after end_time");
                }
                BoundarySpec {
                    center: Some(v3("point")?),
                    half_size: Some(v3("size")?),
                    velocity: Some(v3("velocity")?),
                    start_time: b.num_or("start_time", 0.0)? as f32,
                    end_time: Some(b.num_or("end_time", 1e3)? as f32),
                    reset: reset.then_some(true),
                    ..boundary_of(BoundaryKind::Cuboid)
                }
            }
            "particle_impulse" => {
                note(
                    notes,
                    "force",
                    "N per particle: Δv = force / m · dt (`delta_v` would give Δv in m/s)",
                );
                BoundarySpec {
                    center: Some(b.vec3("point")?.unwrap_or([1.0; 3])),
                    half_size: Some(b.vec3("size")?.unwrap_or([1.0; 3])),
                    force: Some(v3("force")?),
                    substeps: Some(b.u32_or("num_dt", 1)?),
                    start_time: b.num_or("start_time", 0.0)? as f32,
                    ..boundary_of(BoundaryKind::Impulse)
                }
            }
            "enforce_particle_translation" => BoundarySpec {
                center: Some(v3("point")?),
                half_size: Some(v3("size")?),
                velocity: Some(v3("velocity")?),
                start_time: n("start_time")?,
                end_time: Some(n("end_time")?),
                ..boundary_of(BoundaryKind::Translate)
            },
            "enforce_particle_velocity_rotation" => {
                let center = v3("point")?;
                let normal = v3("normal")?;
                let hr = b.nums("half_height_and_radius", 2)?;
                let hr = hr.ok_or_else(|| missing("half_height_and_radius"))?;
                note(
                    notes,
                    "angular_speed",
                    "rad/s, right-handed about normal: the official rotation_scale negated",
                );
                BoundarySpec {
                    center: Some(center),
                    normal: Some(normal),
                    half_height: Some(hr[0] as f32),
                    radius: Some(hr[1] as f32),
                    // The official field is v = rotation_scale · (−normal) × r: clockwise about
                    // the normal.
                    angular_speed: Some(-n("rotation_scale")?),
                    translation_speed: Some(n("translation_scale")?),
                    start_time: n("start_time")?,
                    end_time: Some(n("end_time")?),
                    ..boundary_of(BoundaryKind::Rotate)
                }
            }
            "surface_collider" => {
                let center = v3("point")?;
                let normal = v3("normal")?;
                let surface = b.string("surface")?.ok_or_else(|| missing("surface"))?;
                let friction = n("friction")?;
                let (surface, friction) = match surface {
                    "sticky" => (SurfaceKind::Sticky, None),
                    "slip" => (SurfaceKind::Slip, None),
                    "cut" => {
                        note(
                            notes,
                            "surface",
                            "official `cut` (a hard-coded z band) has no equivalent",
                        );
                        (SurfaceKind::Sticky, None)
                    }
                    _ => (SurfaceKind::Friction, Some(friction)),
                };
                BoundarySpec {
                    center: Some(center),
                    normal: Some(normal),
                    surface: Some(surface),
                    friction,
                    start_time: n("start_time")?,
                    end_time: Some(n("end_time")?),
                    ..boundary_of(BoundaryKind::Surface)
                }
            }
            "release_particles_sequentially" => {
                let normal = v3("normal")?;
                // The official code reads only the axis of the normal's (last) non-zero component
                // and releases layers from start_position towards end_position along it.
                let axis = (0..3)
                    .rev()
                    .find(|&a| normal[a] != 0.0)
                    .ok_or_else(|| err(BoundaryProblem::ZeroNormal))?;
                let (start, end) = (n("start_position")?, n("end_position")?);
                let sign = if end < start { -1.0 } else { 1.0 };
                let mut unit = [0.0; 3];
                unit[axis] = sign;
                if sign < 0.0 {
                    notes.above(
                        &[K("boundary"), I(index), K("normal")],
                        "Axis flipped so that end_position lies beyond start_position.",
                    );
                }
                let layers = b.u32("num_layers")?.ok_or_else(|| missing("num_layers"))?;
                if layers != 50 {
                    note(notes, "layers", "the official code always uses 50");
                }
                BoundarySpec {
                    normal: Some(unit),
                    start_position: Some(sign * start),
                    end_position: Some(sign * end),
                    layers: Some(layers),
                    start_time: n("start_time")?,
                    end_time: Some(n("end_time")?),
                    ..boundary_of(BoundaryKind::Release)
                }
            }
            other => return Err(err(BoundaryProblem::UnknownType(other.to_string()))),
        };
        out.push(spec);
    }
    Ok(out)
}

fn camera_section(
    c: &Obj,
    model: &ModelListing,
    notes: &mut Notes,
) -> Result<CameraSection, ImportError> {
    let index = c.int("default_camera_index")?.unwrap_or(0);
    let cameras_path = model.root.join("cameras.json");
    if index >= 0 {
        let Some(text) = &model.cameras_json else {
            return Err(ImportError::Cameras(CamerasProblem::Missing {
                index,
                path: cameras_path,
            }));
        };
        let count = parse_cameras(text)?.len();
        if index as u64 >= count as u64 {
            return Err(ImportError::Cameras(CamerasProblem::IndexTooLarge { index, count }));
        }
        return Ok(CameraSection {
            cameras_json: Some(CamerasJsonSpec {
                path: spec_path(&cameras_path),
                index: index as usize,
            }),
            ..CameraSection::default()
        });
    }

    // An orbit: the official code takes resolution and intrinsics from the file's first camera.
    let mut camera = CameraSection::default();
    match &model.cameras_json {
        Some(text) => {
            let (w, h, fy) = first_camera_intrinsics(text)?;
            camera.width = Some(w);
            camera.height = Some(h);
            camera.fov_y_deg = (2.0 * (h as f64 / (2.0 * fy)).atan()).to_degrees() as f32;
            notes.after(&[K("camera"), K("fov_y_deg")], "from cameras.json camera 0");
        }
        // Above the orbit, since `[camera]` itself is left without keys.
        None => notes.above(
            &[K("camera"), K("orbit")],
            "No cameras.json: resolution and field of view take physsplat's defaults.",
        ),
    }
    let need = |key: &'static str| c.num(key)?.ok_or(ImportError::OrbitMissing(key));
    let azimuth = match c.num("init_azimuthm")? {
        Some(a) => a,
        None => need("init_azimuth").map_err(|_| ImportError::OrbitMissing("init_azimuthm"))?,
    };
    let elevation = need("init_elevation")?;
    let radius = need("init_radius")?;
    let moving = c.flag("move_camera")?.unwrap_or(false);
    let delta = |key| if moving { need(key) } else { Ok(0.0) };
    let (da, de, dr) = (delta("delta_a")?, delta("delta_e")?, delta("delta_r")?);
    let path = |key| [K("camera"), K("orbit"), K(key)];
    notes.after(&path("up"), "in simulation space, like the centre");
    notes.after(&path("radius"), "world units, as the official code uses it");
    camera.orbit = Some(OrbitSpec {
        center: c.vec3("mpm_space_viewpoint_center")?.unwrap_or([1.0; 3]),
        center_frame: Frame::Sim,
        up: c.vec3("mpm_space_vertical_upward_axis")?.unwrap_or([0.0, 0.0, 1.0]),
        radius: Some(radius as f32),
        azimuth_deg: azimuth as f32,
        elevation_deg: elevation as f32,
        delta_azimuth_deg: Some(da as f32),
        delta_elevation_deg: de as f32,
        delta_radius: dr as f32,
        convention: OrbitConvention::Physgaussian,
    });
    Ok(camera)
}

fn parse_cameras(text: &str) -> Result<Vec<Value>, ImportError> {
    let problem = ImportError::Cameras;
    let v: Value =
        serde_json::from_str(text).map_err(|e| problem(CamerasProblem::NotJson(e.to_string())))?;
    match v {
        Value::Array(a) => Ok(a),
        _ => Err(problem(CamerasProblem::NotList)),
    }
}

/// Width, height and fy of the first camera.
fn first_camera_intrinsics(text: &str) -> Result<(u32, u32, f64), ImportError> {
    let problem = ImportError::Cameras;
    let cams = parse_cameras(text)?;
    let cam = cams.first().ok_or(problem(CamerasProblem::Empty))?;
    let get = |k| cam.get(k).and_then(Value::as_f64).ok_or(problem(CamerasProblem::NoField(k)));
    let (w, h, fy) = (get("width")?, get("height")?, get("fy")?);
    if !(w >= 1.0 && h >= 1.0 && fy > 0.0 && w <= u32::MAX as f64 && h <= u32::MAX as f64) {
        return Err(problem(CamerasProblem::Intrinsics { width: w, height: h, fy }));
    }
    Ok((w as u32, h as u32, fy))
}

impl Imported {
    /// Replaces a `substep_dt` that exceeds physsplat's CFL bound, `bound` (what setting the
    /// converted job up against its scene found), by `"auto"`, with a comment saying why. The
    /// official solver runs whatever step its config names, with no stability check; physsplat
    /// refuses a step above c·dx / (max speed + wave speed) with c = `simulation.cfl` (0.4), so an
    /// official config would not run as it is. The automatic step is the largest within the bound
    /// that divides the frame time; it also makes room for the speed an impulse adds, which an
    /// explicit step would not. Returns the step the config asked for, or `None` (and changes
    /// nothing) when it asked for none.
    pub fn use_automatic_step(&mut self, bound: &crate::physics::clock::CflBound) -> Option<f64> {
        let sim = self.spec.simulation.as_mut()?;
        let TimeStep::Seconds(requested) = sim.substep_dt else { return None };
        sim.substep_dt = TimeStep::Auto;
        let max_dt = bound.max_dt();
        // The Courant number the official step runs at: its step over the bound, times c.
        let courant = requested / max_dt * bound.cfl as f64;
        let text = format!(
            "The config's substep_dt = {requested:e} s exceeds the CFL bound {max_dt:.3e} s \
             (= {} · dx {} / (max speed {} + wave speed {:.1}) m/s) for this config and model: \
             the official solver would run at a\nCourant number of {courant:.2} unchecked. \
             \"auto\" takes the largest step within the bound that divides frame_dt; to run at \
             a\nhigher Courant number, raise `cfl` (at most 1) rather than the step.",
            bound.cfl, bound.dx, bound.max_speed, bound.wave_speed
        );
        self.comments.push(Comment {
            path: vec![K("simulation"), K("substep_dt")],
            placement: Placement::Above,
            text,
        });
        Some(requested)
    }

    /// The spec as TOML text with the comments in place.
    pub fn to_toml(&self) -> Result<String, ImportError> {
        let text = toml::to_string(&self.spec).map_err(ImportError::Serialize)?;
        let mut doc: toml_edit::DocumentMut = text.parse().map_err(ImportError::Reparse)?;
        self.leave_out_unmapped(&mut doc)?;
        // One line for the rotations, as the config writes them, rather than a table for each.
        if let Some(scene) = doc.get_mut("scene").and_then(toml_edit::Item::as_table_mut)
            && let Some(rotations) = scene.get_mut("rotations")
        {
            rotations.make_value();
            if let Some(mut key) = scene.key_mut("rotations") {
                // Its header's decor would leave no space before the `=`.
                key.leaf_decor_mut().clear();
            }
        }
        for comment in &self.comments {
            let placed = attach(&mut doc, comment);
            // Every path the converter writes names a key it set; a test holds it to that.
            debug_assert!(placed, "no place for the comment {comment:?}");
            if !placed {
                // Keep the note even so, at the top of the file.
                let root = doc.as_table_mut().decor_mut();
                let prefix = root.prefix().and_then(|p| p.as_str()).unwrap_or("").to_string();
                root.set_prefix(prefix + &comment_lines(&comment.text));
            }
        }
        Ok(doc.to_string())
    }

    /// Removes the keys of [`UNMAPPED`] that hold physsplat's default, so the text shows what the
    /// config decides; the spec it reads back as is the same.
    fn leave_out_unmapped(&self, doc: &mut toml_edit::DocumentMut) -> Result<(), ImportError> {
        let defaults = JobSpec {
            job: self.spec.job.clone(),
            scene: SceneSection::default(),
            camera: CameraSection::default(),
            render: RenderSection::default(),
            output: OutputSection::default(),
            material: None,
            simulation: Some(SimulationSection::default()),
            boundary: Vec::new(),
        };
        let value = |spec: &JobSpec| toml::Value::try_from(spec).map_err(ImportError::Serialize);
        let (ours, theirs) = (value(&self.spec)?, value(&defaults)?);
        let at = |v: &'_ toml::Value, path: &[String]| -> Option<toml::Value> {
            path.iter().try_fold(v, |v, key| v.get(key)).cloned()
        };
        let mut paths: Vec<Vec<String>> =
            UNMAPPED.iter().map(|p| p.iter().map(|k| k.to_string()).collect()).collect();
        // Without filling, its parameters say nothing.
        let fill_path = ["scene".to_string(), "fill".to_string()];
        if !self.spec.scene.fill.enabled
            && let Some(toml::Value::Table(fill)) = at(&ours, &fill_path)
        {
            let keys = fill.keys().filter(|k| *k != "enabled");
            paths.extend(keys.map(|k| [fill_path.to_vec(), vec![k.clone()]].concat()));
        }
        for path in &paths {
            let (Some(ours), Some(theirs)) = (at(&ours, path), at(&theirs, path)) else {
                continue;
            };
            let Some((key, parents)) = path.split_last() else { continue };
            let parent = parents.iter().try_fold(doc.as_item_mut(), |t, k| t.get_mut(k.as_str()));
            if ours == theirs
                && let Some(table) = parent.and_then(toml_edit::Item::as_table_mut)
            {
                table.remove(key);
                // A table left with only subtables needs no header of its own.
                if !table.iter().any(|(_, item)| item.is_value()) {
                    table.set_implicit(true);
                }
            }
        }
        Ok(())
    }
}

/// Keys the official config has no counterpart for. [`convert`] leaves them at physsplat's
/// defaults, or (`camera.fov_y_deg` with a camera from cameras.json) unused.
const UNMAPPED: &[&[&str]] = &[
    &["scene", "builtin"],
    &["scene", "count"],
    &["scene", "sh_degree"],
    &["scene", "seed"],
    &["scene", "invalid_gaussians"],
    &["scene", "margin"],
    &["camera", "fov_y_deg"],
    &["render"],
    &["output", "video"],
    &["output", "keep_frames"],
    &["output", "keep_segments"],
    &["output", "crf"],
    &["simulation", "kinematics"],
    &["simulation", "cfl"],
    &["simulation", "checkpoint_every"],
    &["simulation", "keep_checkpoints"],
];

/// `text` as TOML comment lines.
fn comment_lines(text: &str) -> String {
    text.lines().map(|l| format!("# {l}\n")).collect()
}

fn decor_prefix(decor: &toml_edit::Decor) -> String {
    decor.prefix().and_then(|p| p.as_str()).unwrap_or("").to_string()
}

/// Puts `comment` where its path says; false when the path names nothing in `doc`.
fn attach(doc: &mut toml_edit::DocumentMut, comment: &Comment) -> bool {
    use toml_edit::Item;
    let lines = comment_lines(&comment.text);
    let Some((last, parents)) = comment.path.split_last() else {
        // Above everything: after any blank line the first table header brings.
        let root = doc.as_table_mut().decor_mut();
        let prefix = decor_prefix(root);
        root.set_prefix(prefix + &lines + "\n");
        return true;
    };
    // Walk to the table that holds the last part.
    let mut table = doc.as_table_mut();
    let mut parts = parents.iter().peekable();
    while let Some(part) = parts.next() {
        let KeyPart::Key(key) = part else { return false };
        let next = match table.get_mut(key) {
            Some(Item::Table(t)) => t,
            Some(Item::ArrayOfTables(a)) => {
                let Some(KeyPart::Index(i)) = parts.next() else { return false };
                match a.get_mut(*i) {
                    Some(t) => t,
                    None => return false,
                }
            }
            _ => return false,
        };
        table = next;
    }
    let KeyPart::Key(key) = *last else { return false };
    match (comment.placement, table.get_mut(key)) {
        (Placement::Above, Some(Item::Table(t))) => {
            let prefix = decor_prefix(t.decor());
            t.decor_mut().set_prefix(prefix + &lines);
        }
        (Placement::Above, Some(Item::Value(_))) => {
            // The comment goes before the key, so on the key's decor, not the value's.
            let Some(mut k) = table.key_mut(key) else { return false };
            let decor = k.leaf_decor_mut();
            let prefix = decor_prefix(decor);
            decor.set_prefix(prefix + &lines);
        }
        (Placement::After, Some(Item::Value(v))) => {
            v.decor_mut().set_suffix(format!("  # {}", comment.text));
        }
        _ => return false,
    }
    true
}

#[cfg(test)]
mod tests;
