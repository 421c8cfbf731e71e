//! Range and consistency checks of a deserialised spec. Each finding names its dotted key path; the
//! loader turns the path into a line and column.

// `!(v > 0.0)` is deliberate throughout: unlike `v <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::fmt::Display;

use super::JobSpec;
use super::errors::SpecErrorKind;
use super::physics::{
    BoundaryKind, BoundarySpec, MaterialModel, MaterialSpec, SurfaceKind, TimeStep,
};

/// One finding of [`validate`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Issue {
    pub kind: SpecErrorKind,
    /// Dotted key path, e.g. `camera.keyframes[1].time`.
    pub path: String,
    /// Follows the path in the message: "= 0 is out of range (allowed 1..=16384)".
    pub message: String,
    pub hint: Option<String>,
}

/// Largest image side we accept; past it a frame alone needs gigabytes.
pub const MAX_IMAGE_SIDE: u32 = 16384;

#[derive(Default)]
struct Findings(Vec<Issue>);

impl Findings {
    fn push(
        &mut self,
        kind: SpecErrorKind,
        path: impl Into<String>,
        message: String,
        hint: Option<String>,
    ) {
        self.0.push(Issue { kind, path: path.into(), message, hint });
    }

    fn range<T: PartialOrd + Display + Copy>(
        &mut self,
        path: impl Into<String>,
        v: T,
        lo: T,
        hi: T,
    ) {
        if !(v >= lo && v <= hi) {
            let msg = format!("= {v} is out of range (allowed {lo}..={hi})");
            self.push(SpecErrorKind::OutOfRange, path, msg, None);
        }
    }

    /// `lo < v < hi` for floats, finite.
    fn open(&mut self, path: impl Into<String>, v: f32, lo: f32, hi: f32) {
        if !(v > lo && v < hi) {
            let msg =
                format!("= {v} is out of range (allowed greater than {lo} and less than {hi})");
            self.push(SpecErrorKind::OutOfRange, path, msg, None);
        }
    }

    fn positive(&mut self, path: impl Into<String>, v: f64) {
        if !(v > 0.0 && v.is_finite()) {
            let msg = format!("= {v} is out of range (allowed a finite number greater than 0)");
            self.push(SpecErrorKind::OutOfRange, path, msg, None);
        }
    }

    fn finite3(&mut self, path: impl Into<String>, v: [f32; 3]) {
        if !v.iter().all(|x| x.is_finite()) {
            self.push(SpecErrorKind::OutOfRange, path, "must hold finite numbers".into(), None);
        }
    }

    fn nonzero3(&mut self, path: impl Into<String> + Clone, v: [f32; 3]) {
        self.finite3(path.clone(), v);
        if v.iter().all(|&x| x == 0.0) {
            let hint = Some("give a direction such as [0.0, 0.0, 1.0]".into());
            self.push(SpecErrorKind::Invalid, path, "must not be the zero vector".into(), hint);
        }
    }
}

/// Which keys of `[scene]` the spec's text writes. Serde fills `builtin` with its default, so the
/// deserialised spec alone cannot tell a chosen built-in scene from none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SceneKeys {
    /// The spec has a `[scene]` table (possibly only through `[scene.fill]`).
    pub table: bool,
    pub path: bool,
    pub builtin: bool,
}

/// Every range and consistency problem of `spec`, whose text writes the scene keys `scene`, in
/// document order.
pub fn validate(spec: &JobSpec, scene: SceneKeys) -> Vec<Issue> {
    let mut f = Findings::default();
    validate_job(spec, &mut f);
    validate_scene_source(scene, &mut f);
    validate_scene(spec, &mut f);
    validate_camera(spec, &mut f);
    validate_physics(spec, &mut f);
    let r = &spec.render;
    for (i, &c) in r.background.iter().enumerate() {
        f.range(format!("render.background[{i}]"), c, 0.0, 1.0);
    }
    if let Some(d) = r.sh_degree {
        f.range("render.sh_degree", d, 0, 3);
    }
    f.positive("render.near_plane", r.near_plane as f64);
    f.range("render.dilation", r.dilation, 0.0, crate::render::MAX_DILATION);
    if let Some(g) = &r.ground {
        validate_ground(spec, g, &mut f);
    }
    let o = &spec.output;
    f.range("output.frames", o.frames, 1, 1_000_000);
    if !(o.fps > 0.0 && o.fps <= 1000.0) {
        let msg = format!("= {} is out of range (allowed greater than 0 and at most 1000)", o.fps);
        f.push(SpecErrorKind::OutOfRange, "output.fps", msg, None);
    }
    f.range("output.crf", o.crf, 0, 51);
    if !o.video && !o.keep_frames {
        let hint = Some("set `video = true` or `keep_frames = true`".into());
        f.push(
            SpecErrorKind::Invalid,
            "output.video",
            "= false with keep_frames = false leaves nothing to keep".into(),
            hint,
        );
    }
    f.0
}

