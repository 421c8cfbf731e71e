//! `--set`, `--preview` and `submit --sweep` through the real binary: an override fails as the
//! same mistake in the file does, changes what a job is and makes, a preview has its own folder
//! and smaller settings, and a sweep queues one job per combination in folders of their own.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use physsplat::farm::{JobState, Queue};
use physsplat::spec::overrides::{
    PREVIEW_FILL_GRID_FLOOR, PREVIEW_GRID_FLOOR, PREVIEW_MAX_FRAMES, PREVIEW_MAX_WIDTH,
    PREVIEW_SUFFIX,
};

fn physsplat(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "physsplat=info")
        .env_remove("PHYSSPLAT_QUEUE")
        .output()
        .expect("the physsplat binary runs")
}

fn code(out: &Output) -> i32 {
    out.status.code().unwrap_or(-1)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    if let Some(parent) = p.parent() {
        std::fs::create_dir_all(parent).unwrap();
    }
    std::fs::write(&p, text).unwrap();
    p
}

/// A tiny simulated job: 30 frames of a 300-Gaussian ball at 64×48 on a 64³ grid, frames kept,
/// no video (no ffmpeg needed).
const SIM: &str = "[job]\nname = \"jelly\"\n[scene]\nbuiltin = \"ball\"\ncount = 300\n\
    [camera]\nwidth = 64\nheight = 48\n[output]\nframes = 30\nfps = 10\nvideo = false\n\
    keep_frames = true\n[material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 64\n";

/// A tiny render-only job (no [material]): 3 frames at 32×24.
const STILL: &str = "[job]\nname = \"still\"\n[scene]\nbuiltin = \"ball\"\ncount = 300\n\
    [camera]\nwidth = 32\nheight = 24\n[output]\nframes = 3\nfps = 3\nvideo = false\n\
    keep_frames = true\n";

/// The `error:` lines of a failed command, each split into its message (before ` at `), where
/// (after ` at `, up to `; `) and hint (after `; `).
fn errors(out: &Output) -> Vec<(String, String, String)> {
    stderr(out)
        .lines()
        .filter_map(|l| l.strip_prefix("error: "))
        .map(|l| {
            let (message, rest) = l.split_once(" at ").unwrap_or((l, ""));
            let (at, hint) = rest.split_once("; ").unwrap_or((rest, ""));
            (message.to_string(), at.to_string(), hint.to_string())
        })
        .collect()
}

#[test]
fn a_mistake_in_set_fails_as_the_same_mistake_in_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let spec = write(dir, "job.toml", SIM);
    // (the key path, the line as written under [simulation] or [output], the value)
    let cases = [
        ("simulation.substep_dtt", "[simulation]", "substep_dtt = 1e-4", "1e-4"),
        ("simulation.substep_dt", "[simulation]", "substep_dt = \"fast\"", "fast"),
        ("simulation.walls", "[simulation]", "walls = 100", "100"),
        ("output.frames", "[output]", "frames = \"many\"", "\"many\""),
        ("output.fram", "[output]", "fram = 10", "10"),
    ];
    for (key, table, line, value) in cases {
        // The same mistake in the file: the line added at the start of its table.
        let in_file = SIM.replace(&format!("{table}\n"), &format!("{table}\n{line}\n"));
        let in_file =
            if key == "output.frames" { in_file.replace("\nframes = 30\n", "\n") } else { in_file };
        let bad = write(dir, "bad.toml", &in_file);
        let by_file = physsplat(dir, &["validate", bad.to_str().unwrap()]);
        let arg = format!("{key}={value}");
        let by_set = physsplat(dir, &["validate", spec.to_str().unwrap(), "--set", &arg]);
        assert_eq!(code(&by_file), 2, "{line}: {}", stderr(&by_file));
        assert_eq!(code(&by_set), code(&by_file), "{arg}: {}", stderr(&by_set));
        let (f, s) = (errors(&by_file), errors(&by_set));
        assert_eq!(f.len(), 1, "{}", stderr(&by_file));
        assert_eq!(s.len(), 1, "{}", stderr(&by_set));
        // Same message and hint; the file's error is at its line, the other at the argument.
        assert_eq!((&s[0].0, &s[0].2), (&f[0].0, &f[0].2), "{arg}");
        assert!(f[0].1.starts_with(bad.to_str().unwrap()), "{:?}", f[0]);
        assert_eq!(s[0].1, format!("--set {arg}"));
    }
    let out = physsplat(
        dir,
        &["validate", spec.to_str().unwrap(), "--set", "simulation.substep_dtt=1e-4"],
    );
    assert!(
        stderr(&out).contains(
            "error: unknown key `substep_dtt` in [simulation] at --set \
             simulation.substep_dtt=1e-4; did you mean `substep_dt`?"
        ),
        "{}",
        stderr(&out)
    );
    // A --set that is not KEY=VALUE is a usage error, with the fix.
    let out = physsplat(dir, &["validate", spec.to_str().unwrap(), "--set", "output.frames"]);
    assert_eq!(code(&out), 2);
    assert!(stderr(&out).contains("has no `=`: give KEY.PATH=VALUE"), "{}", stderr(&out));
    // Every stage command refuses it the same way, before writing anything.
    for command in ["run", "simulate", "render", "encode", "clean"] {
        let out = physsplat(dir, &[command, spec.to_str().unwrap(), "--set", "output.fram=3"]);
        assert_eq!(code(&out), 2, "{command}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("at --set output.fram=3; did you mean `frames`?"),
            "{command}"
        );
    }
    assert!(!dir.join("out").exists());
}

