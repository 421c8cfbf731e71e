//! The six official PhysGaussian configs, through the real binary: each imports against a
//! stand-in model, the spec it writes passes `validate` as it is, and a frame of it simulates.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use glam::Vec3;
use physsplat::scene::GaussianScene;

const CONFIGS: [&str; 6] = ["ficus", "pillow2sofa", "plane", "tear_bread", "vasedeck", "wolf"];

fn physsplat(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the physsplat binary runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A 3DGS model folder whose Gaussians fill a box that overlaps every official config's
/// simulated area (the trained models they name are not public).
fn stand_in_model(dir: &Path) -> PathBuf {
    let n = 4000;
    // A fixed linear congruential sequence: the same model on every run.
    let mut state = 12345u64;
    let mut uniform = move |lo: f32, hi: f32| {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((state >> 40) as f32 / (1u64 << 24) as f32)
    };
    let positions: Vec<Vec3> = (0..n)
        .map(|_| Vec3::new(uniform(-2.5, 2.5), uniform(-5.2, 1.2), uniform(-2.2, 2.7)))
        .collect();
    let scene = GaussianScene {
        positions,
        normals: Some(vec![Vec3::ZERO; n]),
        sh_degree: 0,
        sh: [0.5, 0.2, -0.3].repeat(n),
        opacity_logits: vec![2.0; n],
        log_scales: vec![Vec3::splat(-3.5); n],
        rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
    };
    let model = dir.join("model");
    let iteration = model.join("point_cloud/iteration_30000");
    std::fs::create_dir_all(&iteration).unwrap();
    std::fs::write(iteration.join("point_cloud.ply"), physsplat::scene::ply::write(&scene))
        .unwrap();
    let cameras = r#"[{"id": 0, "img_name": "00000", "width": 800, "height": 600,
        "position": [0.0, 0.0, 8.0], "rotation": [[1, 0, 0], [0, -1, 0], [0, 0, -1]],
        "fx": 700.0, "fy": 700.0}]"#;
    std::fs::write(model.join("cameras.json"), cameras).unwrap();
    model
}

#[test]
fn every_official_config_imports_validates_and_simulates() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/physgaussian-configs");
    let tmp = tempfile::tempdir().unwrap();
    let model = stand_in_model(tmp.path());
    for name in CONFIGS {
        let config = configs.join(format!("{name}_config.json"));
        let spec = tmp.path().join(format!("{name}.toml"));
        let out = physsplat(
            tmp.path(),
            &["import-physgaussian", config.to_str().unwrap(), model.to_str().unwrap(), "--out"]
                .into_iter()
                .chain([spec.to_str().unwrap()])
                .collect::<Vec<_>>(),
        );
        assert_eq!(out.status.code(), Some(0), "{name}: {}", stderr(&out));
        let text = std::fs::read_to_string(&spec).unwrap();
        // ficus asks for a step above the CFL bound, which the official solver runs unchecked:
        // the spec takes the automatic step and says why, above the key and in a warning.
        if name == "ficus" {
            assert!(text.contains("substep_dt = \"auto\""), "{text}");
            assert!(text.contains("exceeds the CFL bound"), "{text}");
            assert!(stderr(&out).contains("exceeds the CFL bound"), "{}", stderr(&out));
        }
        // As it was written: no edit is needed for `validate`.
        let out = physsplat(tmp.path(), &["validate", spec.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(0), "{name}: {}", stderr(&out));
        let report = String::from_utf8_lossy(&out.stdout).into_owned();
        let particles: usize = report
            .split_once("simulates ")
            .and_then(|(_, rest)| rest.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{name}: no particle count in {report}"));
        assert!(particles > 0, "{name}: {report}");
        // One simulated frame (frame 0 is the initial state), with every key as imported.
        let short = text.replacen(&frames_line(&text), "frames = 2", 1);
        std::fs::write(&spec, short).unwrap();
        let out = physsplat(tmp.path(), &["simulate", spec.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(0), "{name}: {}", stderr(&out));
    }
}

/// The `frames = N` line of the spec's `[output]`.
fn frames_line(text: &str) -> String {
    let output = text.find("[output]").expect("an [output] table");
    text[output..]
        .lines()
        .find(|l| l.starts_with("frames = "))
        .expect("an output.frames key")
        .to_string()
}