fn validate_job(spec: &JobSpec, f: &mut Findings) {
    let name = &spec.job.name;
    let ok_chars = name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
    if name.is_empty() || name.len() > 100 || !ok_chars || name.starts_with('.') {
        let hint = Some(
            "use letters, digits, `-`, `_` and `.`, not starting with `.`, at most 100 characters"
                .into(),
        );
        f.push(
            SpecErrorKind::Invalid,
            "job.name",
            format!("= {name:?} is not usable as a folder name"),
            hint,
        );
    }
    if spec.job.output_dir.as_os_str().is_empty() {
        f.push(SpecErrorKind::Invalid, "job.output_dir", "must not be empty".into(), None);
    }
}

/// A job renders the scene it names: a file or a built-in scene, exactly one. Without either it
/// would silently render the default ball; with both it would silently ignore `builtin`.
fn validate_scene_source(keys: SceneKeys, f: &mut Findings) {
    const CHOICES: &str = "`path = \"scene.ply\"` (a 3DGS .ply or .splat file, relative to the \
        spec) or `builtin = \"ball\"` (ball, cube, torus or lattice)";
    match keys {
        SceneKeys { table: false, .. } => f.push(
            SpecErrorKind::MissingKey,
            "scene",
            "is missing: a job needs a scene".into(),
            Some(format!("add a `[scene]` table with {CHOICES}")),
        ),
        SceneKeys { path: false, builtin: false, .. } => f.push(
            SpecErrorKind::MissingKey,
            "scene",
            "names no scene: it has neither `path` nor `builtin`".into(),
            Some(format!("add {CHOICES}")),
        ),
        SceneKeys { path: true, builtin: true, .. } => f.push(
            SpecErrorKind::Invalid,
            "scene.builtin",
            "is given together with `scene.path`; a job has one scene".into(),
            Some("remove `builtin` to use the file, or `path` to use the built-in scene".into()),
        ),
        _ => {}
    }
}

fn validate_scene(spec: &JobSpec, f: &mut Findings) {
    let s = &spec.scene;
    if let Some(p) = &s.path {
        if p.as_os_str().is_empty() {
            f.push(SpecErrorKind::Invalid, "scene.path", "must not be empty".into(), None);
        }
    } else {
        f.range("scene.count", s.count, 1, 50_000_000);
        f.range("scene.sh_degree", s.sh_degree, 0, 3);
    }
}

fn validate_camera(spec: &JobSpec, f: &mut Findings) {
    let c = &spec.camera;
    if let Some(w) = c.width {
        f.range("camera.width", w, 1, MAX_IMAGE_SIDE);
    }
    if let Some(h) = c.height {
        f.range("camera.height", h, 1, MAX_IMAGE_SIDE);
    }
    f.range("camera.fov_y_deg", c.fov_y_deg, 1.0, 170.0);
    let paths = spec.camera_path_keys();
    if paths.len() > 1 {
        let msg = format!("sets {} camera paths; a job has one", paths.join(" and "));
        let hint = Some(format!(
            "keep one of {}",
            paths.iter().map(|p| format!("`camera.{p}`")).collect::<Vec<_>>().join(", ")
        ));
        f.push(SpecErrorKind::Invalid, format!("camera.{}", paths[1]), msg, hint);
    }
    if let Some(o) = &c.orbit {
        f.finite3("camera.orbit.center", o.center);
        f.nonzero3("camera.orbit.up", o.up);
        if let Some(r) = o.radius {
            f.positive("camera.orbit.radius", r as f64);
        }
        f.open("camera.orbit.elevation_deg", o.elevation_deg, -90.0, 90.0);
        if !o.azimuth_deg.is_finite() {
            f.push(
                SpecErrorKind::OutOfRange,
                "camera.orbit.azimuth_deg",
                "must be finite".into(),
                None,
            );
        }
        let deltas = [o.delta_azimuth_deg.unwrap_or(0.0), o.delta_elevation_deg, o.delta_radius];
        f.finite3("camera.orbit.delta_azimuth_deg", deltas);
        // The elevation must stay inside (−90°, 90°) and the radius positive on every frame.
        let last = spec.output.frames.saturating_sub(1) as f32;
        let e_end = o.elevation_deg + last * o.delta_elevation_deg;
        if o.delta_elevation_deg != 0.0 && !(e_end > -90.0 && e_end < 90.0) {
            let msg = format!(
                "= {} takes the elevation to {e_end}° by the last frame, outside (−90°, 90°)",
                o.delta_elevation_deg
            );
            f.push(SpecErrorKind::OutOfRange, "camera.orbit.delta_elevation_deg", msg, None);
        }
        if let Some(r) = o.radius {
            let r_end = r + last * o.delta_radius;
            if o.delta_radius != 0.0 && r_end <= 0.0 {
                let msg = format!(
                    "= {} takes the radius to {r_end} by the last frame; it must stay positive",
                    o.delta_radius
                );
                f.push(SpecErrorKind::OutOfRange, "camera.orbit.delta_radius", msg, None);
            }
        }
    }
    if let Some(keys) = &c.keyframes {
        if keys.is_empty() {
            f.push(
                SpecErrorKind::Invalid,
                "camera.keyframes",
                "is empty".into(),
                Some("give at least one `[[camera.keyframes]]`".into()),
            );
        }
        for (i, k) in keys.iter().enumerate() {
            let p = |key: &str| format!("camera.keyframes[{i}].{key}");
            if !k.time.is_finite() || k.time < 0.0 {
                f.push(
                    SpecErrorKind::OutOfRange,
                    p("time"),
                    format!("= {} must be a finite time ≥ 0 seconds", k.time),
                    None,
                );
            } else if i > 0 && k.time <= keys[i - 1].time {
                let msg = format!(
                    "= {} is not after the previous keyframe's time {}",
                    k.time,
                    keys[i - 1].time
                );
                f.push(
                    SpecErrorKind::Invalid,
                    p("time"),
                    msg,
                    Some("keyframe times must increase strictly".into()),
                );
            }
            f.finite3(p("position"), k.position);
            f.finite3(p("look_at"), k.look_at);
            f.nonzero3(p("up"), k.up);
            if k.position == k.look_at {
                f.push(
                    SpecErrorKind::Invalid,
                    p("look_at"),
                    "equals the position, so there is no view direction".into(),
                    None,
                );
            }
            if let Some(fov) = k.fov_y_deg {
                f.range(p("fov_y_deg"), fov, 1.0, 170.0);
            }
        }
    }
}

