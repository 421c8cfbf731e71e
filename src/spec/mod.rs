//! The job spec: the TOML a user writes, as validated types.
//!
//! Every default lives in one place, the `Default` impl of its section (serde and the JSON Schema both
//! read them from there). [`load::parse`] turns untrusted text into a [`JobSpec`] once, with errors that
//! name the file, line and column; nothing downstream re-validates user input.
//!
//! The physics sections (`[material]`, `[simulation]`, `[[boundary]]`) will sit beside these.

pub mod errors;
pub mod hash;
pub mod load;
pub mod overrides;
pub mod physgaussian;
pub mod physics;
pub mod relocate;
pub mod resolve;
pub mod resolved;
pub mod validate;

use std::path::PathBuf;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub use crate::scene::procedural::Builtin;
pub use errors::{SpecError, SpecErrors};
pub use load::{load_file, load_file_with, parse, parse_with};
pub use overrides::{Override, Overrides, Sweep};
pub use physics::{BoundarySpec, FillSection, MaterialSpec, RotationSpec, SimulationSection};

/// A whole job: what to load, how to look at it, and what to write.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// The job's name and output folder (required).
    pub job: JobSection,
    /// The scene file or built-in scene, and how it is prepared for simulation.
    #[serde(default)]
    pub scene: SceneSection,
    /// Image size, field of view and the camera path (default: an orbit around the scene).
    #[serde(default)]
    pub camera: CameraSection,
    /// How Gaussians are splatted: background, SH degree, near plane, backend.
    #[serde(default)]
    pub render: RenderSection,
    /// Frame count, frame rate, video encoding.
    #[serde(default)]
    pub output: OutputSection,
    /// The simulated material; without it the scene is rendered as it is (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<MaterialSpec>,
    /// The solver's grid, clock and backend (its defaults apply when `[material]` is given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulation: Option<SimulationSection>,
    /// Boundary conditions, applied in order (default: only the `simulation.walls`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub boundary: Vec<BoundarySpec>,
}

/// `[job]`: the job's name and where its outputs go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JobSection {
    /// Name of the job; its outputs go to `<output_dir>/<name>/`. Letters, digits, `-`, `_`, `.`
    /// (required).
    pub name: String,
    /// Folder that receives `<name>/`, relative to the spec file (default `out`; `--out`
    /// overrides it).
    #[serde(default = "default_output_dir")]
    pub output_dir: PathBuf,
}

fn default_output_dir() -> PathBuf {
    PathBuf::from("out")
}

/// What to do with Gaussians that have NaN/Inf values, a zero quaternion, or a value too large
/// to render (a position coordinate beyond 1e18, a log scale above 44).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum InvalidGaussians {
    /// Drop them, with a warning that gives the count.
    #[default]
    Drop,
    /// Refuse the scene (exit 3), naming the first bad Gaussian.
    Error,
}

