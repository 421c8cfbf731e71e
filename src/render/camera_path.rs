//! Camera paths: where the camera is for each frame of the video.
//!
//! Every path gives a finite camera for every frame, whatever the frame number; the `new` /
//! `validate` functions reject inputs that would make a path meaningless (non-finite numbers,
//! unsorted keyframes, a camera looking at itself).

use glam::{DVec3, Mat3, Quat, Vec3};

use super::camera::Camera;
use crate::exit::{Exit, ExitClass};

/// The part of a camera path a problem is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathPart {
    Orbit,
    /// The keyframe path as a whole.
    Keyframes,
    Keyframe(usize),
    /// The one camera of a fixed path.
    Camera,
    /// A camera of a sampled path (a camera file's sequence).
    PathCamera(usize),
}

impl std::fmt::Display for PathPart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PathPart::Orbit => f.write_str("orbit"),
            PathPart::Keyframes => f.write_str("keyframes"),
            PathPart::Keyframe(i) => write!(f, "keyframe {i}"),
            PathPart::Camera => f.write_str("camera"),
            PathPart::PathCamera(i) => write!(f, "camera path: camera {i}"),
        }
    }
}

/// Why a camera path is meaningless.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraPathError {
    #[error("{part}: {name} must be a finite number, found {value}")]
    NotFinite { part: PathPart, name: &'static str, value: f32 },
    #[error("orbit: center must be finite, found {0:?}")]
    OrbitCenter(Vec3),
    #[error("orbit: up must be a non-zero direction, found {0:?}")]
    OrbitUp(Vec3),
    #[error(
        "orbit: radius must be positive, found {0}; give a distance from the centre, or leave \
         `radius` out to fit the scene in view"
    )]
    OrbitRadius(f32),
    #[error(
        "orbit: radius {radius} with delta_radius {delta_radius} per frame reaches {last_radius} \
         by frame {last}; the camera would pass through the centre, so make delta_radius smaller \
         in magnitude or the radius larger"
    )]
    OrbitThroughCentre { radius: f32, delta_radius: f32, last_radius: f64, last: f64 },
    #[error("{part}: fov_y_deg must lie in (0, 180) degrees, found {fov_y_deg}")]
    Fov { part: PathPart, fov_y_deg: f32 },
    #[error("{part}: the image size must be positive, found {width}×{height}")]
    ImageSize { part: PathPart, width: u32, height: u32 },
    #[error("keyframes: at least one keyframe is needed")]
    NoKeyframes,
    #[error("keyframe {index}: all values must be finite numbers")]
    KeyframeNotFinite { index: usize },
    #[error(
        "keyframe {index}: look_at {look_at:?} is the camera position itself; move one of them \
         so the camera looks somewhere"
    )]
    LooksAtItself { index: usize, look_at: Vec3 },
    #[error("keyframe {index}: up must be a non-zero direction")]
    ZeroUp { index: usize },
    #[error(
        "keyframe {index}: up {up:?} is parallel to the view direction {view:?}; pick an up \
         direction across the view"
    )]
    UpAlongView { index: usize, up: Vec3, view: Vec3 },
    #[error(
        "keyframe {index}: times must be strictly increasing, but {time} follows {previous}; \
         list the keyframes in time order, each at its own time"
    )]
    Unsorted { index: usize, time: f32, previous: f32 },
    #[error("camera path: at least one camera is needed")]
    NoCameras,
    #[error("{part}: all values must be finite numbers")]
    CameraNotFinite { part: PathPart },
    #[error("{part}: its rotation is not a rotation matrix")]
    NotRotation { part: PathPart },
    #[error("{part}: focal lengths must be positive, found {fx} and {fy}")]
    Focal { part: PathPart, fx: f32, fy: f32 },
}

impl CameraPathError {
    /// The part of the path the problem is in.
    pub fn part(&self) -> PathPart {
        use CameraPathError::*;
        match *self {
            NotFinite { part, .. }
            | Fov { part, .. }
            | ImageSize { part, .. }
            | CameraNotFinite { part }
            | NotRotation { part }
            | Focal { part, .. } => part,
            OrbitCenter(_) | OrbitUp(_) | OrbitRadius(_) | OrbitThroughCentre { .. } => {
                PathPart::Orbit
            }
            NoKeyframes => PathPart::Keyframes,
            KeyframeNotFinite { index }
            | LooksAtItself { index, .. }
            | ZeroUp { index }
            | UpAlongView { index, .. }
            | Unsorted { index, .. } => PathPart::Keyframe(index),
            NoCameras => PathPart::PathCamera(0),
        }
    }
}

/// Orbits and keyframes come from the job spec; cameras come from camera files.
impl ExitClass for CameraPathError {
    fn exit(&self) -> Exit {
        match self.part() {
            PathPart::Orbit | PathPart::Keyframes | PathPart::Keyframe(_) => Exit::InvalidSpec,
            PathPart::Camera | PathPart::PathCamera(_) => Exit::BadInput,
        }
    }
}

/// A camera path, evaluated per frame.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraPath {
    /// The same camera for every frame.
    Fixed(Camera),
    /// A camera circling a centre, PhysGaussian style.
    Orbit(Orbit),
    /// Smoothly interpolated camera poses at given times.
    Keyframes(KeyframePath),
    /// A sequence of cameras (nerfstudio path, transforms.json frames) stretched over the video.
    Sampled(SampledPath),
}