fn validate_physics(spec: &JobSpec, f: &mut Findings) {
    let s = &spec.scene;
    f.range("scene.opacity_threshold", s.opacity_threshold, 0.0, 0.999);
    for (i, r) in s.rotations.iter().enumerate() {
        f.range(format!("scene.rotations[{i}].axis"), r.axis, 0, 2);
        if !r.degrees.is_finite() {
            f.push(
                SpecErrorKind::OutOfRange,
                format!("scene.rotations[{i}].degrees"),
                "must be finite".into(),
                None,
            );
        }
    }
    if let Some(b) = s.sim_region {
        box6(f, "scene.sim_region", b);
    }
    if let Some(scale) = s.scale {
        f.positive("scene.scale", scale as f64);
    }
    if !(s.margin >= 0.0 && s.margin < 0.5) {
        let msg = format!("= {} is out of range (allowed 0 ≤ margin < 0.5)", s.margin);
        f.push(SpecErrorKind::OutOfRange, "scene.margin", msg, None);
    }
    if let Some(c) = s.center {
        let size = spec.simulation.as_ref().map_or(2.0, |sim| sim.domain_size);
        if !c.iter().all(|x| x.is_finite() && *x > 0.0 && *x < size) {
            let msg =
                format!("= {c:?} is out of range (allowed a point inside the domain (0, {size})³)");
            let hint = Some("the centre is in simulation space, m, like `boundary` points".into());
            f.push(SpecErrorKind::OutOfRange, "scene.center", msg, hint);
        }
    }
    for (key, v) in [("scene.velocity", s.velocity), ("scene.angular_velocity", s.angular_velocity)]
    {
        if let Some(v) = v {
            f.finite3(key, v);
        }
    }
    let fill = &s.fill;
    f.range("scene.fill.grid_resolution", fill.grid_resolution, 4, 1024);
    f.positive("scene.fill.density_threshold", fill.density_threshold as f64);
    f.positive("scene.fill.search_threshold", fill.search_threshold as f64);
    f.range("scene.fill.search_exclude_direction", fill.search_exclude_direction, -1, 5);
    f.range("scene.fill.ray_cast_direction", fill.ray_cast_direction, -1, 5);
    f.range("scene.fill.particles_per_cell", fill.particles_per_cell, 1, 64);
    f.range("scene.fill.max_particles", fill.max_particles, 1, 100_000_000);
    if let Some(b) = fill.boundary {
        box6(f, "scene.fill.boundary", b);
    }

    let Some(material) = &spec.material else {
        let needs = |f: &mut Findings, path: &str, what: &str| {
            let hint = Some(
                "add a `[material]` section (e.g. `model = \"elastic\"`) to simulate the scene"
                    .into(),
            );
            f.push(
                SpecErrorKind::Invalid,
                path,
                format!("{what} has no effect without [material]"),
                hint,
            );
        };
        if spec.simulation.is_some() {
            needs(f, "simulation", "[simulation]");
        }
        if !spec.boundary.is_empty() {
            needs(f, "boundary", "[[boundary]]");
        }
        if s.fill.enabled {
            needs(f, "scene.fill.enabled", "filling");
        }
        return;
    };
    let sim = spec.simulation.clone().unwrap_or_default();
    validate_material(f, "material", material, true, material.model);
    for (i, region) in material.region.iter().enumerate() {
        let model = region.model.or(material.model);
        validate_material(f, &format!("material.region[{i}]"), region, false, model);
        validate_region_placement(f, i, region, sim.domain_size);
    }
    validate_simulation(f, &sim);
    for (i, b) in spec.boundary.iter().enumerate() {
        validate_boundary(f, &format!("boundary[{i}]"), b);
    }
}