/// `[scene]`: a trained scene file or a built-in procedural scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSection {
    /// A 3DGS `.ply` or antimatter15 `.splat` file, relative to the spec file (default: none,
    /// the built-in scene).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// A built-in procedural scene, used when `path` is not given: `ball`, `cube`, `torus` or
    /// `lattice` (default `ball`).
    pub builtin: Builtin,
    /// Number of Gaussians of the built-in scene, 1..=50000000 (default 20000).
    pub count: usize,
    /// SH degree of the built-in scene, 0..=3 (default 1).
    pub sh_degree: u32,
    /// Seed of the built-in scene (default 0).
    pub seed: u64,
    /// What to do with Gaussians that have NaN/Inf values, a zero quaternion, or a value too
    /// large to render (a coordinate beyond 1e18, a log scale above 44): `drop` (default, with a
    /// count) or `error`.
    pub invalid_gaussians: InvalidGaussians,
    /// Simulation only: Gaussians no more opaque than this are dropped before simulating (and
    /// not rendered), in [0, 0.999] (default 0.02).
    pub opacity_threshold: f32,
    /// The scene's up axis, `x`, `y`, `z`, `-x`, `-y` or `-z` (default `z`); the simulation turns
    /// it to +z (gravity's default is −z).
    pub up_axis: physics::Axis,
    /// Further rotations applied in order after `up_axis` (PhysGaussian's
    /// `rotation_degree`/`rotation_axis`; default none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rotations: Vec<RotationSpec>,
    /// The simulated region [xmin, xmax, ymin, ymax, zmin, zmax] in rotated world space (after
    /// `up_axis` and `rotations`), world units; Gaussians outside stay static and are still
    /// rendered (default: everything is simulated).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sim_region: Option<[f32; 6]>,
    /// PhysGaussian's normalisation: the selection's largest extent becomes `scale` and it is centred
    /// in the domain; > 0, simulation metres (default: none). Without it the selection is
    /// fitted into the domain leaving `margin` on each side.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
    /// Fraction of the domain left free on each side when fitting, 0 ≤ margin < 0.5 (default 0.2).
    pub margin: f32,
    /// Simulation only: where the selection's bounding-box centre is placed in simulation space,
    /// m, inside the domain (default: the domain's centre). Works with `scale` and with the
    /// `margin` fit (which then only sets the size). The whole object must then lie inside the
    /// grid's usable region; setting up refuses a place past it and says where the centre fits.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub center: Option<[f32; 3]>,
    /// Simulation only: the velocity the simulated particles start with, m/s in simulation
    /// space, finite (default [0, 0, 0]); a `[[material.region]]` with a `velocity` or
    /// `angular_velocity` of its own gives its particles that motion instead.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f32; 3]>,
    /// Simulation only: the spin the selection starts with about its bounding-box centre, rad/s
    /// in simulation space, as an axis scaled by the rate (right-handed), finite (default [0, 0,
    /// 0]). A particle at r from the centre starts with `velocity` + ω × r.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub angular_velocity: Option<[f32; 3]>,
    /// Internal filling of solid objects (paper Sec. 3.7; default off).
    pub fill: FillSection,
}

impl Default for SceneSection {
    fn default() -> Self {
        Self {
            path: None,
            builtin: Builtin::Ball,
            count: 20_000,
            sh_degree: 1,
            seed: 0,
            invalid_gaussians: InvalidGaussians::Drop,
            opacity_threshold: 0.02,
            up_axis: physics::Axis::Z,
            rotations: Vec::new(),
            sim_region: None,
            scale: None,
            margin: 0.2,
            center: None,
            velocity: None,
            angular_velocity: None,
            fill: FillSection::default(),
        }
    }
}

/// `[camera]`: resolution, intrinsics and one camera path.
///
/// Exactly one of `orbit`, `keyframes`, `cameras_json`, `transforms_json`, `nerfstudio` may be given;
/// with none, the camera orbits the scene with the `[camera.orbit]` defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// Image width in pixels, 1..=16384 (default 640, or the camera file's width).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Image height in pixels, 1..=16384 (default 480, or the camera file's height).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Vertical field of view, degrees, 1..=170 (default 45), for orbits and keyframes without
    /// their own.
    pub fov_y_deg: f32,
    /// A camera circling a centre (the default path, with the `[camera.orbit]` defaults).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orbit: Option<OrbitSpec>,
    /// Camera poses at times, interpolated smoothly (default: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keyframes: Option<Vec<KeyframeSpec>>,
    /// A fixed camera from a 3DGS `cameras.json` (default: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cameras_json: Option<CamerasJsonSpec>,
    /// A fixed camera from a NeRF `transforms.json` frame (default: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transforms_json: Option<TransformsJsonSpec>,
    /// A nerfstudio `camera_path.json`, resampled to the job's frames (default: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nerfstudio: Option<NerfstudioSpec>,
}

