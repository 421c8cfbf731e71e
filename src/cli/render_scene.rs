//! `physsplat render-scene`: one view of a scene file to a PNG.

use std::path::Path;

use glam::Vec3;

use super::args::RenderSceneArgs;
use super::exit::{Exit, Failure, WithExit};
use crate::atomic_file;
use crate::job::inputs::fitting_radius;
use crate::render::camera_path::{CameraPath, Orbit, OrbitBasis};
use crate::render::{RenderOptions, SceneSplats};
use crate::scene::{load, procedural, repair};

pub fn render_scene(args: &RenderSceneArgs) -> Result<(), Failure> {
    let up = parse_axis(&args.up).ok_or_else(|| {
        Failure::spec(anyhow::anyhow!("--up {}: expected x, y, z, -x, -y or -z", args.up))
    })?;
    if args.width == 0 || args.height == 0 || args.width > 16384 || args.height > 16384 {
        return Err(Failure::spec(anyhow::anyhow!("--width and --height must be in 1..=16384")));
    }
    if !(args.fov > 0.0 && args.fov < 180.0) {
        return Err(Failure::spec(anyhow::anyhow!("--fov must be between 0 and 180 degrees")));
    }
    if let Some(r) = args.radius
        && !(r > 0.0 && r.is_finite())
    {
        return Err(Failure::spec(anyhow::anyhow!(
            "--radius {r}: the camera's distance from the scene's centre must be a number > 0"
        )));
    }
    check_output(&args.out)?;
    let (mut scene, source) = match (&args.scene, args.builtin) {
        (Some(path), _) => {
            (load::load_scene(path).exit(Exit::BadInput)?, path.display().to_string())
        }
        (None, Some(b)) => {
            let kind = b.into();
            (procedural::generate(kind, args.count, 3, 0), format!("built-in {}", kind.name()))
        }
        (None, None) => {
            return Err(Failure::spec(anyhow::anyhow!("give a scene file or --builtin")));
        }
    };
    let report = repair::drop_invalid(&mut scene);
    if !report.is_clean() {
        tracing::warn!("{source}: {report}");
    }
    let Some(bounds) = scene.bounds() else {
        return Err(Failure::input(anyhow::anyhow!("{source} has no usable Gaussians")));
    };
    let orbit = Orbit {
        center: bounds.center(),
        up,
        radius: args
            .radius
            .unwrap_or_else(|| fitting_radius(bounds, args.fov, args.width, args.height)),
        azimuth_deg: args.azimuth,
        elevation_deg: args.elevation.clamp(-89.0, 89.0),
        delta_azimuth_deg: 0.0,
        delta_elevation_deg: 0.0,
        delta_radius: 0.0,
        fov_y_deg: args.fov,
        width: args.width,
        height: args.height,
        basis: OrbitBasis::Axis,
    };
    let camera = CameraPath::Orbit(orbit).camera_at(0, 1, 1.0);
    let splats = SceneSplats::new(&scene);
    let input = splats.input();
    let options = RenderOptions {
        background: Vec3::from(args.background),
        filter: args.filter.filter(),
        ..RenderOptions::default()
    };
    let mut renderer = crate::job::backend::renderer(args.backend.into(), args.device)?;
    let start = std::time::Instant::now();
    let (image, _) = renderer.render8(&input, &camera, &options)?;
    tracing::info!(
        "rendered {} Gaussians at {}×{} on {} in {:.3} s",
        scene.len(),
        args.width,
        args.height,
        renderer.info().device,
        start.elapsed().as_secs_f64()
    );
    atomic_file::write(&args.out, &image.encode_png(args.alpha)).map_err(|e| {
        Failure::transient(anyhow::anyhow!("cannot write `{}`: {e}", args.out.display()))
    })?;
    println!("{}", args.out.display());
    Ok(())
}

/// Checks `-o` before rendering: a PNG file name in a folder that exists.
fn check_output(out: &Path) -> Result<(), Failure> {
    if out.is_dir() {
        return Err(Failure::spec(anyhow::anyhow!(
            "-o `{}` is a folder; give the PNG file to write, e.g. `{}`",
            out.display(),
            out.join("view.png").display()
        )));
    }
    let png = out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !png {
        return Err(Failure::spec(anyhow::anyhow!(
            "-o `{}`: render-scene writes PNG images; give a name ending in .png, e.g. `{}`",
            out.display(),
            out.with_extension("png").display()
        )));
    }
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Failure::spec(anyhow::anyhow!(
            "-o `{}`: the folder `{}` does not exist; create it first",
            out.display(),
            dir.display()
        )));
    }
    Ok(())
}

/// A signed axis name (`z`, `-y`, ...) as a unit vector.
pub fn parse_axis(s: &str) -> Option<Vec3> {
    let (sign, axis) = match s.strip_prefix('-') {
        Some(rest) => (-1.0, rest),
        None => (1.0, s.strip_prefix('+').unwrap_or(s)),
    };
    let v = match axis {
        "x" => Vec3::X,
        "y" => Vec3::Y,
        "z" => Vec3::Z,
        _ => return None,
    };
    Some(sign * v)
}
