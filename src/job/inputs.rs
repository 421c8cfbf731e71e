//! A job's inputs: the validated spec and its resolved physics, the scene (repaired as the spec
//! says), the camera files, and the hashes that identify them. This is where input files are read.

use std::path::{Path, PathBuf};

use glam::Vec3;
use sha2::{Digest, Sha256};

use super::error::JobError;
use super::setup;
use crate::render::Camera;
use crate::render::camera_files;
use crate::render::camera_path::{
    CameraPath, Keyframe, KeyframePath, Orbit, OrbitBasis, SampledPath,
};
use crate::scene::prepare::{self, SimTransform};
use crate::scene::repair::{self, RepairReport};
use crate::scene::{Aabb, GaussianScene, load, procedural};
use crate::spec::resolved::Physics;
use crate::spec::{self, DEFAULT_IMAGE_SIZE, Frame, InvalidGaussians, JobSpec, OrbitConvention};

/// A spec with its input files loaded.
pub struct JobInputs {
    pub spec: JobSpec,
    /// The spec's physics without optional values; `None` when the job only renders.
    pub physics: Option<Physics>,
    /// Folder of the spec file; relative paths in the spec are relative to it.
    pub base_dir: PathBuf,
    pub scene: GaussianScene,
    /// Where the scene came from, for logs and the manifest.
    pub scene_source: String,
    pub repair: RepairReport,
    /// The camera path of a camera file or keyframes; `None` for an orbit, which is made on
    /// demand because an orbit in simulation space needs the simulation's transform.
    file_path: Option<CameraPath>,
    /// Hash of the resolved spec alone.
    pub spec_hash: String,
    /// Hash of the resolved spec and the content of every input file.
    pub inputs_hash: String,
}

/// Reads and validates a spec file.
pub fn load_spec(path: &Path) -> Result<JobSpec, JobError> {
    Ok(spec::load_file(path)?)
}

/// Reads and validates a spec file with command-line overrides (`--set`, `--preview`).
pub fn load_spec_with(path: &Path, overrides: &spec::Overrides) -> Result<JobSpec, JobError> {
    Ok(spec::load_file_with(path, overrides)?)
}

impl JobInputs {
    /// Reads the spec at `spec_path` and the scene and camera files it names.
    pub fn load(spec_path: &Path) -> Result<Self, JobError> {
        Self::from_spec(spec_path, load_spec(spec_path)?)
    }

    /// Loads the scene and camera files a validated spec names; `spec_path` is where it came
    /// from (relative paths are relative to its folder).
    pub fn from_spec(spec_path: &Path, spec: JobSpec) -> Result<Self, JobError> {
        let base_dir = spec_path.parent().map(Path::to_path_buf).unwrap_or_default();
        let spec_hash = spec::hash::content_hash(&spec);
        let mut inputs = Sha256::new();
        inputs.update(spec_hash.as_bytes());

        let (mut scene, scene_source) = match &spec.scene.path {
            Some(rel) => {
                let path = base_dir.join(rel);
                let bytes = read_input(&path, "scene")?;
                inputs.update(Sha256::digest(&bytes));
                let scene = load::parse_scene(&path, &bytes)?;
                (scene, path.display().to_string())
            }
            None => {
                let s = &spec.scene;
                let scene = procedural::generate(s.builtin, s.count, s.sh_degree, s.seed);
                let source = format!(
                    "built-in `{}` ({} Gaussians, seed {})",
                    s.builtin.name(),
                    s.count,
                    s.seed
                );
                (scene, source)
            }
        };
        let repair = match spec.scene.invalid_gaussians {
            InvalidGaussians::Drop => repair::drop_invalid(&mut scene),
            InvalidGaussians::Error => {
                if let Some(problem) = repair::find_invalid(&scene) {
                    return Err(JobError::InvalidGaussian { scene: scene_source, problem });
                }
                repair::drop_invalid(&mut scene)
            }
        };
        if scene.is_empty() {
            return Err(JobError::EmptyScene { scene: scene_source });
        }
        let file_path = camera_file_path(&spec, &base_dir, &mut inputs)?;
        let inputs_hash = spec::hash::hex(&inputs.finalize());
        Ok(Self {
            physics: spec::resolve::physics(&spec),
            spec,
            base_dir,
            scene,
            scene_source,
            repair,
            file_path,
            spec_hash,
            inputs_hash,
        })
    }

