//! The backend choice through the real binary: `gpu` without a usable adapter exits 76, `auto`
//! falls back to the CPU and records why, and a simulated job rendered on lavapipe gives the
//! CPU's frames to within 8-bit rounding.

use std::path::Path;
use std::process::{Command, Output};

/// A small simulated job: deformed covariances and SH rotations reach the renderer.
const JOB: &str = "[job]\nname = \"gpu\"\n[scene]\nbuiltin = \"ball\"\ncount = 3000\nmargin = 0.3\n\
    [camera]\nwidth = 70\nheight = 45\n[material]\nmodel = \"elastic\"\nE = 2e4\n\
    [simulation]\ngrid_resolution = 24\n[output]\nframes = 4\nfps = 12\nvideo = false\n\
    keep_frames = true\n";

fn run(dir: &Path, adapter: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .env("RUST_LOG", "physsplat=info")
        .env("PHYSSPLAT_ADAPTER", adapter)
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the physsplat binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn job_in(dir: &Path) -> String {
    let p = dir.join("job.toml");
    std::fs::write(&p, JOB).unwrap();
    p.to_str().unwrap().to_string()
}

fn manifest(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("out/gpu/manifest.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn frames(dir: &Path) -> Vec<image::RgbaImage> {
    (0..4)
        .map(|k| image::open(dir.join(format!("out/gpu/frames/{k:05}.png"))).unwrap().to_rgba8())
        .collect()
}

#[test]
fn gpu_without_a_usable_adapter_exits_76_and_auto_falls_back() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let out = run(tmp.path(), "no-such-adapter", &["run", &spec, "--backend", "gpu"]);
    assert_eq!(out.status.code(), Some(76), "{}", stderr(&out));
    assert!(stderr(&out).contains("no-such-adapter matches no adapter"), "{}", stderr(&out));

    let out = run(tmp.path(), "no-such-adapter", &["run", &spec]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("auto: no usable GPU"), "{}", stderr(&out));
    let render = &manifest(tmp.path())["stages"]["render"];
    assert_eq!(render["backend"], "cpu");
    let note = render["backend_note"].as_str().unwrap_or_default();
    assert!(note.contains("auto: no usable GPU"), "{render}");
}

#[test]
fn a_simulated_job_renders_on_lavapipe_as_on_the_cpu() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let out = run(tmp.path(), "", &["run", &spec, "--backend", "cpu"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let cpu = frames(tmp.path());

    let out = run(tmp.path(), "llvmpipe", &["render", &spec, "--backend", "gpu", "--fresh"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let render = &manifest(tmp.path())["stages"]["render"];
    assert_eq!(render["backend"], "gpu", "{render}");
    assert!(render["device"].as_str().unwrap_or_default().contains("llvmpipe"), "{render}");
    let gpu = frames(tmp.path());
    for (k, (a, b)) in cpu.iter().zip(&gpu).enumerate() {
        let worst = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).max();
        assert!(worst <= Some(1), "frame {k}: a channel differs by {worst:?} levels of 255");
    }
}