/// Most Gaussians a `[render.ground]` may add; past it the ground alone outweighs most scenes.
pub const MAX_GROUND_SPLATS: f64 = 4.0e6;

fn validate_ground(spec: &JobSpec, g: &super::GroundSpec, f: &mut Findings) {
    for (i, c) in g.colors.iter().enumerate() {
        if !c.iter().all(|v| (0.0..=1.0).contains(v)) {
            let msg = format!("= {c:?} is out of range (allowed RGB values in 0..=1)");
            f.push(SpecErrorKind::OutOfRange, format!("render.ground.colors[{i}]"), msg, None);
        }
    }
    if let Some(t) = g.tile_size {
        f.positive("render.ground.tile_size", t as f64);
    }
    if let Some(e) = g.extent
        && !(e.iter().all(|v| v.is_finite()) && e[0] < e[1] && e[2] < e[3])
    {
        let hint = Some("give [xmin, xmax, ymin, ymax] with each min below its max".into());
        let msg = format!("= {e:?} is not a rectangle");
        f.push(SpecErrorKind::Invalid, "render.ground.extent", msg, hint);
    }
    if let Some(h) = g.height
        && !h.is_finite()
    {
        f.push(SpecErrorKind::OutOfRange, "render.ground.height", "must be finite".into(), None);
    }
    f.range("render.ground.splats_per_tile", g.splats_per_tile, 1, 32);
    let d = super::resolve::ground_defaults(spec);
    let (t, e) = (g.tile_size.unwrap_or(d.tile_size), g.extent.unwrap_or(d.extent));
    let spacing = t as f64 / g.splats_per_tile.max(1) as f64;
    let count = ((e[1] - e[0]) as f64 / spacing + 1.0) * ((e[3] - e[2]) as f64 / spacing + 1.0);
    if spacing > 0.0 && count.is_finite() && count > MAX_GROUND_SPLATS {
        let msg = format!(
            "gives about {count:.0} Gaussians, more than {MAX_GROUND_SPLATS:.0} (the covered \
             rectangle over (tile_size / splats_per_tile)²)"
        );
        let hint = Some("use larger tiles, fewer splats_per_tile or a smaller extent".into());
        let path = if g.tile_size.is_some() { "render.ground.tile_size" } else { "render.ground" };
        f.push(SpecErrorKind::OutOfRange, path, msg, hint);
    }
}

fn box6(f: &mut Findings, path: &str, b: [f32; 6]) {
    let ok = b.iter().all(|v| v.is_finite()) && b[0] < b[1] && b[2] < b[3] && b[4] < b[5];
    if !ok {
        let hint =
            Some("give [xmin, xmax, ymin, ymax, zmin, zmax] with each min below its max".into());
        f.push(SpecErrorKind::Invalid, path, format!("= {b:?} is not a box"), hint);
    }
}