/// Default image size for orbits and keyframes.
pub const DEFAULT_IMAGE_SIZE: (u32, u32) = (640, 480);

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            width: None,
            height: None,
            fov_y_deg: 45.0,
            orbit: None,
            keyframes: None,
            cameras_json: None,
            transforms_json: None,
            nerfstudio: None,
        }
    }
}

/// How a position in the spec is to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// World coordinates of the scene.
    World,
    /// Simulation space (the grid domain), as PhysGaussian's `mpm_space_viewpoint_center`; the
    /// orbit's `up` is then a simulation-space direction too.
    Sim,
    /// Fractions of the scene's bounding box: [0, 0, 0] is its minimum corner, [1, 1, 1] its maximum.
    #[default]
    Bounds,
}

/// `[camera.orbit]`: a camera circling a centre (PhysGaussian's `init_azimuthm`, `init_elevation`,
/// `init_radius`, `delta_a`, `delta_e`, `delta_r` are accepted as aliases).
///
/// With up = +z the camera sits at centre + r (cos e cos a, cos e sin a, sin e) and looks at the centre.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct OrbitSpec {
    /// Point the camera looks at, read according to `center_frame` (default [0.5, 0.5, 0.5]: the
    /// middle of the scene's bounds).
    pub center: [f32; 3],
    /// How `center` is read: `bounds` (fractions of the scene's bounding box, default), `world`,
    /// or `sim` (simulation space).
    pub center_frame: Frame,
    /// World up direction, also the orbit's axis; non-zero (default [0, 0, 1]).
    pub up: [f32; 3],
    /// Distance from the centre, world units, > 0 (default: the scene's bounds fill about 80% of
    /// the view).
    #[serde(alias = "init_radius", skip_serializing_if = "Option::is_none")]
    pub radius: Option<f32>,
    /// Azimuth of frame 0, degrees (default 0).
    #[serde(alias = "init_azimuthm", alias = "init_azimuth")]
    pub azimuth_deg: f32,
    /// Elevation of frame 0, degrees, in (−90, 90) (default 20).
    #[serde(alias = "init_elevation")]
    pub elevation_deg: f32,
    /// Azimuth change per frame, degrees (default: one full turn over the video).
    #[serde(alias = "delta_a", skip_serializing_if = "Option::is_none")]
    pub delta_azimuth_deg: Option<f32>,
    /// Elevation change per frame, degrees (default 0); the elevation must stay in (−90, 90).
    #[serde(alias = "delta_e")]
    pub delta_elevation_deg: f32,
    /// Radius change per frame, world units (default 0); the radius must stay positive.
    #[serde(alias = "delta_r")]
    pub delta_radius: f32,
    /// How azimuth 0 and its direction are fixed: `axis` (above) or `physgaussian` (the official
    /// code's frame: with up = +z, azimuth 0 looks from (1, 1, 0)/√2 and azimuth turns
    /// clockwise). Default `axis`.
    pub convention: OrbitConvention,
}

/// Which horizontal frame an orbit's azimuth is measured in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OrbitConvention {
    /// With up = +z, azimuth 0 is +x and 90° is +y; other axes by cyclic permutation.
    #[default]
    Axis,
    /// PhysGaussian's `generate_local_coord` frame, for configs converted from the official code.
    Physgaussian,
}

impl Default for OrbitSpec {
    fn default() -> Self {
        Self {
            center: [0.5, 0.5, 0.5],
            center_frame: Frame::Bounds,
            up: [0.0, 0.0, 1.0],
            radius: None,
            azimuth_deg: 0.0,
            elevation_deg: 20.0,
            delta_azimuth_deg: None,
            delta_elevation_deg: 0.0,
            delta_radius: 0.0,
            convention: OrbitConvention::Axis,
        }
    }
}