impl CameraPath {
    /// The camera for frame `frame` of `frame_count`, the video running at `fps` frames per second
    /// (frame k is at time k / fps).
    pub fn camera_at(&self, frame: u32, frame_count: u32, fps: f32) -> Camera {
        match self {
            CameraPath::Fixed(camera) => *camera,
            CameraPath::Orbit(orbit) => orbit.camera_at(frame),
            CameraPath::Keyframes(path) => {
                let t = if fps.is_finite() && fps > 0.0 {
                    (f64::from(frame) / f64::from(fps)) as f32
                } else {
                    0.0
                };
                path.camera_at_time(t)
            }
            CameraPath::Sampled(path) => path.camera_at(frame, frame_count),
        }
    }

    /// Checks the path for a video of `frame_count` frames.
    pub fn validate(&self, frame_count: u32) -> Result<(), CameraPathError> {
        match self {
            CameraPath::Fixed(camera) => validate_camera(camera, PathPart::Camera),
            CameraPath::Orbit(orbit) => orbit.validate(frame_count),
            CameraPath::Keyframes(path) => {
                KeyframePath::new(path.keyframes.clone(), path.width, path.height).map(|_| ())
            }
            CameraPath::Sampled(path) => SampledPath::new(path.cameras.clone()).map(|_| ()),
        }
    }
}

/// How an orbit's azimuth and elevation map to directions around its up axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OrbitBasis {
    /// PhysGaussian's `generate_local_coord` (utils/camera_view_utils.py): vertical v = up,
    /// h1 = (1, 1, 1) made orthogonal to v (or (0.72, 0.37, −0.67) when |(1, 1, 1)·v| < 0.01),
    /// h2 = h1 × v. Azimuth runs clockwise seen from above (h1 × h2 = −v). With up = +z, azimuth 0
    /// points along (1, 1, 0)/√2 and azimuth 90° along (1, −1, 0)/√2; with up = +y, along
    /// (1, 0, 1)/√2 and (−1, 0, 1)/√2; with up = +x, along (0, 1, 1)/√2 and (0, 1, −1)/√2.
    #[default]
    PhysGaussian,
    /// Axis-aligned and right-handed: with up = +z, azimuth 0 along +x and 90° along +y; with
    /// up = +x, along +y and +z; with up = +y, along +z and +x (a cyclic permutation of the z-up
    /// case). Other up vectors take the world axis after the dominant one (x → y → z → x), made
    /// orthogonal to up.
    /// Azimuth runs counter-clockwise seen from above.
    Axis,
}

/// A camera on a sphere around `center`, looking at it with `up` up in the image.
///
/// Frame k sits at azimuth `azimuth_deg + k·delta_azimuth_deg`, elevation `elevation_deg +
/// k·delta_elevation_deg` and radius `radius + k·delta_radius`, at
/// `center + r (cos e cos a h1 + cos e sin a h2 + sin e up)` with (h1, h2) from [`OrbitBasis`]
/// (PhysGaussian's `get_camera_position_and_rotation`, whose frame index starts at 0 for the first
/// rendered frame). Elevation 0 is level with the centre, +90° straight above it. The image's down
/// direction is −up projected onto the image plane, as in PhysGaussian; at the poles, where that
/// vanishes, the limit from lower elevations is used, so the camera never becomes NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orbit {
    pub center: Vec3,
    /// World up, also the orbit's axis. Normalised on use.
    pub up: Vec3,
    pub radius: f32,
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    pub delta_azimuth_deg: f32,
    pub delta_elevation_deg: f32,
    /// Radius change per frame. A radius that shrinks to zero or below is held at a tiny distance.
    pub delta_radius: f32,
    pub fov_y_deg: f32,
    pub width: u32,
    pub height: u32,
    pub basis: OrbitBasis,
}

/// Radii are kept above this so the view direction stays defined.
const MIN_RADIUS: f64 = 1e-6;

impl Orbit {
    /// Checks the orbit for a video of `frame_count` frames: finite values, a non-zero up vector, a
    /// positive radius for every frame, a field of view in (0, 180) and a non-empty image.
    pub fn validate(&self, frame_count: u32) -> Result<(), CameraPathError> {
        let scalars = [
            ("radius", self.radius),
            ("azimuth_deg", self.azimuth_deg),
            ("elevation_deg", self.elevation_deg),
            ("delta_azimuth_deg", self.delta_azimuth_deg),
            ("delta_elevation_deg", self.delta_elevation_deg),
            ("delta_radius", self.delta_radius),
            ("fov_y_deg", self.fov_y_deg),
        ];
        for (name, value) in scalars {
            if !value.is_finite() {
                return Err(CameraPathError::NotFinite { part: PathPart::Orbit, name, value });
            }
        }
        if !self.center.is_finite() {
            return Err(CameraPathError::OrbitCenter(self.center));
        }
        if !self.up.is_finite() || self.up.length() < 1e-6 {
            return Err(CameraPathError::OrbitUp(self.up));
        }
        if self.radius <= 0.0 {
            return Err(CameraPathError::OrbitRadius(self.radius));
        }
        let last = f64::from(frame_count.saturating_sub(1));
        let last_radius = f64::from(self.radius) + last * f64::from(self.delta_radius);
        if last_radius <= 0.0 {
            return Err(CameraPathError::OrbitThroughCentre {
                radius: self.radius,
                delta_radius: self.delta_radius,
                last_radius,
                last,
            });
        }
        validate_fov(self.fov_y_deg, PathPart::Orbit)?;
        validate_size(self.width, self.height, PathPart::Orbit)
    }

