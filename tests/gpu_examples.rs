//! Every example job (`jobs/*.toml`) runs with the GPU backend on lavapipe (simulation and
//! rendering) at preview size, two frames each, and its frames equal the CPU renderer's on the
//! same simulation to within 2 levels of 255. Examples whose input files are not on this machine (the shared captures) are left out
//! and named; at least the self-contained ones must run.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .args(args)
        .output()
        .expect("the physsplat binary runs")
}

fn frames(dir: &Path) -> Vec<(PathBuf, image::RgbaImage)> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    paths.sort();
    paths.into_iter().map(|p| (p.clone(), image::open(&p).unwrap().to_rgba8())).collect()
}

/// The scene file a job names, when it names one.
fn scene_path(job: &Path) -> Option<PathBuf> {
    let spec: toml::Value = toml::from_str(&std::fs::read_to_string(job).unwrap()).unwrap();
    let path = spec.get("scene")?.get("path")?.as_str()?;
    Some(job.parent().unwrap().join(path))
}

#[test]
fn every_example_renders_on_lavapipe_as_on_the_cpu() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    let mut jobs: Vec<PathBuf> = std::fs::read_dir(repo.join("jobs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    jobs.sort();
    let (mut ran, mut left_out) = (0, Vec::new());
    for job in &jobs {
        if scene_path(job).is_some_and(|p| !p.exists()) {
            left_out.push(job.display().to_string());
            continue;
        }
        let spec = job.to_str().unwrap();
        let common = ["--preview", "--set", "output.frames=2", "--set", "output.video=false"];
        let keep = ["--set", "output.keep_frames=true", "--out", out];
        let gpu = run(&[&["run", spec, "--backend", "gpu"][..], &common, &keep].concat());
        let stderr = String::from_utf8_lossy(&gpu.stderr);
        assert_eq!(gpu.status.code(), Some(0), "{spec} on the GPU: {stderr}");
        let dir = PathBuf::from(String::from_utf8_lossy(&gpu.stdout).trim());
        let on_gpu = frames(&dir);
        assert_eq!(on_gpu.len(), 2, "{spec}: frames in {}", dir.display());
        let cpu =
            run(&[&["render", spec, "--backend", "cpu", "--fresh"][..], &common, &keep].concat());
        assert_eq!(
            cpu.status.code(),
            Some(0),
            "{spec} on the CPU: {}",
            String::from_utf8_lossy(&cpu.stderr)
        );
        for ((path, a), (_, b)) in on_gpu.iter().zip(&frames(&dir)) {
            let worst = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).max();
            assert!(worst <= Some(2), "{}: a channel differs by {worst:?} levels", path.display());
        }
        ran += 1;
    }
    println!("ran {ran} examples; left out for missing inputs: {left_out:?}");
    assert!(ran >= jobs.len() - 2, "only {ran} of {} examples ran ({left_out:?})", jobs.len());
}