/// `[[camera.keyframes]]`: a camera pose at a time; frames in between are interpolated smoothly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct KeyframeSpec {
    /// Time in seconds of video (frame k is at k / fps), ≥ 0, strictly increasing (required).
    pub time: f32,
    /// Camera centre, world coordinates (required).
    pub position: [f32; 3],
    /// Point looked at, world coordinates, not the camera centre (required).
    pub look_at: [f32; 3],
    /// Up direction in the image, not along the view direction (default [0, 0, 1]).
    #[serde(default = "default_up")]
    pub up: [f32; 3],
    /// Vertical field of view, degrees, 1..=170 (default: `camera.fov_y_deg`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fov_y_deg: Option<f32>,
}

fn default_up() -> [f32; 3] {
    [0.0, 0.0, 1.0]
}

/// `[camera.cameras_json]`: a fixed camera from a 3DGS training output's `cameras.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CamerasJsonSpec {
    /// Path to `cameras.json`, relative to the spec file (required).
    pub path: PathBuf,
    /// Index into the file's array of cameras (default 0).
    #[serde(default)]
    pub index: usize,
}

/// `[camera.transforms_json]`: a fixed camera from a NeRF `transforms.json` frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TransformsJsonSpec {
    /// Path to `transforms_*.json`, relative to the spec file (required).
    pub path: PathBuf,
    /// Index into the file's `frames` (default 0).
    #[serde(default)]
    pub frame: usize,
}

/// `[camera.nerfstudio]`: a nerfstudio `camera_path.json`, resampled to the job's frame count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NerfstudioSpec {
    /// Path to `camera_path.json`, relative to the spec file (required).
    pub path: PathBuf,
}

/// Where a stage computes. Not part of the spec hash: a job's identity is its physics and
/// images, not the device that made them (`--backend` overrides the spec's choice).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// A hardware GPU when there is one, the CPU otherwise (said in the log and the manifest).
    #[default]
    Auto,
    /// The CPU solver and rasteriser (multi-threaded, deterministic for any thread count).
    Cpu,
    /// The GPU, or exit 76 when there is none. Software adapters (lavapipe) only when named with
    /// `PHYSSPLAT_ADAPTER`.
    Gpu,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        }
    }
}

/// `[render]`: how Gaussians are splatted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RenderSection {
    /// Where frames are rendered: `auto` (default: a hardware GPU when there is one), `gpu` or
    /// `cpu`.
    pub backend: Backend,
    /// Background colour, RGB, each in [0, 1] (default black).
    pub background: [f32; 3],
    /// Highest SH degree evaluated, 0..=3 (default: the scene's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sh_degree: Option<u32>,
    /// Gaussians nearer than this view-space depth are culled, world units, > 0 (default 0.2,
    /// as 3DGS).
    pub near_plane: f32,
    /// Compensate opacities for the 3DGS dilation (gsplat's `antialiased` mode): for scenes
    /// trained that way (`physsplat train --antialiased`); default false, as 3DGS. Left out of
    /// the resolved spec when false, so specs without it keep their hashes.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub antialiased: bool,
    /// Variance in pixels² added to every projected Gaussian, 0..=16 (default 0.3, as 3DGS):
    /// the one the scene was trained with (`physsplat train --dilation`). Left out of the
    /// resolved spec at its default, so specs without it keep their hashes.
    #[serde(skip_serializing_if = "is_default_dilation")]
    pub dilation: f32,
    /// A checkered ground drawn on the simulation's floor (default: none; an empty
    /// `[render.ground]` table draws the default board).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ground: Option<GroundSpec>,
}

fn is_default_dilation(d: &f32) -> bool {
    *d == crate::render::DILATION
}

impl Default for RenderSection {
    fn default() -> Self {
        Self {
            backend: Backend::default(),
            background: [0.0, 0.0, 0.0],
            sh_degree: None,
            near_plane: 0.2,
            antialiased: false,
            dilation: crate::render::DILATION,
            ground: None,
        }
    }
}