    /// The camera centre and camera-to-world rotation (OpenCV axes) of frame `frame`.
    pub fn pose_at(&self, frame: u32) -> (Vec3, Mat3) {
        let k = f64::from(frame);
        let azimuth =
            (f64::from(self.azimuth_deg) + k * f64::from(self.delta_azimuth_deg)).to_radians();
        let elevation =
            (f64::from(self.elevation_deg) + k * f64::from(self.delta_elevation_deg)).to_radians();
        let mut radius = f64::from(self.radius) + k * f64::from(self.delta_radius);
        if radius.is_nan() || radius < MIN_RADIUS {
            radius = MIN_RADIUS;
        }
        let [h1, h2, v] = orbit_basis_f64(self.up.as_dvec3(), self.basis);
        let (sa, ca) = azimuth.sin_cos();
        let (se, ce) = elevation.sin_cos();
        let horizontal = ca * h1 + sa * h2;
        let dir = ce * horizontal + se * v;
        let center = self.center.as_dvec3();
        let position = center + radius * dir;
        // −up projected onto the image plane is (sin e · h − cos e · v) · sign(cos e); it is unit
        // length by construction and at the poles tends to +h from below.
        let flip = if ce < -1e-9 { -1.0 } else { 1.0 };
        let down = flip * (se * horizontal - ce * v);
        let forward = -dir;
        let right = down.cross(forward);
        let c2w = Mat3::from_cols(right.as_vec3(), down.as_vec3(), forward.as_vec3());
        let position = if position.is_finite() { position.as_vec3() } else { self.center };
        (position, c2w)
    }

    /// The camera of frame `frame`.
    pub fn camera_at(&self, frame: u32) -> Camera {
        let (position, c2w) = self.pose_at(frame);
        Camera::from_camera_to_world(
            c2w,
            position,
            sanitize_fov(self.fov_y_deg),
            self.width,
            self.height,
        )
    }
}

/// The orbit frame (h1, h2, v) for an up vector: azimuth 0 along h1, 90° along h2, elevation 90°
/// along v = up normalised. A zero or non-finite up is treated as +z.
pub fn orbit_basis(up: Vec3, basis: OrbitBasis) -> [Vec3; 3] {
    orbit_basis_f64(up.as_dvec3(), basis).map(DVec3::as_vec3)
}

fn orbit_basis_f64(up: DVec3, basis: OrbitBasis) -> [DVec3; 3] {
    let v = if up.is_finite() && up.length() > 1e-12 { up.normalize() } else { DVec3::Z };
    let orthogonal = |reference: DVec3| {
        let h = reference - reference.dot(v) * v;
        (h.length() > 1e-6).then(|| h.normalize())
    };
    match basis {
        OrbitBasis::PhysGaussian => {
            // The same reference vectors as PhysGaussian; its (1, 1, 1) is not normalised there.
            let ones = DVec3::ONE;
            let alternative = DVec3::new(0.72, 0.37, -0.67);
            let h1 =
                if ones.dot(v).abs() < 0.01 { orthogonal(alternative) } else { orthogonal(ones) };
            // v parallel to (1, 1, 1) leaves nothing of it; then v is not parallel to the other.
            let h1 = h1.or_else(|| orthogonal(alternative)).unwrap_or(DVec3::X);
            [h1, h1.cross(v), v]
        }
        OrbitBasis::Axis => {
            let a = v.abs();
            // Dominant axis z → reference x, x → y, y → z: the cyclic permutations exactly.
            let reference = if a.z >= a.x && a.z >= a.y {
                DVec3::X
            } else if a.x >= a.y {
                DVec3::Y
            } else {
                DVec3::Z
            };
            let h1 = orthogonal(reference).unwrap_or_else(|| v.any_orthonormal_vector());
            [h1, v.cross(h1), v]
        }
    }
}

/// A camera pose at a time of the video.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyframe {
    /// Seconds of video.
    pub time: f32,
    pub position: Vec3,
    pub look_at: Vec3,
    /// Up in the image; need not be unit length or orthogonal to the view direction.
    pub up: Vec3,
    pub fov_y_deg: f32,
}

/// Keyframes interpolated by a cubic Hermite spline in time (Catmull–Rom with tangents from the
/// neighbouring keyframes, weighted for uneven spacing, so the path is C1 in time). Position,
/// look-at point, up vector and field of view are all interpolated this way. The first and last
/// keyframes have zero velocity, so holding still before the first and after the last keyframe is
/// C1 too.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframePath {
    pub keyframes: Vec<Keyframe>,
    pub width: u32,
    pub height: u32,
}

