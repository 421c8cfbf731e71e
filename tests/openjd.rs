//! `physsplat export openjd` run by the Open Job Description reference runner (`openjd run`, from
//! the PyPI package `openjd-cli`): the template must pass `openjd check`, and running its steps
//! must give the frames and video of a local `physsplat run`, byte for byte.
//!
//! `ci/install-deps.sh --tests` installs the runner into `target/test-tools/openjd/`; an `openjd`
//! on PATH or in `$PHYSSPLAT_OPENJD` is used instead when present. Without one the test says why
//! it skips.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const JOB: &str = "[job]\nname = \"s\"\n[scene]\nbuiltin = \"ball\"\ncount = 2000\nmargin = 0.3\n\
    [camera]\nwidth = 64\nheight = 48\n[material]\nmodel = \"elastic\"\nE = 2e5\n\
    [simulation]\ngrid_resolution = 24\ncheckpoint_every = 3\n[output]\nframes = 12\nfps = 12\n\
    keep_frames = true\n";

fn runner() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("PHYSSPLAT_OPENJD") {
        return Some(PathBuf::from(p));
    }
    let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-tools/openjd/bin/openjd");
    if bundled.is_file() {
        return Some(bundled);
    }
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join("openjd"))
        .find(|p| p.is_file())
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn physsplat(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat")).args(args).output().unwrap()
}

#[test]
fn an_exported_job_template_runs_in_the_openjd_runner_like_a_local_run() {
    let Some(openjd) = runner() else {
        let _ = writeln!(
            std::io::stderr(),
            "skipping the OpenJD test: no `openjd` runner (ci/install-deps.sh --tests installs \
             openjd-cli into target/test-tools/openjd)"
        );
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    std::fs::create_dir_all(root.join("local")).unwrap();
    std::fs::write(root.join("local/job.toml"), JOB).unwrap();
    let local = physsplat(&["run", root.join("local/job.toml").to_str().unwrap()]);
    assert!(local.status.success(), "local run failed:\n{}", text(&local));

    std::fs::create_dir_all(root.join("farm")).unwrap();
    let spec = root.join("farm/job.toml");
    std::fs::write(&spec, JOB).unwrap();
    let export_dir = root.join("export");
    let shared = root.join("shared");
    let export = physsplat(&[
        "export",
        "openjd",
        spec.to_str().unwrap(),
        "--out",
        export_dir.to_str().unwrap(),
        "--job-out",
        shared.to_str().unwrap(),
        "--frames-per-task",
        "5",
    ]);
    assert!(export.status.success(), "export failed:\n{}", text(&export));
    let template = export_dir.join("job.template.yaml");
    let check = Command::new(&openjd).arg("check").arg(&template).output().unwrap();
    assert!(check.status.success(), "openjd check refused the template:\n{}", text(&check));

    let params = format!("file://{}", export_dir.join("parameters.json").display());
    let run = Command::new(&openjd)
        .arg("run")
        .arg(&template)
        .args(["-p", &params, "--step", "encode", "--run-dependencies"])
        .current_dir(root)
        .output()
        .unwrap();
    let log = text(&run);
    assert!(run.status.success(), "openjd run failed:\n{log}");
    // Three render tasks ran: frames 0-4, 5-9 and 10-11.
    assert_eq!(log.matches("rendered 5 frames").count(), 2, "{log}");
    assert_eq!(log.matches("rendered 2 frames").count(), 1, "{log}");
    assert!(log.contains("openjd_progress: 100"), "{log}");

    let (a, b) = (root.join("local/out/s"), shared.join("s"));
    for k in 0..12 {
        let name = format!("frames/{k:05}.png");
        let fa = std::fs::read(a.join(&name)).unwrap();
        let fb = std::fs::read(b.join(&name)).unwrap_or_else(|e| panic!("{name}: {e}\n{log}"));
        assert!(fa == fb, "frame {k} differs from the local run");
    }
    let va = std::fs::read(a.join("video.mp4")).unwrap();
    let vb = std::fs::read(b.join("video.mp4")).unwrap();
    assert!(va == vb, "the video differs from the local run ({} vs {} bytes)", va.len(), vb.len());
}