    /// Whether the job has a simulate stage.
    pub fn simulated(&self) -> bool {
        self.physics.is_some()
    }

    /// The size of the frames.
    pub fn image_size(&self) -> (u32, u32) {
        match &self.file_path {
            Some(path) => {
                let c = path.camera_at(0, self.spec.output.frames, self.spec.output.fps as f32);
                (c.width, c.height)
            }
            None => orbit_size(&self.spec),
        }
    }

    /// The camera path. An orbit centred in simulation space (`center_frame = "sim"`) needs the
    /// simulation's transform: pass the one the simulate stage recorded, or `None` to prepare
    /// the scene for it (a job without simulation).
    pub fn camera_path(&self, sim: Option<&SimTransform>) -> Result<CameraPath, JobError> {
        if let Some(path) = &self.file_path {
            return Ok(path.clone());
        }
        let bounds = self.scene.bounds().expect("a loaded job's scene is not empty");
        let spec = &self.spec;
        let c = &spec.camera;
        let o = c.orbit.clone().unwrap_or_default();
        let mut up = Vec3::from(o.up).normalize();
        let center = match o.center_frame {
            Frame::World => Vec3::from(o.center),
            Frame::Bounds => bounds.min + Vec3::from(o.center) * bounds.size(),
            Frame::Sim => {
                // PhysGaussian's orbit: centre and up in simulation space, radius in world units.
                let transform = match sim {
                    Some(t) => *t,
                    None => self.sim_transform().map_err(|source| JobError::SimOrbit { source })?,
                };
                up = transform.direction_to_world(up).normalize();
                transform.point_to_world(Vec3::from(o.center))
            }
        };
        let (width, height) = orbit_size(spec);
        let frames = spec.output.frames.max(1);
        Ok(CameraPath::Orbit(Orbit {
            center,
            up,
            radius: o.radius.unwrap_or_else(|| fitting_radius(bounds, c.fov_y_deg, width, height)),
            azimuth_deg: o.azimuth_deg,
            elevation_deg: o.elevation_deg,
            delta_azimuth_deg: o.delta_azimuth_deg.unwrap_or(360.0 / frames as f32),
            delta_elevation_deg: o.delta_elevation_deg,
            delta_radius: o.delta_radius,
            fov_y_deg: c.fov_y_deg,
            width,
            height,
            basis: match o.convention {
                OrbitConvention::Axis => OrbitBasis::Axis,
                OrbitConvention::Physgaussian => OrbitBasis::PhysGaussian,
            },
        }))
    }

    /// The world ↔ simulation transform `[scene]` gives, from preparing the scene alone (no
    /// filling, no simulation set-up): what places simulation-space things (a `sim` orbit, the
    /// ground) in a job without simulation, which has no recorded transform.
    pub fn sim_transform(&self) -> Result<SimTransform, prepare::PrepareError> {
        let domain = self
            .physics
            .as_ref()
            .map_or(crate::spec::SimulationSection::default().domain_size, |p| {
                p.simulation.domain_size
            });
        let prepared =
            prepare::prepare(&self.scene, &setup::preparation(&self.spec.scene, domain))?;
        Ok(prepared.transform)
    }
}

fn read_input(path: &Path, what: &'static str) -> Result<Vec<u8>, JobError> {
    std::fs::read(path).map_err(|source| JobError::ReadInput { what, path: path.into(), source })
}

fn read_text_input(
    path: &Path,
    what: &'static str,
    inputs: &mut Sha256,
) -> Result<String, JobError> {
    let bytes = read_input(path, what)?;
    inputs.update(Sha256::digest(&bytes));
    String::from_utf8(bytes).map_err(|_| JobError::NotUtf8 { what, path: path.into() })
}