fn validate_material(
    f: &mut Findings,
    path: &str,
    m: &MaterialSpec,
    top: bool,
    model: Option<MaterialModel>,
) {
    let at = |k: &str| format!("{path}.{k}");
    if top && m.model.is_none() {
        let hint = Some("add `model = \"elastic\"` (or neo_hookean, metal, sand, foam, paste, snow, plasticine, fluid)".into());
        f.push(SpecErrorKind::MissingKey, "material", "needs a `model`".into(), hint);
    }
    if let Some(e) = m.youngs_modulus {
        f.positive(at("youngs_modulus"), e as f64);
    }
    if let Some(nu) = m.poisson_ratio
        && !(0.0..0.5).contains(&nu)
    {
        let hint = Some(
            if nu >= 0.5 {
                "ν = 0.5 is incompressible, which an explicit solver cannot take; use 0.49 at most"
            } else {
                // Negative (auxetic) ratios are physical, but the models here assume ν ≥ 0.
                "a negative ν (an auxetic material) is not supported; use 0 for a material that \
                 does not bulge sideways, up to 0.49 for a nearly incompressible one"
            }
            .into(),
        );
        f.push(
            SpecErrorKind::OutOfRange,
            at("poisson_ratio"),
            format!("= {nu} is out of range (allowed 0 ≤ ν < 0.5)"),
            hint,
        );
    }
    if let Some(rho) = m.density {
        f.positive(at("density"), rho as f64);
    }
    if let Some(model) = model {
        let allowed = model.parameters();
        for (key, value) in m.model_keys() {
            if !allowed.contains(&key) {
                let hint = Some(if allowed.is_empty() {
                    format!(
                        "model `{}` has no parameters besides E, ν and density; remove it",
                        model.name()
                    )
                } else {
                    format!(
                        "model `{}` reads {}; remove it or change the model",
                        model.name(),
                        allowed.join(", ")
                    )
                });
                f.push(
                    SpecErrorKind::Invalid,
                    at(key),
                    format!("is not used by model `{}`", model.name()),
                    hint,
                );
                continue;
            }
            let bad = match key {
                "yield_stress" if model == MaterialModel::Plasticine => !(value > 0.0),
                "friction_angle_deg" => !(0.0..90.0).contains(&value),
                "critical_compression" | "critical_stretch" => !(value > 0.0 && value < 1.0),
                "flow_index" | "bulk_modulus" => !(value > 0.0),
                "gamma" => !(value >= 1.0),
                _ => !(value >= 0.0),
            };
            if bad || !value.is_finite() {
                let allowed = match key {
                    "yield_stress" if model == MaterialModel::Plasticine => {
                        "greater than 0 (a zero yield stress would disable softening and fracture)"
                    }
                    "friction_angle_deg" => "0 ≤ φ < 90 degrees",
                    "critical_compression" | "critical_stretch" => "between 0 and 1",
                    "flow_index" | "bulk_modulus" => "greater than 0",
                    "gamma" => "at least 1",
                    _ => "0 or more",
                };
                f.push(
                    SpecErrorKind::OutOfRange,
                    at(key),
                    format!("= {value} is out of range (allowed {allowed})"),
                    None,
                );
            }
        }
    }
    let region_keys = [
        ("center", m.center.is_some()),
        ("half_size", m.half_size.is_some()),
        ("radius", m.radius.is_some()),
        ("frame", m.frame.is_some()),
        ("velocity", m.velocity.is_some()),
        ("angular_velocity", m.angular_velocity.is_some()),
    ];
    if top {
        for (key, set) in region_keys {
            if set {
                let hint = Some(if key.ends_with("velocity") {
                    format!(
                        "`scene.{key}` sets the whole selection's initial motion; put it in a \
                         `[[material.region]]` to move a part"
                    )
                } else {
                    "put it in a `[[material.region]]`".into()
                });
                f.push(
                    SpecErrorKind::Invalid,
                    at(key),
                    "belongs to a region, not to [material]".into(),
                    hint,
                );
            }
        }
    } else {
        if !m.region.is_empty() {
            f.push(SpecErrorKind::Invalid, at("region"), "regions cannot be nested".into(), None);
        }
        if m.center.is_none() {
            f.push(SpecErrorKind::MissingKey, path, "needs a `center`".into(), None);
        }
        match (m.half_size, m.radius) {
            (Some(_), Some(_)) => {
                let hint = Some("give `half_size` for a box or `radius` for a sphere".into());
                f.push(
                    SpecErrorKind::Invalid,
                    at("radius"),
                    "is given together with `half_size`".into(),
                    hint,
                );
            }
            (None, None) => {
                let hint = Some(
                    "give `half_size = [hx, hy, hz]` for a box or `radius` for a sphere".into(),
                );
                f.push(SpecErrorKind::MissingKey, path, "needs a shape".into(), hint);
            }
            (Some(h), None) => {
                for (k, v) in h.iter().enumerate() {
                    f.positive(format!("{path}.half_size[{k}]"), *v as f64);
                }
            }
            (None, Some(r)) => f.positive(at("radius"), r as f64),
        }
        if let Some(c) = m.center {
            f.finite3(at("center"), c);
        }
        for (key, v) in [("velocity", m.velocity), ("angular_velocity", m.angular_velocity)] {
            if let Some(v) = v {
                f.finite3(at(key), v);
            }
        }
    }
}

/// A simulation-space region must overlap the domain, or it selects nothing.
fn validate_region_placement(f: &mut Findings, i: usize, m: &MaterialSpec, domain: f32) {
    if m.frame.unwrap_or_default() != super::physics::SpaceFrame::Sim {
        return;
    }
    let (Some(c), Some(ext)) = (m.center, m.half_size.or(m.radius.map(|r| [r; 3]))) else { return };
    let outside = (0..3).any(|k| c[k] + ext[k] < 0.0 || c[k] - ext[k] > domain);
    if outside {
        let msg = format!("= {c:?} puts the region outside the simulation domain [0, {domain}]³");
        let hint = Some(
            "regions are in simulation space unless `frame = \"world\"` or `\"bounds\"`".into(),
        );
        f.push(SpecErrorKind::OutOfRange, format!("material.region[{i}].center"), msg, hint);
    }
}