/// `[render.ground]`: a checkerboard of static Gaussians lying on the simulation's floor, so a
/// falling object lands on something visible. It is drawn, never simulated: the floor the
/// particles meet is the grid's walls (or the `[[boundary]]`s), and this only shows where it is.
///
/// Its keys are in simulation space (the grid domain `[0, domain_size]³`, z up), like the
/// positions of `[[boundary]]`; a job without `[material]` places it in the domain its scene would
/// be fitted into by `[scene]`. An empty `[render.ground]` table draws the default ground.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GroundSpec {
    /// The two tile colours, RGB in [0, 1] as `background`; the tile whose corner is the
    /// middle of `extent` (on its +x, +y side) takes the first.
    pub colors: [[f32; 3]; 2],
    /// Side of a square tile in simulation units (default: `domain_size` / 8). Tiles are laid
    /// out from the middle of `extent`, so the board is symmetric about it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tile_size: Option<f32>,
    /// The part of the floor covered, `[xmin, xmax, ymin, ymax]` in simulation units (default:
    /// the whole floor of the domain, `[0, domain_size, 0, domain_size]`). It may reach beyond
    /// the domain to give a wider view a horizon.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub extent: Option<[f32; 4]>,
    /// Height (simulation z) of the ground's plane (default: the top of the floor wall, where
    /// resting particles sit: (wall thickness − 1) × domain_size / grid_resolution, or 0 without
    /// walls).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<f32>,
    /// Gaussians along each side of a tile (1..=32); more give sharper tile edges.
    pub splats_per_tile: u32,
}

impl Default for GroundSpec {
    fn default() -> Self {
        Self {
            colors: [[0.78, 0.78, 0.76], [0.42, 0.43, 0.45]],
            tile_size: None,
            extent: None,
            height: None,
            splats_per_tile: 8,
        }
    }
}

/// `[output]`: frames, video and their timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct OutputSection {
    /// Number of frames to render, 1..=1000000 (default 60).
    pub frames: u32,
    /// Frames per second of the video, in (0, 1000] (default 30); also the simulated time per
    /// frame unless `simulation.frame_dt` is set.
    pub fps: f64,
    /// Encode `video.mp4` (H.264, yuv420p; default true).
    pub video: bool,
    /// Keep the PNG frames in `frames/` after encoding (default false).
    pub keep_frames: bool,
    /// Keep the simulation in `sim/` (segments, checkpoints, Gaussian map) after the video is
    /// encoded and verified (default true). With false they are removed to save space, and
    /// rendering the job again needs the simulate stage again.
    pub keep_segments: bool,
    /// x264 constant rate factor, 0..=51: 0 is lossless, 51 the worst (default 18, visually
    /// lossless).
    pub crf: u32,
    /// How `sim/` segments store each frame's Gaussians: "f32" (default, exact) or "f16"
    /// (positions in f32, covariances as an f16 Cholesky factor with an f32 scale, rotations in
    /// f16: 36 bytes a Gaussian instead of 52, before compression; the frames differ from the
    /// f32 ones by rounding, see docs/checkpoint-format.md). Written in the resolved spec only
    /// when not "f32", so jobs made before the key existed keep their identity.
    #[serde(skip_serializing_if = "SegmentPrecision::is_f32")]
    pub segment_precision: SegmentPrecision,
}

/// `output.segment_precision`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SegmentPrecision {
    #[default]
    F32,
    F16,
}

impl SegmentPrecision {
    pub fn is_f32(&self) -> bool {
        *self == SegmentPrecision::F32
    }
}

impl Default for OutputSection {
    fn default() -> Self {
        Self {
            frames: 60,
            fps: 30.0,
            video: true,
            keep_frames: false,
            keep_segments: true,
            crf: 18,
            segment_precision: SegmentPrecision::F32,
        }
    }
}