/// A distance from which a box of these bounds fills about 80% of the narrower field of view.
pub fn fitting_radius(bounds: Aabb, fov_y_deg: f32, width: u32, height: u32) -> f32 {
    let half_fov_y = fov_y_deg.to_radians() / 2.0;
    let half_fov_x = (half_fov_y.tan() * width as f32 / height as f32).atan();
    let half_fov = half_fov_y.min(half_fov_x);
    // Half the largest side approximates the radius of the object the box holds.
    let r = (0.5 * bounds.size().max_element()).max(1e-6);
    r / (0.8 * half_fov.sin())
}

/// The image size of an orbit or keyframes: `camera.width`/`height` or the default.
fn orbit_size(spec: &JobSpec) -> (u32, u32) {
    let (w, h) = DEFAULT_IMAGE_SIZE;
    (spec.camera.width.unwrap_or(w), spec.camera.height.unwrap_or(h))
}

/// The camera path of a camera file or of keyframes, reading (and hashing) the file; `None` for
/// an orbit.
fn camera_file_path(
    spec: &JobSpec,
    base: &Path,
    inputs: &mut Sha256,
) -> Result<Option<CameraPath>, JobError> {
    let c = &spec.camera;
    let resize = |cam: Camera| -> Camera {
        let (w, h) = (c.width.unwrap_or(cam.width), c.height.unwrap_or(cam.height));
        if (w, h) == (cam.width, cam.height) { cam } else { cam.resized(w, h) }
    };
    let file_error = |path: &Path, e: camera_files::CameraFileError| JobError::CameraFile {
        path: path.into(),
        source: e.into(),
    };
    if let Some(cj) = &c.cameras_json {
        let path = base.join(&cj.path);
        let text = read_text_input(&path, "cameras.json", inputs)?;
        let cams = camera_files::parse_3dgs_cameras(&text).map_err(|e| file_error(&path, e))?;
        let cam = camera_files::select_camera(&cams, cj.index).map_err(|e| file_error(&path, e))?;
        return Ok(Some(CameraPath::Fixed(resize(cam))));
    }
    if let Some(tj) = &c.transforms_json {
        let path = base.join(&tj.path);
        let text = read_text_input(&path, "transforms.json", inputs)?;
        let fallback = c.width.zip(c.height);
        let frames = camera_files::parse_nerf_transforms(&text, fallback)
            .map_err(|e| file_error(&path, e))?;
        let cams: Vec<Camera> = frames.into_iter().map(|f| f.camera).collect();
        let cam = camera_files::select_camera(&cams, tj.frame).map_err(|e| file_error(&path, e))?;
        return Ok(Some(CameraPath::Fixed(resize(cam))));
    }
    if let Some(ns) = &c.nerfstudio {
        let path = base.join(&ns.path);
        let text = read_text_input(&path, "camera_path.json", inputs)?;
        let ns_path =
            camera_files::parse_nerfstudio_path(&text).map_err(|e| file_error(&path, e))?;
        let cameras = ns_path.cameras.into_iter().map(resize).collect();
        let sampled = SampledPath::new(cameras)
            .map_err(|e| JobError::CameraFile { path: path.clone(), source: e.into() })?;
        return Ok(Some(CameraPath::Sampled(sampled)));
    }
    if let Some(keys) = &c.keyframes {
        let (width, height) = orbit_size(spec);
        let keyframes = keys
            .iter()
            .map(|k| Keyframe {
                time: k.time,
                position: Vec3::from(k.position),
                look_at: Vec3::from(k.look_at),
                up: Vec3::from(k.up),
                fov_y_deg: k.fov_y_deg.unwrap_or(c.fov_y_deg),
            })
            .collect();
        let path = KeyframePath::new(keyframes, width, height)
            .map_err(|e| JobError::Keyframes { source: e.into() })?;
        return Ok(Some(CameraPath::Keyframes(path)));
    }
    Ok(None)
}