fn validate_simulation(f: &mut Findings, s: &super::physics::SimulationSection) {
    f.range("simulation.grid_resolution", s.grid_resolution, 8, 1024);
    f.positive("simulation.domain_size", s.domain_size as f64);
    if let Some(frame_dt) = s.frame_dt {
        f.positive("simulation.frame_dt", frame_dt);
    }
    if let TimeStep::Seconds(dt) = s.substep_dt {
        f.positive("simulation.substep_dt", dt);
        if let Some(frame_dt) = s.frame_dt
            && dt > frame_dt
        {
            let msg = format!("= {dt} is longer than frame_dt = {frame_dt}");
            f.push(SpecErrorKind::Invalid, "simulation.substep_dt", msg, None);
        }
    }
    f.finite3("simulation.gravity", s.gravity);
    if !(s.grid_velocity_damping > 0.0 && s.grid_velocity_damping <= 1.0) {
        let msg = format!(
            "= {} is out of range (allowed greater than 0 and at most 1; 1 is no damping)",
            s.grid_velocity_damping
        );
        f.push(SpecErrorKind::OutOfRange, "simulation.grid_velocity_damping", msg, None);
    }
    let r = s.rpic_damping;
    if !(r == -1.0 || (0.0..=1.0).contains(&r)) {
        let msg = format!("= {r} is out of range (allowed 0..=1, or -1 for PIC)");
        f.push(SpecErrorKind::OutOfRange, "simulation.rpic_damping", msg, None);
    }
    if !(s.cfl > 0.0 && s.cfl <= 1.0) {
        let msg = format!("= {} is out of range (allowed greater than 0 and at most 1)", s.cfl);
        f.push(SpecErrorKind::OutOfRange, "simulation.cfl", msg, None);
    }
    f.range("simulation.walls", s.walls, 0, s.grid_resolution / 4);
    f.range("simulation.checkpoint_every", s.checkpoint_every, 1, 100_000);
}

fn validate_boundary(f: &mut Findings, path: &str, b: &BoundarySpec) {
    let at = |k: &str| format!("{path}.{k}");
    let (required, optional) = b.kind.keys();
    let set = b.set_keys();
    for key in required {
        if !set.contains(key) {
            let msg = format!("needs `{key}` for kind `{}`", b.kind.name());
            f.push(SpecErrorKind::MissingKey, path, msg, None);
        }
    }
    for key in &set {
        if !required.contains(key) && !optional.contains(key) {
            let accepted: Vec<&str> = required.iter().chain(optional).copied().collect();
            let hint = Some(format!("kind `{}` reads {}", b.kind.name(), accepted.join(", ")));
            f.push(
                SpecErrorKind::Invalid,
                at(key),
                format!("is not used by kind `{}`", b.kind.name()),
                hint,
            );
        }
    }
    if let Some(end) = b.end_time
        && !(end > b.start_time)
    {
        let msg = format!("= {end} is not after start_time = {}", b.start_time);
        f.push(SpecErrorKind::Invalid, at("end_time"), msg, None);
    }
    if !(b.start_time >= 0.0 && b.start_time.is_finite()) {
        f.push(
            SpecErrorKind::OutOfRange,
            at("start_time"),
            format!("= {} must be a time ≥ 0", b.start_time),
            None,
        );
    }
    match (b.surface, b.friction) {
        (Some(SurfaceKind::Friction), None) => {
            let hint = Some("add `friction = 0.3` (the Coulomb coefficient μ)".into());
            f.push(
                SpecErrorKind::MissingKey,
                path,
                "has surface = \"friction\" but no `friction`".into(),
                hint,
            );
        }
        (s, Some(mu)) => {
            if s != Some(SurfaceKind::Friction) {
                let hint =
                    Some("set `surface = \"friction\"` to use a friction coefficient".into());
                f.push(
                    SpecErrorKind::Invalid,
                    at("friction"),
                    "is only read with surface = \"friction\"".into(),
                    hint,
                );
            }
            if !(mu >= 0.0 && mu.is_finite()) {
                f.push(
                    SpecErrorKind::OutOfRange,
                    at("friction"),
                    format!("= {mu} is out of range (allowed 0 or more)"),
                    None,
                );
            }
        }
        _ => {}
    }
    if let Some(n) = b.normal {
        f.nonzero3(at("normal"), n);
    }
    if b.kind == BoundaryKind::Impulse {
        match (b.force, b.delta_v) {
            (None, None) => {
                let hint = Some(
                    "give `delta_v = [vx, vy, vz]`, the velocity change in m/s, or PhysGaussian's \
                     `force`, in N per particle"
                        .into(),
                );
                let msg = "needs `delta_v` or `force` for kind `impulse`".into();
                f.push(SpecErrorKind::MissingKey, path, msg, hint);
            }
            (Some(_), Some(_)) => {
                let hint =
                    Some("keep `delta_v` (m/s) or `force` (N per particle), not both".into());
                let msg = "is given together with `force`; an impulse has one size".into();
                f.push(SpecErrorKind::Invalid, at("delta_v"), msg, hint);
            }
            _ => {}
        }
    }
    for (key, v) in
        [("center", b.center), ("velocity", b.velocity), ("force", b.force), ("delta_v", b.delta_v)]
    {
        if let Some(v) = v {
            f.finite3(at(key), v);
        }
    }
    if let Some(h) = b.half_size {
        for (k, v) in h.iter().enumerate() {
            f.positive(format!("{path}.half_size[{k}]"), *v as f64);
        }
    }
    for (key, v) in [("radius", b.radius), ("half_height", b.half_height)] {
        if let Some(v) = v {
            f.positive(at(key), v as f64);
        }
    }
    if let Some(n) = b.layers {
        f.range(at("layers"), n, 1, 100_000);
    }
    if let Some(n) = b.substeps {
        f.range(at("substeps"), n, 1, 100_000_000);
    }
    if let Some(t) = b.thickness {
        f.range(at("thickness"), t, 1, 64);
    }
    if b.reset == Some(true) && b.end_time.is_none() {
        let hint = Some("give the cuboid an `end_time`; the reset follows it".into());
        f.push(
            SpecErrorKind::MissingKey,
            path,
            "has `reset = true` but no `end_time`".into(),
            hint,
        );
    }
    if b.kind == BoundaryKind::Release
        && let (Some(a), Some(z)) = (b.start_position, b.end_position)
        && !(z > a)
    {
        f.push(
            SpecErrorKind::Invalid,
            at("end_position"),
            format!("= {z} is not beyond start_position = {a}"),
            None,
        );
    }
}