impl KeyframePath {
    /// A validated path: at least one keyframe, strictly increasing times, finite values, a look-at
    /// point apart from the position, an up vector not parallel to the view direction, a field of
    /// view in (0, 180) and a non-empty image.
    pub fn new(keyframes: Vec<Keyframe>, width: u32, height: u32) -> Result<Self, CameraPathError> {
        if keyframes.is_empty() {
            return Err(CameraPathError::NoKeyframes);
        }
        for (i, k) in keyframes.iter().enumerate() {
            let finite = k.time.is_finite()
                && k.position.is_finite()
                && k.look_at.is_finite()
                && k.up.is_finite()
                && k.fov_y_deg.is_finite();
            if !finite {
                return Err(CameraPathError::KeyframeNotFinite { index: i });
            }
            let view = k.look_at - k.position;
            let scale = k.position.abs().max_element().max(k.look_at.abs().max_element()).max(1.0);
            if view.length() <= 1e-6 * scale {
                return Err(CameraPathError::LooksAtItself { index: i, look_at: k.look_at });
            }
            if k.up.length() < 1e-6 {
                return Err(CameraPathError::ZeroUp { index: i });
            }
            if view.normalize().cross(k.up.normalize()).length() < 1e-3 {
                return Err(CameraPathError::UpAlongView {
                    index: i,
                    up: k.up,
                    view: view.normalize(),
                });
            }
            validate_fov(k.fov_y_deg, PathPart::Keyframe(i))?;
            if i > 0 && k.time <= keyframes[i - 1].time {
                return Err(CameraPathError::Unsorted {
                    index: i,
                    time: k.time,
                    previous: keyframes[i - 1].time,
                });
            }
        }
        validate_size(width, height, PathPart::Keyframes)?;
        Ok(Self { keyframes, width, height })
    }

    /// The camera at `time` seconds: exactly keyframe i at its time, held before the first and
    /// after the last.
    pub fn camera_at_time(&self, time: f32) -> Camera {
        let Some(first) = self.keyframes.first() else {
            return fallback_camera(self.width, self.height);
        };
        let n = self.keyframes.len();
        let last = &self.keyframes[n - 1];
        let state = if n == 1 || time.is_nan() || time <= first.time {
            pack(first)
        } else if time >= last.time {
            pack(last)
        } else {
            // The segment [t_i, t_{i+1}) holding `time`.
            let i = self.keyframes.partition_point(|k| k.time <= time).saturating_sub(1).min(n - 2);
            self.hermite(i, time)
        };
        let position = Vec3::from_slice(&state[0..3]);
        let look_at = Vec3::from_slice(&state[3..6]);
        let up = Vec3::from_slice(&state[6..9]).normalize_or(Vec3::Z);
        Camera::look_at(position, look_at, up, sanitize_fov(state[9]), self.width, self.height)
    }

    fn hermite(&self, i: usize, time: f32) -> [f32; STATE] {
        let k0 = &self.keyframes[i];
        let k1 = &self.keyframes[i + 1];
        let dt = k1.time - k0.time;
        let u = ((time - k0.time) / dt).clamp(0.0, 1.0);
        let (p0, p1) = (pack(k0), pack(k1));
        let (m0, m1) = (self.tangent(i), self.tangent(i + 1));
        let u2 = u * u;
        let u3 = u2 * u;
        let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
        let h10 = u3 - 2.0 * u2 + u;
        let h01 = -2.0 * u3 + 3.0 * u2;
        let h11 = u3 - u2;
        std::array::from_fn(|c| h00 * p0[c] + h10 * dt * m0[c] + h01 * p1[c] + h11 * dt * m1[c])
    }

    /// Velocity at keyframe i: zero at the ends, else the derivative of the parabola through the
    /// neighbours (the Catmull–Rom tangent for uneven time steps).
    fn tangent(&self, i: usize) -> [f32; STATE] {
        let n = self.keyframes.len();
        if i == 0 || i + 1 >= n {
            return [0.0; STATE];
        }
        let (a, b, c) = (&self.keyframes[i - 1], &self.keyframes[i], &self.keyframes[i + 1]);
        let (pa, pb, pc) = (pack(a), pack(b), pack(c));
        let d0 = b.time - a.time;
        let d1 = c.time - b.time;
        std::array::from_fn(|j| {
            let s0 = (pb[j] - pa[j]) / d0;
            let s1 = (pc[j] - pb[j]) / d1;
            (s0 * d1 + s1 * d0) / (d0 + d1)
        })
    }
}

/// Interpolated values per keyframe: position, look_at, up, fov.
const STATE: usize = 10;

fn pack(k: &Keyframe) -> [f32; STATE] {
    let (p, l, u) = (k.position, k.look_at, k.up);
    [p.x, p.y, p.z, l.x, l.y, l.z, u.x, u.y, u.z, k.fov_y_deg]
}

/// A sequence of cameras stretched over the video: frame k of `frame_count` maps to the parameter
/// s = k·(n−1)/(frame_count−1) along the n cameras. Centres and intrinsics are interpolated
/// linearly, rotations by shortest-arc quaternion slerp. The image size is the first camera's; the
/// others' intrinsics are scaled to it.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledPath {
    pub cameras: Vec<Camera>,
}

impl SampledPath {
    /// A validated path: at least one camera, each finite with a rotation, a positive focal length
    /// and a non-empty image.
    pub fn new(cameras: Vec<Camera>) -> Result<Self, CameraPathError> {
        if cameras.is_empty() {
            return Err(CameraPathError::NoCameras);
        }
        for (i, camera) in cameras.iter().enumerate() {
            validate_camera(camera, PathPart::PathCamera(i))?;
        }
        Ok(Self { cameras })
    }

