//! `physsplat bench`: performance figures printed as a table.

use std::time::Instant;

use super::args::{BenchRenderArgs, BenchSimArgs};
use super::exit::{Exit, Failure, WithExit};
use super::render_scene::parse_axis;
use crate::job::inputs::fitting_radius;
use crate::physics::fast::falling_cube;
use crate::physics::solver::{Workspace, step};
use crate::physics::{Particles, PlasticState};
use crate::render::camera_path::{Orbit, OrbitBasis};
use crate::render::{CpuRenderer, RenderOptions, Renderer, SceneSplats};
use crate::scene::{load, procedural, repair};

pub fn bench_render(args: &BenchRenderArgs) -> Result<(), Failure> {
    let up = parse_axis(&args.up).ok_or_else(|| {
        Failure::spec(anyhow::anyhow!("--up {}: expected x, y, z, -x, -y or -z", args.up))
    })?;
    if args.repeats == 0 || args.width == 0 || args.height == 0 {
        return Err(Failure::spec(anyhow::anyhow!(
            "--repeats, --width and --height must be positive"
        )));
    }
    let load_start = Instant::now();
    let (mut scene, source) = match &args.scene {
        Some(path) => (load::load_scene(path).exit(Exit::BadInput)?, path.display().to_string()),
        None => {
            let kind = args.builtin.into();
            let name =
                format!("built-in {} ({} Gaussians)", procedural::Builtin::name(&kind), args.count);
            (procedural::generate(kind, args.count, 3, 0), name)
        }
    };
    repair::drop_invalid(&mut scene);
    let Some(bounds) = scene.bounds() else {
        return Err(Failure::input(anyhow::anyhow!("{source} has no usable Gaussians")));
    };
    let load_secs = load_start.elapsed().as_secs_f64();
    let splats = SceneSplats::new(&scene);
    let input = splats.input();
    let fov = 45.0;
    let orbit = Orbit {
        center: bounds.center(),
        up,
        radius: fitting_radius(bounds, fov, args.width, args.height),
        azimuth_deg: 0.0,
        elevation_deg: 20.0,
        delta_azimuth_deg: 360.0 / args.repeats as f32,
        delta_elevation_deg: 0.0,
        delta_radius: 0.0,
        fov_y_deg: fov,
        width: args.width,
        height: args.height,
        basis: OrbitBasis::Axis,
    };
    let options = RenderOptions::default();
    let mut renderer = CpuRenderer;
    renderer.render(&input, &orbit.camera_at(0), &options)?;
    let mut times = Vec::new();
    let mut pairs = 0;
    for k in 0..args.repeats {
        let start = Instant::now();
        let (_, stats) = renderer.render(&input, &orbit.camera_at(k), &options)?;
        times.push(start.elapsed().as_secs_f64());
        pairs = pairs.max(stats.tile_gaussian_pairs);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!("scene      {source}");
    println!("gaussians  {} (SH degree {})", scene.len(), scene.sh_degree);
    println!("image      {}x{}", args.width, args.height);
    println!("backend    {} ({})", renderer.info().backend, renderer.info().device);
    println!("load       {load_secs:.3} s");
    println!(
        "frame      median {median:.3} s  min {:.3} s  max {:.3} s  ({} frames)",
        times[0],
        times[times.len() - 1],
        times.len()
    );
    println!("fps        {:.2}", 1.0 / median);
    println!("tile pairs {pairs} (most in one frame)");
    Ok(())
}

/// The peers' printed end state after 20 + 3 × 100 substeps of the 32³ cube on a 64³ grid.
const PEER_STATE: (usize, usize, u64, [f64; 3]) = (32, 64, 320, [0.132326, 0.038383, -1.68932]);

pub fn bench_sim(args: &BenchSimArgs) -> Result<(), Failure> {
    if args.repeats == 0 || args.substeps == Some(0) {
        return Err(Failure::spec(anyhow::anyhow!("--repeats and --substeps must be positive")));
    }
    println!(
        "bench sim: fixed-corotated cube, 8 particles/cell, E 1e5, nu 0.3, rho 1000, dt 1e-4, \
         v0 -3 m/s, g -9.8, walls 3 nodes; threads {}",
        rayon::current_num_threads()
    );
    println!(
        "{:>8} {:>5} {:>6} {:>6} {:>4} {:>11} {:>11} {:>11} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "N",
        "grid",
        "warmup",
        "window",
        "reps",
        "median/s",
        "min/s",
        "max/s",
        "ns/p-sub",
        "B/part",
        "sorts(%t)",
        "mean_z",
        "min_z",
        "mean_vz"
    );
    for &(m, n_grid) in &args.sizes {
        let (mut state, params) = falling_cube(m, n_grid);
        let dx = params.grid.dx;
        // The peers' fit rule: the cube must clear the walls with two cells to spare.
        if m as f32 * 0.5 * dx > 1.0 - 2.0 * 5.0 * dx {
            return Err(Failure::spec(anyhow::anyhow!(
                "a cube of {m}³ particles at 8 per cell does not fit a {n_grid}³ grid"
            )));
        }
        let n = state.particles.len();
        let (warmup, window) = match n {
            0..=32_768 => (20, 100),
            32_769..=125_000 => (10, 30),
            _ => (5, 10),
        };
        let warmup = args.warmup.unwrap_or(warmup);
        let window = args.substeps.unwrap_or(window);
        let mut work = Workspace::new(&params);
        for _ in 0..warmup {
            step(&mut state, &params, &mut work);
        }
        let mut rates = Vec::new();
        let (sorts0, sort_seconds0, timed) = (work.sorts, work.sort_seconds, Instant::now());
        for _ in 0..args.repeats {
            let start = Instant::now();
            for _ in 0..window {
                step(&mut state, &params, &mut work);
            }
            rates.push(n as f64 * window as f64 / start.elapsed().as_secs_f64());
        }
        let timed = timed.elapsed().as_secs_f64();
        let sort_share = (work.sort_seconds - sort_seconds0) / timed;
        let mut sorted = rates.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let bytes = particle_bytes(&state.particles) + work.bytes();
        let p = &state.particles;
        let mean = |it: &mut dyn Iterator<Item = f32>| it.map(f64::from).sum::<f64>() / n as f64;
        let mean_z = mean(&mut p.x.iter().map(|x| x.z));
        let min_z = p.x.iter().map(|x| x.z).fold(f32::INFINITY, f32::min) as f64;
        let mean_vz = mean(&mut p.v.iter().map(|v| v.z));
        println!(
            "{:>8} {:>4}³ {:>6} {:>6} {:>4} {:>11.4e} {:>11.4e} {:>11.4e} {:>9.1} {:>9.1} {:>9} \
             {:>9.6} {:>9.6} {:>9.5}",
            n,
            n_grid,
            warmup,
            window,
            args.repeats,
            median,
            sorted[0],
            sorted[sorted.len() - 1],
            1e9 / median,
            bytes as f64 / n as f64,
            format!("{}({:.1})", work.sorts - sorts0, 100.0 * sort_share),
            mean_z,
            min_z,
            mean_vz
        );
        let (pm, pg, steps, want) = PEER_STATE;
        if (m, n_grid, state.substep) == (pm, pg, steps) {
            let got = [mean_z, min_z, mean_vz];
            let ok = got.iter().zip(want).all(|(g, w)| ((g - w) / w).abs() < 1e-3);
            println!(
                "         end state vs the peers' {want:?} after {steps} substeps: {}",
                if ok { "agrees to 3 digits" } else { "DIFFERS" }
            );
        }
    }
    Ok(())
}

/// Bytes of particle state held (capacities).
fn particle_bytes(p: &Particles) -> usize {
    use std::mem::size_of;
    p.x.capacity() * size_of::<glam::Vec3>()
        + p.v.capacity() * size_of::<glam::Vec3>()
        + p.c.capacity() * size_of::<glam::Mat3>()
        + p.f.capacity() * size_of::<glam::Mat3>()
        + p.plastic.capacity() * size_of::<PlasticState>()
        + (p.volume0.capacity() + p.mass.capacity()) * size_of::<f32>()
        + (p.material.capacity() + p.id.capacity()) * size_of::<u32>()
}