#[cfg(test)]
mod tests {
    use crate::spec::errors::SpecErrorKind;
    use crate::spec::parse;
    use crate::spec::physics::TimeStep;

    const HEAD: &str = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n";

    fn errors(body: &str) -> String {
        parse(&format!("{HEAD}{body}"), "job.toml").unwrap_err().to_string()
    }

    #[test]
    fn material_constants_are_range_checked_with_locations() {
        let e = errors("[material]\nmodel = \"elastic\"\nE = -1.0\nnu = 0.5\n");
        assert!(
            e.contains("`material.youngs_modulus` = -1 is out of range")
                && e.contains("job.toml:7:5"),
            "{e}"
        );
        assert!(e.contains("`material.poisson_ratio` = 0.5 is out of range (allowed 0 ≤ ν < 0.5) at job.toml:8:6"), "{e}");
        assert!(e.contains("use 0.49 at most"), "{e}");
    }

    #[test]
    fn model_parameters_must_belong_to_the_model() {
        let e = errors("[material]\nmodel = \"elastic\"\nfriction_angle_deg = 30.0\n");
        assert!(e.contains("`material.friction_angle_deg` is not used by model `elastic`"), "{e}");
        let e = errors("[material]\nmodel = \"plasticine\"\nyield_stress = 0.0\n");
        assert!(e.contains("would disable softening"), "{e}");
        let spec =
            parse(&format!("{HEAD}[material]\nmodel = \"sand\"\nfriction_angle_deg = 35.0\n"), "j")
                .unwrap();
        assert_eq!(spec.material.unwrap().friction_angle_deg, Some(35.0));
    }

    #[test]
    fn regions_need_a_shape_inside_the_domain() {
        let e = errors(
            "[material]\nmodel = \"elastic\"\n[[material.region]]\ncenter = [9.0, 9.0, 9.0]\nradius = 0.5\n",
        );
        assert!(
            e.contains("`material.region[0].center` = [9.0, 9.0, 9.0] puts the region outside"),
            "{e}"
        );
        let e = errors(
            "[material]\nmodel = \"elastic\"\n[[material.region]]\ncenter = [1.0, 1.0, 1.0]\n",
        );
        assert!(e.contains("`material.region[0]` needs a shape"), "{e}");
        let e = errors("[material]\nmodel = \"elastic\"\ncenter = [1.0, 1.0, 1.0]\n");
        assert!(e.contains("belongs to a region"), "{e}");
        let ok = format!(
            "{HEAD}[material]\nmodel = \"elastic\"\n[[material.region]]\ncenter = [1.0, 1.0, 1.0]\nhalf_size = [0.2, 0.2, 0.2]\nmodel = \"metal\"\nyield_stress = 1e4\n"
        );
        assert!(parse(&ok, "j").is_ok());
    }

    #[test]
    fn region_motion_is_finite_and_belongs_to_a_region() {
        let region = "[material]\nmodel = \"elastic\"\n[[material.region]]\n\
                      center = [1.0, 1.0, 1.0]\nradius = 0.2\n";
        let e = errors(&format!("{region}velocity = [1.0, nan, 0.0]\n"));
        assert!(
            e.contains("`material.region[0].velocity` must hold finite numbers at job.toml:10:"),
            "{e}"
        );
        let e = errors(&format!("{region}angular_velocity = [0.0, 0.0, inf]\n"));
        assert!(e.contains("`material.region[0].angular_velocity` must hold finite"), "{e}");
        let e = errors("[material]\nmodel = \"elastic\"\nvelocity = [1.0, 0.0, 0.0]\n");
        assert!(e.contains("`material.velocity` belongs to a region"), "{e}");
        assert!(e.contains("`scene.velocity` sets the whole selection's initial motion"), "{e}");
        let e = errors(&format!("{region}angular_velocty = [0.0, 0.0, 1.0]\n"));
        assert!(e.contains("did you mean `angular_velocity`?"), "{e}");
        let ok = format!("{HEAD}{region}velocity = [1.0, 0.0, 2.0]\n");
        assert!(parse(&ok, "j").is_ok());
    }