    /// The camera of frame `frame` of `frame_count`.
    pub fn camera_at(&self, frame: u32, frame_count: u32) -> Camera {
        let n = self.cameras.len();
        if n <= 1 || frame_count <= 1 {
            return self.camera_at_parameter(0.0);
        }
        let s = f64::from(frame) * (n - 1) as f64 / f64::from(frame_count - 1);
        self.camera_at_parameter(s)
    }

    /// The camera at parameter `s` in [0, n−1] (clamped): camera i at s = i.
    pub fn camera_at_parameter(&self, s: f64) -> Camera {
        let Some(first) = self.cameras.first() else {
            return fallback_camera(1, 1);
        };
        let (width, height) = (first.width, first.height);
        let n = self.cameras.len();
        let s = if s.is_finite() { s.clamp(0.0, (n - 1) as f64) } else { 0.0 };
        let i = (s.floor() as usize).min(n - 1);
        let t = (s - i as f64) as f32;
        let a = at_size(&self.cameras[i], width, height);
        if t <= 0.0 || i + 1 >= n {
            return a;
        }
        let b = at_size(&self.cameras[i + 1], width, height);
        let qa = rotation_quat(&a);
        let qb = rotation_quat(&b);
        let c2w = Mat3::from_quat(qa.slerp(qb, t).normalize());
        let center = a.position().lerp(b.position(), t);
        let lerp = |x: f32, y: f32| x + (y - x) * t;
        Camera::from_c2w_intrinsics(
            c2w,
            center,
            lerp(a.fx, b.fx),
            lerp(a.fy, b.fy),
            lerp(a.cx, b.cx),
            lerp(a.cy, b.cy),
            width,
            height,
        )
    }
}

/// The camera-to-world rotation as a unit quaternion.
fn rotation_quat(camera: &Camera) -> Quat {
    let q = Quat::from_mat3(&camera.rotation.transpose());
    if q.is_finite() && q.length() > 1e-6 { q.normalize() } else { Quat::IDENTITY }
}

/// `camera` at another image size, unless the sizes agree or its own size is empty.
fn at_size(camera: &Camera, width: u32, height: u32) -> Camera {
    if (camera.width, camera.height) == (width, height) || camera.width == 0 || camera.height == 0 {
        Camera { width, height, ..*camera }
    } else {
        camera.resized(width, height)
    }
}

/// A camera for paths that hold none (which their constructors reject): at the origin, looking +z.
fn fallback_camera(width: u32, height: u32) -> Camera {
    Camera::from_camera_to_world(Mat3::IDENTITY, Vec3::ZERO, 45.0, width, height)
}

fn sanitize_fov(fov_y_deg: f32) -> f32 {
    if fov_y_deg.is_finite() { fov_y_deg.clamp(1e-3, 179.0) } else { 45.0 }
}

fn validate_fov(fov_y_deg: f32, part: PathPart) -> Result<(), CameraPathError> {
    if fov_y_deg > 0.0 && fov_y_deg < 180.0 {
        Ok(())
    } else {
        Err(CameraPathError::Fov { part, fov_y_deg })
    }
}

fn validate_size(width: u32, height: u32, part: PathPart) -> Result<(), CameraPathError> {
    if width > 0 && height > 0 {
        Ok(())
    } else {
        Err(CameraPathError::ImageSize { part, width, height })
    }
}