impl JobSpec {
    /// The single camera path the spec selects, by its key name, or `None` for the default orbit.
    pub fn camera_path_keys(&self) -> Vec<&'static str> {
        let c = &self.camera;
        let mut keys = Vec::new();
        if c.orbit.is_some() {
            keys.push("orbit");
        }
        if c.keyframes.is_some() {
            keys.push("keyframes");
        }
        if c.cameras_json.is_some() {
            keys.push("cameras_json");
        }
        if c.transforms_json.is_some() {
            keys.push("transforms_json");
        }
        if c.nerfstudio.is_some() {
            keys.push("nerfstudio");
        }
        keys
    }
}

/// Other spellings serde accepts for a key (its `alias` attributes), so errors found after
/// deserialisation can point at the key as the user wrote it. A test keeps this in step.
pub const KEY_ALIASES: &[(&str, &[&str])] = &[
    ("radius", &["init_radius"]),
    ("azimuth_deg", &["init_azimuthm", "init_azimuth"]),
    ("elevation_deg", &["init_elevation"]),
    ("delta_azimuth_deg", &["delta_a"]),
    ("delta_elevation_deg", &["delta_e"]),
    ("delta_radius", &["delta_r"]),
    ("youngs_modulus", &["E"]),
    ("poisson_ratio", &["nu"]),
    ("hardening", &["xi"]),
    ("friction_angle_deg", &["friction_angle"]),
    ("viscosity", &["plastic_viscosity"]),
    ("half_size", &["size"]),
    ("grid_resolution", &["n_grid"]),
    ("domain_size", &["grid_lim"]),
    ("gravity", &["g"]),
    ("center", &["point"]),
    ("substeps", &["num_dt"]),
    ("particles_per_cell", &["max_partciels_per_cell", "max_particles_per_cell"]),
    ("visible", &["visualize"]),
];

/// The aliases of a key name (empty when it has none).
pub fn aliases_of(key: &str) -> &'static [&'static str] {
    KEY_ALIASES.iter().find(|(k, _)| *k == key).map_or(&[], |(_, a)| a)
}

/// A resolved spec as TOML text that parses back to the same spec. `builtin` is left out beside a
/// `path`: the struct always holds a built-in scene (its default, unused with a file), but a spec
/// that writes both is refused.
pub fn resolved_toml(spec: &JobSpec) -> Result<String, toml::ser::Error> {
    let text = toml::to_string(spec)?;
    if spec.scene.path.is_none() {
        return Ok(text);
    }
    let Ok(mut doc) = text.parse::<toml_edit::DocumentMut>() else { return Ok(text) };
    if let Some(scene) = doc.get_mut("scene").and_then(toml_edit::Item::as_table_mut) {
        scene.remove("builtin");
    }
    Ok(doc.to_string())
}