    #[test]
    fn boundaries_are_checked_against_their_kind() {
        let e = errors(
            "[material]\nmodel = \"elastic\"\n[[boundary]]\nkind = \"surface\"\npoint = [0.0, 0.0, 0.5]\n",
        );
        assert!(e.contains("`boundary[0]` needs `normal` for kind `surface`"), "{e}");
        let e = errors(
            "[material]\nmodel = \"elastic\"\n[[boundary]]\nkind = \"walls\"\nradius = 1.0\n",
        );
        assert!(e.contains("`boundary[0].radius` is not used by kind `walls`"), "{e}");
        let e = errors(
            "[material]\nmodel = \"elastic\"\n[[boundary]]\nkind = \"surface\"\npoint = [0,0,0]\nnormal = [0,0,1]\nsurface = \"friction\"\n",
        );
        assert!(e.contains("no `friction`"), "{e}");
        let e = errors("[material]\nmodel = \"elastic\"\n[[boundary]]\nkind = \"surfce\"\n");
        assert!(e.contains("did you mean `surface`?"), "{e}");
    }

    #[test]
    fn ground_keys_are_checked_with_locations() {
        let e = errors("[render.ground]\ncolors = [[0.5, 0.5, 0.5], [0.0, 1.5, 0.0]]\n");
        assert!(
            e.contains("`render.ground.colors[1]` = [0.0, 1.5, 0.0] is out of range")
                && e.contains("job.toml:6:"),
            "{e}"
        );
        let e = errors("[render.ground]\ntile_size = 0.0\nsplats_per_tile = 0\n");
        assert!(e.contains("`render.ground.tile_size` = 0 is out of range"), "{e}");
        assert!(e.contains("greater than 0) at job.toml:6:13"), "{e}");
        assert!(e.contains("`render.ground.splats_per_tile` = 0 is out of range (allowed 1..=32)"));
        let e = errors("[render.ground]\nextent = [1.0, 0.5, 0.0, 2.0]\n");
        assert!(e.contains("`render.ground.extent` = [1.0, 0.5, 0.0, 2.0] is not a rectangle"));
        let e = errors("[render.ground]\ntile_size = 0.001\n");
        assert!(e.contains("`render.ground.tile_size` gives about 2"), "{e}");
        assert!(e.contains("use larger tiles"), "{e}");
        let e = errors("[render.ground]\ntile_sise = 0.2\n");
        assert!(e.contains("unknown key `tile_sise` in [render.ground]"), "{e}");
        assert!(e.contains("did you mean `tile_size`?"), "{e}");
    }

    #[test]
    fn physics_sections_need_a_material() {
        let e = errors("[simulation]\ngrid_resolution = 32\n");
        assert!(e.contains("[simulation] has no effect without [material]"), "{e}");
    }

    #[test]
    fn substep_dt_is_a_number_or_auto() {
        let spec = parse(
            &format!("{HEAD}[material]\nmodel = \"elastic\"\n[simulation]\nsubstep_dt = 2e-4\n"),
            "j",
        )
        .unwrap();
        assert_eq!(spec.simulation.unwrap().substep_dt, TimeStep::Seconds(2e-4));
        let spec = parse(
            &format!(
                "{HEAD}[material]\nmodel = \"elastic\"\n[simulation]\nsubstep_dt = \"auto\"\n"
            ),
            "j",
        )
        .unwrap();
        assert_eq!(spec.simulation.unwrap().substep_dt, TimeStep::Auto);
        let errs = parse(
            &format!(
                "{HEAD}[material]\nmodel = \"elastic\"\n[simulation]\nsubstep_dt = \"fast\"\n"
            ),
            "j",
        )
        .unwrap_err();
        assert_eq!(errs.first_kind(), Some(SpecErrorKind::WrongType), "{errs}");
        assert!(errs.to_string().contains("\"auto\""), "{errs}");
        let e = errors(
            "[material]\nmodel = \"elastic\"\n[simulation]\nsubstep_dt = 0.1\nframe_dt = 0.01\n",
        );
        assert!(e.contains("longer than frame_dt"), "{e}");
    }

    #[test]
    fn physics_spec_round_trips_through_toml() {
        let text = format!(
            "{HEAD}up_axis = \"-y\"\nrotations = [{{axis = 0, degrees = 90.0}}]\nsim_region = [0,1,0,1,0,1]\n\
             [material]\nmodel = \"metal\"\nyield_stress = 1e4\n[[material.region]]\ncenter = [1,1,1]\nradius = 0.2\nmodel = \"elastic\"\n\
             [simulation]\nsubstep_dt = 1e-4\n[[boundary]]\nkind = \"sphere\"\ncenter = [1,1,0.3]\nradius = 0.2\nsurface = \"sticky\"\n"
        );
        let spec = parse(&text, "j").unwrap();
        let again = parse(&toml::to_string(&spec).unwrap(), "resolved").unwrap();
        assert_eq!(spec, again);
    }
}
