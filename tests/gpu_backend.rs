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
    job_text_in(dir, JOB)
}

fn job_text_in(dir: &Path, text: &str) -> String {
    let p = dir.join("job.toml");
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

/// [`JOB`] with more frames and a checkpoint every second one, for interrupting.
fn long_job() -> String {
    JOB.replace("frames = 4", "frames = 10")
        .replace("grid_resolution = 24", "grid_resolution = 24\ncheckpoint_every = 2")
}

fn manifest(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("out/gpu/manifest.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn frames(dir: &Path) -> Vec<image::RgbaImage> {
    let count = std::fs::read_dir(dir.join("out/gpu/frames")).map_or(0, |d| {
        d.filter(|e| e.as_ref().is_ok_and(|e| e.path().extension().is_some_and(|x| x == "png")))
            .count()
    });
    (0..count)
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

/// State checkpoints in the job's `sim/`.
fn states(dir: &Path) -> usize {
    std::fs::read_dir(dir.join("out/gpu/sim")).map_or(0, |d| {
        d.filter(|e| {
            e.as_ref().is_ok_and(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                name.starts_with("state-") && name.ends_with(".mcap")
            })
        })
        .count()
    })
}

/// Runs `simulate` on `backend` and kills it (SIGKILL) `ms` after it wrote a new checkpoint.
fn kill_after_a_checkpoint(dir: &Path, spec: &str, backend: &str, ms: u64) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .args(["simulate", spec, "--backend", backend])
        .current_dir(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let before = states(dir);
    let start = std::time::Instant::now();
    while states(dir) <= before
        && child.try_wait().unwrap().is_none()
        && start.elapsed() < std::time::Duration::from_secs(120)
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(ms));
    let _ = child.kill();
    let _ = child.wait();
}

fn simulate_frames(dir: &Path, backend: &str, job: &str) -> Vec<image::RgbaImage> {
    let spec = job_text_in(dir, job);
    let out = run(dir, "llvmpipe", &["run", &spec, "--backend", backend, "--fresh"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let sim = &manifest(dir)["stages"]["simulate"];
    assert_eq!(sim["backend"], backend, "{sim}");
    frames(dir)
}

#[test]
fn a_job_simulated_on_lavapipe_looks_as_simulated_on_the_cpu() {
    let tmp = tempfile::tempdir().unwrap();
    let cpu = simulate_frames(tmp.path(), "cpu", JOB);
    let gpu = simulate_frames(tmp.path(), "gpu", JOB);
    assert_eq!(gpu.len(), 4);
    assert!(
        manifest(tmp.path())["stages"]["simulate"]["device"]
            .as_str()
            .unwrap_or_default()
            .contains("llvmpipe")
    );
    for (k, (a, b)) in cpu.iter().zip(&gpu).enumerate() {
        let worst = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).max();
        assert!(worst <= Some(2), "frame {k}: a channel differs by {worst:?} levels of 255");
    }
}

#[test]
fn sigkill_during_a_gpu_simulation_then_resume_gives_identical_frames() {
    let reference = tempfile::tempdir().unwrap();
    let started = std::time::Instant::now();
    let want = simulate_frames(reference.path(), "gpu", &long_job());
    println!("an uninterrupted run took {:?}", started.elapsed());
    assert_eq!(want.len(), 10);
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_text_in(tmp.path(), &long_job());
    // Each run is killed a moment after it wrote a checkpoint, mid-way to the next one.
    for round in 0..3u64 {
        kill_after_a_checkpoint(tmp.path(), &spec, "gpu", 50 + 120 * round);
    }
    assert!(states(tmp.path()) > 0, "no checkpoint was written before the kills");
    let out = run(tmp.path(), "llvmpipe", &["run", &spec, "--backend", "gpu"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("resuming from the checkpoint"), "{}", stderr(&out));
    let got = frames(tmp.path());
    for (k, (a, b)) in want.iter().zip(&got).enumerate() {
        assert!(a == b, "frame {k} differs after resuming on the GPU");
    }
}

#[test]
fn a_cpu_checkpoint_resumes_on_the_gpu_as_a_logged_change_of_backend() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_text_in(tmp.path(), &long_job());
    kill_after_a_checkpoint(tmp.path(), &spec, "cpu", 0);
    assert!(states(tmp.path()) > 0, "no checkpoint was written before the kill");
    let out = run(tmp.path(), "llvmpipe", &["run", &spec, "--backend", "gpu"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let err = stderr(&out);
    // Killed right after its first checkpoint, the CPU run had most frames still to go.
    assert!(err.contains("resuming from the checkpoint"), "{err}");
    assert!(err.contains("change of backend"), "{err}");
    assert!(err.contains("written on cpu"), "{err}");
    assert_eq!(frames(tmp.path()).len(), 10);
}