/// The JSON Schema of the job spec, for editors.
pub fn json_schema() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(JobSpec)).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_lists_sections_and_refuses_unknown_keys() {
        let schema = json_schema();
        let props = schema["properties"].as_object().expect("properties");
        for key in ["job", "scene", "camera", "render", "output"] {
            assert!(props.contains_key(key), "schema lacks `{key}`");
        }
        assert_eq!(schema["additionalProperties"], serde_json::Value::Bool(false));
        assert_eq!(schema["required"], serde_json::json!(["job"]));
        let text = schema.to_string();
        assert!(text.contains("\"frames\"") && text.contains("\"fov_y_deg\""), "{text}");
    }

    /// Every key a user can write has a description, and one that is neither required nor given
    /// a default in the schema says its default in words.
    #[test]
    fn every_schema_key_is_described_with_its_default() {
        let schema = json_schema();
        let mut sections = vec![("JobSpec".to_string(), &schema)];
        if let Some(defs) = schema["$defs"].as_object() {
            sections.extend(defs.iter().map(|(k, v)| (k.clone(), v)));
        }
        let mut problems = Vec::new();
        for (section, def) in sections {
            let Some(props) = def["properties"].as_object() else { continue };
            let required: Vec<&str> = def["required"]
                .as_array()
                .map(|r| r.iter().filter_map(|v| v.as_str()).collect())
                .unwrap_or_default();
            for (key, p) in props {
                let text = p["description"].as_str().unwrap_or("");
                if text.trim().is_empty() {
                    problems.push(format!("{section}.{key}: no description"));
                } else if !required.contains(&key.as_str())
                    && p.get("default").is_none()
                    && !text.contains("default")
                    && !text.contains("required")
                {
                    problems.push(format!("{section}.{key}: no default stated"));
                }
            }
        }
        assert!(problems.is_empty(), "{}", problems.join("\n"));
    }

    #[test]
    fn schema_describes_the_ground() {
        let schema = json_schema();
        let text = schema.to_string();
        let ground = &schema["$defs"]["GroundSpec"];
        let keys = ground["properties"].as_object().expect("GroundSpec properties");
        for key in ["colors", "tile_size", "extent", "height", "splats_per_tile"] {
            let description = keys[key]["description"].as_str().unwrap_or_default();
            assert!(!description.is_empty(), "`render.ground.{key}` has no description: {text}");
        }
        assert_eq!(ground["additionalProperties"], serde_json::Value::Bool(false));
    }

    #[test]
    fn every_listed_alias_is_accepted_by_serde() {
        // Each alias must deserialise (deny_unknown_fields would refuse a stale entry).
        let text = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[camera.orbit]\ninit_radius = 2.0\ninit_azimuthm = 1.0\n\
                    init_elevation = 1.0\ndelta_a = 1.0\ndelta_e = 0.0\ndelta_r = 0.0\n\
                    [scene.fill]\nn_grid = 32\nmax_partciels_per_cell = 1\nvisualize = true\n\
                    [material]\nmodel = \"metal\"\nE = 1e5\nnu = 0.3\nxi = 0.1\n\
                    [[material.region]]\npoint = [1, 1, 1]\nsize = [0.1, 0.1, 0.1]\nmodel = \"sand\"\nfriction_angle = 30.0\n\
                    [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.1\nmodel = \"foam\"\nplastic_viscosity = 1.0\n\
                    [simulation]\nn_grid = 32\ngrid_lim = 2.0\ng = [0, 0, -9.8]\n\
                    [[boundary]]\nkind = \"impulse\"\npoint = [1, 1, 1]\nsize = [0.1, 0.1, 0.1]\nforce = [0, 0, 1]\nnum_dt = 3\n";
        let spec = parse(text, "aliases.toml").unwrap();
        assert_eq!(spec.simulation.unwrap().grid_resolution, 32);
        let used = [
            "init_radius",
            "init_azimuthm",
            "init_elevation",
            "delta_a",
            "delta_e",
            "delta_r",
            "E",
            "nu",
            "xi",
            "friction_angle",
            "plastic_viscosity",
            "size",
            "n_grid",
            "grid_lim",
            "g",
            "point",
            "num_dt",
            "max_partciels_per_cell",
            "visualize",
        ];
        for (_, aliases) in KEY_ALIASES {
            for a in *aliases {
                assert!(
                    used.contains(a) || *a == "init_azimuth" || *a == "max_particles_per_cell",
                    "alias `{a}` untested"
                );
            }
        }
    }

    #[test]
    fn resolved_spec_round_trips_through_toml() {
        let spec = parse(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"torus\"\n[camera.orbit]\nradius = 2.0\n",
            "job.toml",
        )
        .unwrap();
        let text = resolved_toml(&spec).unwrap();
        assert_eq!(parse(&text, "resolved.toml").unwrap(), spec);
        // With a scene file the resolved text has no `builtin`, which would conflict with it.
        let spec = parse("[job]\nname = \"a\"\n[scene]\npath = \"s.ply\"\n", "job.toml").unwrap();
        let text = resolved_toml(&spec).unwrap();
        assert!(!text.contains("builtin"), "{text}");
        let again = parse(&text, "resolved.toml").unwrap();
        assert_eq!(again, spec);
        assert_eq!(hash::content_hash(&again), hash::content_hash(&spec));
    }
}