fn validate_camera(camera: &Camera, part: PathPart) -> Result<(), CameraPathError> {
    let r = camera.rotation;
    let finite = r.is_finite()
        && camera.translation.is_finite()
        && [camera.fx, camera.fy, camera.cx, camera.cy].iter().all(|x| x.is_finite());
    if !finite {
        return Err(CameraPathError::CameraNotFinite { part });
    }
    if !(r * r.transpose()).abs_diff_eq(Mat3::IDENTITY, 1e-2)
        || (r.determinant() - 1.0).abs() > 1e-2
    {
        return Err(CameraPathError::NotRotation { part });
    }
    if camera.fx <= 0.0 || camera.fy <= 0.0 {
        return Err(CameraPathError::Focal { part, fx: camera.fx, fy: camera.fy });
    }
    validate_size(camera.width, camera.height, part)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn orbit(up: Vec3, basis: OrbitBasis) -> Orbit {
        Orbit {
            center: Vec3::new(0.5, -1.0, 2.0),
            up,
            radius: 3.0,
            azimuth_deg: 30.0,
            elevation_deg: 20.0,
            delta_azimuth_deg: 7.0,
            delta_elevation_deg: 1.5,
            delta_radius: 0.05,
            fov_y_deg: 45.0,
            width: 64,
            height: 48,
            basis,
        }
    }

    fn project(cam: &Camera, p: Vec3) -> (f32, f32, f32) {
        let c = cam.to_camera(p);
        (cam.fx * c.x / c.z + cam.cx, cam.fy * c.y / c.z + cam.cy, c.z)
    }

    fn spherical(a_deg: f32, e_deg: f32) -> (f32, f32, f32, f32) {
        let (a, e) = (a_deg.to_radians(), e_deg.to_radians());
        (a.cos(), a.sin(), e.cos(), e.sin())
    }

    #[test]
    fn orbit_frame_zero_matches_the_position_formula() {
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let (ca, sa, ce, se) = spherical(30.0, 20.0);
        let cases = [
            // PhysGaussian, up z: h1 = (1,1,0)/√2, h2 = (1,−1,0)/√2.
            (Vec3::Z, OrbitBasis::PhysGaussian, Vec3::new(s, s, 0.0), Vec3::new(s, -s, 0.0)),
            // PhysGaussian, up y: h1 = (1,0,1)/√2, h2 = (−1,0,1)/√2.
            (Vec3::Y, OrbitBasis::PhysGaussian, Vec3::new(s, 0.0, s), Vec3::new(-s, 0.0, s)),
            (Vec3::Z, OrbitBasis::Axis, Vec3::X, Vec3::Y),
            (Vec3::Y, OrbitBasis::Axis, Vec3::Z, Vec3::X),
            (Vec3::X, OrbitBasis::Axis, Vec3::Y, Vec3::Z),
        ];
        for (up, basis, h1, h2) in cases {
            let o = orbit(up, basis);
            let expected = o.center + 3.0 * (ce * ca * h1 + ce * sa * h2 + se * up);
            let got = o.camera_at(0).position();
            assert!((got - expected).length() < 1e-5, "{up:?} {basis:?}: {got:?} vs {expected:?}");
            let [b1, b2, b3] = orbit_basis(up, basis);
            assert!((b1 - h1).length() < 1e-6 && (b2 - h2).length() < 1e-6 && b3 == up);
        }
        // Up z, axis basis: the plain spherical formula.
        let o = orbit(Vec3::Z, OrbitBasis::Axis);
        let expected = o.center + 3.0 * Vec3::new(ce * ca, ce * sa, se);
        assert!((o.camera_at(0).position() - expected).length() < 1e-5);
    }

    #[test]
    fn orbit_centre_projects_to_the_image_centre_at_the_right_distance() {
        let ups = [Vec3::Z, Vec3::Y, Vec3::X, -Vec3::Z, Vec3::new(0.3, -0.5, 0.8), Vec3::ONE];
        for up in ups {
            for basis in [OrbitBasis::PhysGaussian, OrbitBasis::Axis] {
                let o = orbit(up, basis);
                for k in 0..40 {
                    let cam = o.camera_at(k);
                    let distance = (cam.position() - o.center).length();
                    assert!((distance - (3.0 + 0.05 * k as f32)).abs() < 1e-4, "{up:?} {k}");
                    let (u, v, z) = project(&cam, o.center);
                    assert!(z > 0.0 && (u - 32.0).abs() < 1e-3 && (v - 24.0).abs() < 1e-3);
                    // Up is up in the image, and the rotation is proper.
                    assert!((cam.rotation * up.normalize()).y < 0.0, "{up:?} {basis:?} {k}");
                    assert!((cam.rotation.determinant() - 1.0).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn orbit_quarter_turn_per_frame() {
        for (basis, sign) in [(OrbitBasis::PhysGaussian, -1.0), (OrbitBasis::Axis, 1.0)] {
            let o = Orbit {
                elevation_deg: 0.0,
                delta_azimuth_deg: 90.0,
                delta_elevation_deg: 0.0,
                delta_radius: 0.0,
                ..orbit(Vec3::Z, basis)
            };
            let d: Vec<Vec3> = (0..5).map(|k| o.camera_at(k).position() - o.center).collect();
            for k in 0..4 {
                assert!(d[k].dot(d[k + 1]).abs() < 1e-4, "{basis:?}: not a quarter turn");
                // PhysGaussian turns clockwise seen from +z, the axis basis anticlockwise.
                assert!((d[k].cross(d[k + 1]).z * sign - 9.0).abs() < 1e-3, "{basis:?}");
            }
            assert!((d[4] - d[0]).length() < 1e-4);
        }
    }

    #[test]
    fn orbit_is_finite_at_the_poles_and_past_zero_radius() {
        let o = Orbit {
            elevation_deg: 90.0,
            delta_elevation_deg: 45.0,
            delta_radius: -1.0,
            ..orbit(Vec3::Z, OrbitBasis::PhysGaussian)
        };
        for k in [0, 1, 2, 3, 4, 5, 100, u32::MAX] {
            let cam = o.camera_at(k);
            assert!(cam.rotation.is_finite() && cam.translation.is_finite(), "frame {k}");
            assert!((cam.rotation.determinant() - 1.0).abs() < 1e-4, "frame {k}");
        }
        // Past the pole the image stays upright, as in PhysGaussian (−up projected, not flipped).
        let over = Orbit { elevation_deg: 100.0, ..orbit(Vec3::Z, OrbitBasis::PhysGaussian) };
        assert!((over.camera_at(0).rotation * Vec3::Z).y < 0.0);
        assert!(o.validate(3).is_ok());
        let err = o.validate(5).unwrap_err();
        assert!(matches!(err, CameraPathError::OrbitThroughCentre { last: 4.0, .. }), "{err}");
        assert!(err.to_string().contains("through the centre"), "{err}");
        assert_eq!(err.exit(), Exit::InvalidSpec);
        let zero_up = Orbit { up: Vec3::ZERO, ..o };
        assert!(zero_up.camera_at(1).rotation.is_finite());
        assert_eq!(zero_up.validate(1), Err(CameraPathError::OrbitUp(Vec3::ZERO)));
        let degenerate = Orbit { up: Vec3::ONE, ..o };
        assert!(degenerate.camera_at(0).rotation.is_finite());
    }

    fn keyframes() -> Vec<Keyframe> {
        let k = |time, position, look_at, fov_y_deg| Keyframe {
            time,
            position,
            look_at,
            up: Vec3::Z,
            fov_y_deg,
        };
        vec![
            k(0.5, Vec3::new(4.0, 0.0, 1.0), Vec3::ZERO, 40.0),
            k(1.0, Vec3::new(0.0, 4.0, 2.0), Vec3::new(0.0, 0.0, 0.5), 50.0),
            k(2.5, Vec3::new(-4.0, 0.0, 1.0), Vec3::ZERO, 45.0),
            k(3.0, Vec3::new(0.0, -3.0, 0.5), Vec3::new(0.2, 0.0, 0.0), 30.0),
        ]
    }

    #[test]
    fn keyframes_pass_through_each_keyframe_at_its_time() {
        let path = KeyframePath::new(keyframes(), 64, 48).unwrap();
        let cp = CameraPath::Keyframes(path.clone());
        for k in &path.keyframes {
            let expected = Camera::look_at(k.position, k.look_at, k.up, k.fov_y_deg, 64, 48);
            assert_eq!(path.camera_at_time(k.time), expected);
        }
        // Through frames at fps 10: frame 10 is t = 1.0, frame 25 is t = 2.5.
        let k1 = path.keyframes[1];
        assert_eq!(cp.camera_at(10, 40, 10.0), path.camera_at_time(1.0));
        assert!((cp.camera_at(10, 40, 10.0).position() - k1.position).length() < 1e-5);
        assert!(
            (cp.camera_at(25, 40, 10.0).position() - path.keyframes[2].position).length() < 1e-5
        );
    }

    #[test]
    fn keyframes_are_continuous_and_hold_before_and_after() {
        let path = KeyframePath::new(keyframes(), 64, 48).unwrap();
        let first = path.camera_at_time(0.5);
        let last = path.camera_at_time(3.0);
        for t in [-10.0, 0.0, 0.49] {
            assert_eq!(path.camera_at_time(t), first);
        }
        for t in [3.01, 4.0, 1e6] {
            assert_eq!(path.camera_at_time(t), last);
        }
        let h = 1e-3;
        let mut t = 0.3;
        while t < 3.2 {
            let a = path.camera_at_time(t);
            let b = path.camera_at_time(t + h);
            let dp = (a.position() - b.position()).length();
            assert!(dp < 0.05, "jump of {dp} at t = {t}");
            let dr =
                (a.rotation - b.rotation).abs().to_cols_array().iter().cloned().fold(0.0, f32::max);
            assert!(dr < 0.05, "rotation jump {dr} at t = {t}");
            assert!((a.fy - b.fy).abs() < 1.0, "focal jump at t = {t}");
            t += h;
        }
        // C1: the velocity arriving at a keyframe equals the velocity leaving it.
        for k in &path.keyframes {
            let h = 1e-4;
            let before = (path.camera_at_time(k.time).position()
                - path.camera_at_time(k.time - h).position())
                / h;
            let after = (path.camera_at_time(k.time + h).position()
                - path.camera_at_time(k.time).position())
                / h;
            assert!((before - after).length() < 0.1, "t = {}: {before:?} vs {after:?}", k.time);
        }
    }

    #[test]
    fn keyframes_are_validated() {
        let mut unsorted = keyframes();
        unsorted.swap(1, 2);
        let err = KeyframePath::new(unsorted, 64, 48).unwrap_err();
        assert!(matches!(err, CameraPathError::Unsorted { index: 2, .. }), "{err}");
        assert!(err.to_string().contains("strictly increasing"), "{err}");
        let mut repeated = keyframes();
        repeated[2].time = repeated[1].time;
        assert!(matches!(
            KeyframePath::new(repeated, 64, 48),
            Err(CameraPathError::Unsorted { index: 2, .. })
        ));
        assert_eq!(KeyframePath::new(Vec::new(), 64, 48), Err(CameraPathError::NoKeyframes));
        let mut looking_at_itself = keyframes();
        looking_at_itself[0].look_at = looking_at_itself[0].position;
        let err = KeyframePath::new(looking_at_itself, 64, 48).unwrap_err();
        assert!(matches!(err, CameraPathError::LooksAtItself { index: 0, .. }), "{err}");
        assert!(err.to_string().contains("position"), "{err}");
        let mut parallel = keyframes();
        parallel[3].up = parallel[3].look_at - parallel[3].position;
        let err = KeyframePath::new(parallel, 64, 48).unwrap_err();
        assert!(matches!(err, CameraPathError::UpAlongView { index: 3, .. }), "{err}");
        assert!(err.to_string().contains("parallel"), "{err}");
        let mut nan = keyframes();
        nan[1].position.x = f32::NAN;
        assert_eq!(
            KeyframePath::new(nan, 64, 48),
            Err(CameraPathError::KeyframeNotFinite { index: 1 })
        );
        let err = KeyframePath::new(keyframes(), 0, 48).unwrap_err();
        let size = CameraPathError::ImageSize { part: PathPart::Keyframes, width: 0, height: 48 };
        assert_eq!(err, size);
        assert_eq!(err.exit(), Exit::InvalidSpec);
        let single = KeyframePath::new(keyframes()[..1].to_vec(), 64, 48).unwrap();
        assert_eq!(single.camera_at_time(7.0), single.camera_at_time(-1.0));
    }

    #[test]
    fn keyframes_stay_finite_when_the_path_crosses_itself() {
        // Position and look-at swap places: half way they coincide.
        let k = |time, position, look_at| Keyframe {
            time,
            position,
            look_at,
            up: Vec3::Z,
            fov_y_deg: 1.0,
        };
        let path = KeyframePath::new(
            vec![k(0.0, Vec3::X, -Vec3::X), k(1.0, -Vec3::X, Vec3::X), k(1.5, Vec3::Y, Vec3::ZERO)],
            8,
            8,
        )
        .unwrap();
        for i in 0..=300 {
            let cam = path.camera_at_time(i as f32 / 200.0);
            assert!(cam.rotation.is_finite() && cam.translation.is_finite() && cam.fy.is_finite());
        }
        let empty = KeyframePath { keyframes: Vec::new(), width: 4, height: 4 };
        assert!(empty.camera_at_time(1.0).rotation.is_finite());
    }

    fn sampled() -> SampledPath {
        let c2w = Mat3::from_rotation_z(90f32.to_radians());
        SampledPath::new(vec![
            Camera::from_c2w_intrinsics(
                Mat3::IDENTITY,
                Vec3::ZERO,
                100.0,
                100.0,
                32.0,
                24.0,
                64,
                48,
            ),
            Camera::from_c2w_intrinsics(
                Mat3::IDENTITY,
                Vec3::new(2.0, 0.0, 0.0),
                200.0,
                120.0,
                32.0,
                24.0,
                64,
                48,
            ),
            Camera::from_c2w_intrinsics(
                c2w,
                Vec3::new(2.0, 2.0, 0.0),
                200.0,
                120.0,
                32.0,
                24.0,
                64,
                48,
            ),
        ])
        .unwrap()
    }

    #[test]
    fn sampled_path_interpolates_at_the_midpoints() {
        let path = sampled();
        // 5 frames over 3 cameras: s = 0, 0.5, 1, 1.5, 2.
        let c = |k| path.camera_at(k, 5);
        assert_eq!(c(0), path.cameras[0]);
        assert_eq!(c(2), path.cameras[1]);
        assert_eq!(c(4), path.cameras[2]);
        let mid = c(1);
        assert!((mid.position() - Vec3::new(1.0, 0.0, 0.0)).length() < 1e-5);
        assert!((mid.fx - 150.0).abs() < 1e-4 && (mid.fy - 110.0).abs() < 1e-4);
        let mid = c(3);
        assert!((mid.position() - Vec3::new(2.0, 1.0, 0.0)).length() < 1e-5);
        let expected = Mat3::from_rotation_z(45f32.to_radians()).transpose();
        assert!(mid.rotation.abs_diff_eq(expected, 1e-5), "{:?}", mid.rotation);
        // Past the end holds the last camera; a single frame is the first camera.
        assert_eq!(path.camera_at(9, 5), path.cameras[2]);
        assert_eq!(path.camera_at(3, 1), path.cameras[0]);
    }

    #[test]
    fn sampled_path_takes_the_short_way_round() {
        // 350° about z is −10°: the midpoint is at −5°, not 175°.
        let c = |deg: f32| {
            Camera::from_c2w_intrinsics(
                Mat3::from_rotation_z(deg.to_radians()),
                Vec3::ZERO,
                1.0,
                1.0,
                0.5,
                0.5,
                1,
                1,
            )
        };
        let path = SampledPath::new(vec![c(0.0), c(350.0)]).unwrap();
        let mid = path.camera_at_parameter(0.5);
        let expected = Mat3::from_rotation_z((-5f32).to_radians()).transpose();
        assert!(mid.rotation.abs_diff_eq(expected, 1e-5));
        assert_eq!(SampledPath::new(Vec::new()), Err(CameraPathError::NoCameras));
        let err = SampledPath::new(vec![c(0.0), Camera { fy: -1.0, ..c(10.0) }]).unwrap_err();
        assert_eq!(err.part(), PathPart::PathCamera(1));
        assert!(err.to_string().starts_with("camera path: camera 1: focal"), "{err}");
        assert_eq!(err.exit(), Exit::BadInput);
        assert!(SampledPath { cameras: Vec::new() }.camera_at(3, 10).rotation.is_finite());
    }

    #[test]
    fn fixed_path_and_validation() {
        let cam = sampled().cameras[1];
        let path = CameraPath::Fixed(cam);
        assert_eq!(path.camera_at(17, 20, 30.0), cam);
        assert!(path.validate(20).is_ok());
        let bad = CameraPath::Fixed(Camera { fx: 0.0, ..cam });
        let err = bad.validate(20).unwrap_err();
        assert_eq!(err, CameraPathError::Focal { part: PathPart::Camera, fx: 0.0, fy: cam.fy });
        assert!(err.to_string().contains("focal"), "{err}");
        assert_eq!(err.exit(), Exit::BadInput);
        let orbit =
            CameraPath::Orbit(Orbit { fov_y_deg: 180.0, ..orbit(Vec3::Z, OrbitBasis::Axis) });
        let err = orbit.validate(10).unwrap_err();
        assert_eq!(err, CameraPathError::Fov { part: PathPart::Orbit, fov_y_deg: 180.0 });
        assert!(err.to_string().contains("fov_y_deg"), "{err}");
    }
}