#[test]
fn an_override_changes_the_job_and_what_it_makes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let spec = write(dir, "jobs/still.toml", STILL);
    let s = spec.to_str().unwrap();
    let hash = |out: &Output| -> String {
        let text = stdout(out);
        let line = text.lines().find(|l| l.starts_with("# spec hash ")).unwrap_or_default();
        line.trim_start_matches("# spec hash ").to_string()
    };
    let plain = physsplat(dir, &["validate", s, "--resolved"]);
    assert_eq!(code(&plain), 0, "{}", stderr(&plain));
    let set = ["--set", "output.frames=5", "--set", "render.background=[1, 0, 0]"];
    let over = physsplat(dir, &[&["validate", s, "--resolved"], &set[..]].concat());
    assert_eq!(code(&over), 0, "{}", stderr(&over));
    let text = stdout(&over);
    assert!(text.contains("300 Gaussians, 5 frames"), "{text}");
    assert!(
        text.contains("with --set output.frames=5 --set render.background=[1, 0, 0]"),
        "{text}"
    );
    assert!(
        text.contains("frames = 5\n") && text.contains("background = [1.0, 0.0, 0.0]"),
        "{text}"
    );
    assert_ne!(hash(&over), hash(&plain));
    assert_eq!(hash(&over).len(), 64);

    // The job made with them: its resolved spec and manifest record them, its frames show them.
    let out = physsplat(dir, &[&["--progress", "none", "run", s], &set[..]].concat());
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let job = dir.join("jobs/out/still");
    let resolved = std::fs::read_to_string(job.join("job.resolved.toml")).unwrap();
    assert!(resolved.contains("frames = 5\n"), "{resolved}");
    assert!(resolved.contains("background = [1.0, 0.0, 0.0]"), "{resolved}");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(job.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["spec_hash"], hash(&over));
    assert_eq!(manifest["frames"], 5);
    let frames = std::fs::read_dir(job.join("frames"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
        .count();
    assert_eq!(frames, 5);
    let corner = image::open(job.join("frames/00000.png")).unwrap().to_rgb8();
    assert_eq!(corner.get_pixel(0, 0).0, [255, 0, 0], "the background override shows");

    // The same folder without the overrides is another job's: refused, as for an edited spec.
    let out = physsplat(dir, &["run", s]);
    assert_ne!(code(&out), 0);
    assert!(stderr(&out).contains("--fresh"), "{}", stderr(&out));

    // A relative path in an override is relative to the spec's folder, as in the file.
    let file = write(dir, "jobs/file.toml", "[job]\nname = \"f\"\n[scene]\npath = \"a.ply\"\n");
    let f = file.to_str().unwrap();
    let out = physsplat(dir, &["validate", f, "--set", "scene.path=scenes/missing.ply"]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    let want = Path::new("jobs").join("scenes/missing.ply");
    assert!(stderr(&out).contains(&want.display().to_string()), "{}", stderr(&out));
}

#[test]
fn preview_writes_its_own_folder_with_reduced_settings() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let spec = write(dir, "jelly.toml", SIM);
    let s = spec.to_str().unwrap();
    let out = physsplat(dir, &["--progress", "none", "run", s, "--preview"]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let job = dir.join(format!("out/jelly{PREVIEW_SUFFIX}"));
    assert!(job.join("manifest.json").exists());
    assert!(!dir.join("out/jelly").exists(), "the real job's folder is not touched");
    let resolved: toml::Table =
        toml::from_str(&std::fs::read_to_string(job.join("job.resolved.toml")).unwrap()).unwrap();
    assert_eq!(resolved["job"]["name"].as_str(), Some("jelly-preview"));
    assert_eq!(resolved["output"]["frames"].as_integer(), Some(i64::from(PREVIEW_MAX_FRAMES)));
    assert_eq!(resolved["simulation"]["grid_resolution"].as_integer(), Some(32));
    assert_eq!(resolved["camera"]["width"].as_integer(), Some(32));
    let pngs: Vec<PathBuf> = std::fs::read_dir(job.join("frames"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    assert_eq!(pngs.len(), PREVIEW_MAX_FRAMES as usize);
    let frame = image::open(job.join("frames/00000.png")).unwrap();
    assert_eq!((frame.width(), frame.height()), (32, 24));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(job.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["frames"], PREVIEW_MAX_FRAMES);
    // The preview of a job and the job itself are told apart by validate too.
    let v = physsplat(dir, &["validate", s, "--preview"]);
    assert!(
        stdout(&v).contains("24 frames") && stdout(&v).contains("on a 32³ grid"),
        "{}",
        stdout(&v)
    );
    // Cleaning the preview takes the flag too, and leaves nothing else.
    let c = physsplat(dir, &["clean", s, "--preview"]);
    assert_eq!(code(&c), 0, "{}", stderr(&c));
    assert!(!job.exists());

    // The help states the set, with the numbers the code uses.
    let help = stdout(&physsplat(dir, &["run", "--help"]));
    let help = help.split_whitespace().collect::<Vec<_>>().join(" ");
    for fact in [
        "`-preview`".to_string(),
        format!("capped at {PREVIEW_MAX_FRAMES}"),
        format!("at most {PREVIEW_MAX_WIDTH} px wide"),
        format!("halved but not below {PREVIEW_GRID_FLOOR}"),
        format!("halved but not below {PREVIEW_FILL_GRID_FLOOR}"),
    ] {
        assert!(help.contains(&fact), "`run --help` says {fact}: {help}");
    }
}

#[test]
fn a_sweep_of_two_by_three_values_queues_six_jobs_with_their_own_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let spec = write(dir, "still.toml", STILL);
    let s = spec.to_str().unwrap();
    let q = dir.join("queue");
    let args = [
        "submit",
        s,
        "--queue",
        q.to_str().unwrap(),
        "--set",
        "output.frames=2",
        "--sweep",
        "camera.width=16,32",
        "--sweep",
        "render.background=[1, 0, 0],[0, 1, 0],[0, 0, 1]",
    ];
    let out = physsplat(dir, &args);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let ids: Vec<String> = stdout(&out).lines().map(str::to_string).collect();
    assert_eq!(ids.len(), 6, "{}", stdout(&out));
    let queue = Queue::at(&q).unwrap();
    let records: Vec<_> = ids.iter().map(|id| queue.read_job(id).unwrap()).collect();
    let mut dirs: Vec<&PathBuf> = records.iter().map(|r| &r.job_dir).collect();
    dirs.sort();
    dirs.dedup();
    assert_eq!(dirs.len(), 6, "one folder each: {dirs:?}");
    let mut hashes: Vec<&String> = records.iter().map(|r| &r.spec_hash).collect();
    hashes.sort();
    hashes.dedup();
    assert_eq!(hashes.len(), 6);
    assert_eq!(records[0].name, "still-width_16-background_1_0_0");
    assert_eq!(records[5].name, "still-width_32-background_0_0_1");
    assert!(records.iter().all(|r| r.frames == 2 && r.overrides[0] == "output.frames=2"));
    assert_eq!(records[4].overrides[1..3], ["camera.width=32", "render.background=[0, 1, 0]"]);

    // A worker runs each with its values.
    let worker =
        physsplat(dir, &["worker", "--queue", q.to_str().unwrap(), "--once", "--poll", "0.1"]);
    assert_eq!(code(&worker), 0, "{}", stderr(&worker));
    for r in &queue_records(&queue, &ids) {
        assert_eq!(r.state, JobState::Done, "{}: {:?}", r.name, r.last_error);
        let frame = image::open(r.job_dir.join("frames/00001.png")).unwrap().to_rgb8();
        let width = if r.name.contains("width_16") { 16 } else { 32 };
        assert_eq!(frame.width(), width, "{}", r.name);
        let want = match () {
            _ if r.name.ends_with("1_0_0") => [255, 0, 0],
            _ if r.name.ends_with("0_1_0") => [0, 255, 0],
            _ => [0, 0, 255],
        };
        assert_eq!(frame.get_pixel(0, 0).0, want, "{}", r.name);
    }

    // One bad value: nothing is queued, and the error names the sweep.
    let bad = physsplat(
        dir,
        &["submit", s, "--queue", q.to_str().unwrap(), "--sweep", "camera.width=16,wide"],
    );
    assert_eq!(code(&bad), 2, "{}", stderr(&bad));
    assert!(stderr(&bad).contains("at --sweep camera.width=wide"), "{}", stderr(&bad));
    assert_eq!(queue.ids().unwrap().len(), 6);
    // Sweeping one key twice is refused with the fix.
    let twice = physsplat(
        dir,
        &[
            "submit",
            s,
            "--queue",
            q.to_str().unwrap(),
            "--sweep",
            "camera.width=8",
            "--sweep",
            "camera.width=16",
        ],
    );
    assert_eq!(code(&twice), 2);
    assert!(stderr(&twice).contains("give all its values in one --sweep"), "{}", stderr(&twice));
}

fn queue_records(queue: &Queue, ids: &[String]) -> Vec<physsplat::farm::JobRecord> {
    // The worker has exited; its records are final. A short wait covers a slow file system.
    for _ in 0..50 {
        let records: Vec<_> = ids.iter().map(|id| queue.read_job(id).unwrap()).collect();
        if records.iter().all(|r| r.state.is_final()) {
            return records;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    ids.iter().map(|id| queue.read_job(id).unwrap()).collect()
}

#[test]
fn exports_give_every_stage_the_overrides() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let spec = write(dir, "jelly.toml", SIM);
    let s = spec.to_str().unwrap();
    let out = physsplat(
        dir,
        &[
            "export",
            "slurm",
            s,
            "--out",
            "slurm",
            "--set",
            "render.background=[1, 0, 0]",
            "--preview",
        ],
    );
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    for name in ["simulate.sbatch", "render.sbatch"] {
        let text = std::fs::read_to_string(dir.join("slurm").join(name)).unwrap();
        assert!(text.contains("\"$spec\" --set 'render.background=[1, 0, 0]' --preview"), "{text}");
        // The preview's folder, not the job's.
        assert!(text.contains("/out/jelly-preview/logs/"), "{text}");
    }
    let out = physsplat(dir, &["export", "openjd", s, "--out", "ojd", "--set", "output.fram=3"]);
    assert_eq!(code(&out), 2);
    assert!(stderr(&out).contains("at --set output.fram=3"), "{}", stderr(&out));
    assert!(!dir.join("ojd").exists());
}
