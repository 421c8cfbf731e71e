//! Black-box tests of the real `physsplat` binary in temporary folders.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `physsplat` with arguments in `dir`.
fn physsplat(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "physsplat=info")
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
    std::fs::write(&p, text).unwrap();
    p
}

/// `ffprobe` facts about the first video stream: (codec, width, height, frames, pix_fmt, fps).
fn probe(video: &Path) -> (String, u32, u32, u32, String, String) {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-count_frames", "-show_entries"])
        .arg("stream=codec_name,width,height,nb_read_frames,pix_fmt,r_frame_rate")
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(video)
        .output()
        .expect("ffprobe runs (install ffmpeg)");
    assert!(out.status.success(), "ffprobe failed: {}", stderr(&out));
    let text = stdout(&out);
    let get = |k: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("ffprobe gave no {k}: {text}"))
            .to_string()
    };
    (
        get("codec_name"),
        get("width").parse().unwrap(),
        get("height").parse().unwrap(),
        get("nb_read_frames").parse().unwrap(),
        get("pix_fmt"),
        get("r_frame_rate"),
    )
}

#[test]
fn quickstart_runs_end_to_end_into_an_mp4() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = repo().join("jobs/quickstart.toml");
    let out = physsplat(tmp.path(), &["run", spec.to_str().unwrap(), "--out", "out"]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let video = tmp.path().join("out/quickstart/video.mp4");
    assert_eq!(stdout(&out).trim(), Path::new("out/quickstart/video.mp4").display().to_string());
    assert!(video.exists());
    let (codec, w, h, frames, pix, fps) = probe(&video);
    assert_eq!((codec.as_str(), w, h, frames), ("h264", 640, 480, 45));
    assert_eq!((pix.as_str(), fps.as_str()), ("yuv420p", "30/1"));
    let job = tmp.path().join("out/quickstart");
    assert!(job.join("job.resolved.toml").exists());
    assert!(job.join("logs/run.jsonl").exists());
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(job.join("manifest.json")).unwrap()).unwrap();
    // The quickstart is a simulation: all three stages ran.
    assert_eq!(manifest["stages"]["simulate"]["status"], "done");
    assert_eq!(manifest["stages"]["encode"]["status"], "done");
    assert_eq!(manifest["stages"]["render"]["status"], "done");
    assert_eq!(manifest["frames"], 45);
    assert!(job.join("sim/gaussians.mcap").exists());
    // Frames are not kept by default, and nothing half-written is left.
    assert!(!job.join("frames").exists());
    let leftovers: Vec<_> = std::fs::read_dir(&job)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn odd_sizes_are_padded_frames_kept_and_reused() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write(
        tmp.path(),
        "odd.toml",
        "[job]\nname = \"odd\"\n[scene]\nbuiltin = \"cube\"\ncount = 2000\n\
         [camera]\nwidth = 101\nheight = 75\n[output]\nframes = 5\nfps = 12.5\nkeep_frames = true\n",
    );
    let out = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let job = tmp.path().join("out/odd");
    let (_, w, h, frames, _, fps) = probe(&job.join("video.mp4"));
    assert_eq!((w, h, frames, fps.as_str()), (102, 76, 5, "25/2"));
    let frame0 = image::open(job.join("frames/00000.png")).unwrap();
    assert_eq!((frame0.width(), frame0.height()), (101, 75));
    let before = std::fs::metadata(job.join("frames/00003.png")).unwrap().modified().unwrap();
    // A second run with the same inputs does nothing; with the video gone it reuses the frames.
    let again = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&again), 0, "{}", stderr(&again));
    assert!(stderr(&again).contains("already done"), "{}", stderr(&again));
    std::fs::remove_file(job.join("video.mp4")).unwrap();
    let again = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&again), 0, "{}", stderr(&again));
    assert!(stderr(&again).contains("already rendered"), "{}", stderr(&again));
    assert!(job.join("video.mp4").exists());
    let after = std::fs::metadata(job.join("frames/00003.png")).unwrap().modified().unwrap();
    assert_eq!(before, after);
    // A video cut short is not "already done": it is encoded again, whole.
    let video = std::fs::read(job.join("video.mp4")).unwrap();
    std::fs::write(job.join("video.mp4"), &video[..video.len() / 2]).unwrap();
    let again = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&again), 0, "{}", stderr(&again));
    assert!(!stderr(&again).contains("job already done"), "{}", stderr(&again));
    assert_eq!(std::fs::read(job.join("video.mp4")).unwrap(), video);
}

#[test]
fn every_example_job_validates() {
    let shared = repo().join("../shared/data/real/fruit_drops_minimal.ply").exists();
    for entry in std::fs::read_dir(repo().join("jobs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        if text.contains("shared/data/") && !shared {
            eprintln!("skipping {}: ../shared/data is absent", path.display());
            continue;
        }
        let out = physsplat(&repo(), &["validate", path.to_str().unwrap()]);
        assert_eq!(code(&out), 0, "{}: {}", path.display(), stderr(&out));
        assert!(stdout(&out).starts_with("ok "), "{}", stdout(&out));
    }
}

#[test]
fn validate_reports_typos_types_and_ranges_with_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        (
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\nfrmes = 3\n",
            "unknown key `frmes` in [output] at",
            "did you mean `frames`?",
        ),
        (
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[camera]\nheight = 2.5\n",
            "`camera.height` has the wrong type",
            ":6:10",
        ),
        (
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\ncrf = 99\n",
            "`output.crf` = 99 is out of range (allowed 0..=51)",
            ":6:7",
        ),
        (
            "[job]\nname = \"a b\"\n[scene]\nbuiltin = \"ball\"\n",
            "`job.name` = \"a b\" is not usable as a folder name",
            ":2:8",
        ),
        (
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"sphere\"\n",
            "`scene.builtin` = \"sphere\" is not a known choice",
            "choose one of",
        ),
        (
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[render]\ndilation = -0.1\n",
            "`render.dilation` = -0.1 is out of range (allowed 0..=16)",
            ":6:12",
        ),
    ];
    for (i, (text, want, also)) in cases.iter().enumerate() {
        let spec = write(tmp.path(), &format!("bad{i}.toml"), text);
        let out = physsplat(tmp.path(), &["validate", spec.to_str().unwrap()]);
        assert_eq!(code(&out), 2, "case {i}: {}", stderr(&out));
        let err = stderr(&out);
        assert!(err.contains(want) && err.contains(also), "case {i}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // A spec that does not exist is a command-line mistake too.
    let out = physsplat(tmp.path(), &["validate", "missing.toml"]);
    assert_eq!(code(&out), 2);
    assert!(stderr(&out).contains("cannot read the job spec"), "{}", stderr(&out));
}

#[test]
fn bad_input_files_exit_3_with_the_file_named() {
    let tmp = tempfile::tempdir().unwrap();
    // A PLY cut short in its vertex data.
    let header = "ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n\
                  property float y\nproperty float z\nproperty float f_dc_0\nproperty float f_dc_1\n\
                  property float f_dc_2\nproperty float opacity\nproperty float scale_0\n\
                  property float scale_1\nproperty float scale_2\nproperty float rot_0\n\
                  property float rot_1\nproperty float rot_2\nproperty float rot_3\nend_header\n";
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend(std::iter::repeat_n(0u8, 14 * 4 * 3));
    std::fs::write(tmp.path().join("short.ply"), &bytes).unwrap();
    let spec =
        write(tmp.path(), "short.toml", "[job]\nname = \"s\"\n[scene]\npath = \"short.ply\"\n");
    let out = physsplat(tmp.path(), &["validate", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(stderr(&out).contains("short.ply"), "{}", stderr(&out));

    // A scene file that is not there.
    let spec =
        write(tmp.path(), "gone.toml", "[job]\nname = \"g\"\n[scene]\npath = \"gone.ply\"\n");
    let out = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(stderr(&out).contains("gone.ply"), "{}", stderr(&out));

    // A camera index past the end of cameras.json.
    let cams = repo().join("jobs/cameras/cameras.json");
    let spec = write(
        tmp.path(),
        "cam.toml",
        &format!(
            "[job]\nname = \"c\"\n[scene]\nbuiltin = \"ball\"\n[camera.cameras_json]\npath = {:?}\nindex = 9\n",
            cams
        ),
    );
    let out = physsplat(tmp.path(), &["validate", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(stderr(&out).contains("out of range"), "{}", stderr(&out));
}

#[test]
fn nan_gaussians_are_dropped_or_refused_as_the_spec_says() {
    let tmp = tempfile::tempdir().unwrap();
    let header = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                  property float y\nproperty float z\nproperty float f_dc_0\nproperty float f_dc_1\n\
                  property float f_dc_2\nproperty float opacity\nproperty float scale_0\n\
                  property float scale_1\nproperty float scale_2\nproperty float rot_0\n\
                  property float rot_1\nproperty float rot_2\nproperty float rot_3\nend_header\n";
    let mut bytes = header.as_bytes().to_vec();
    for i in 0..3 {
        let x = if i == 1 { f32::NAN } else { i as f32 * 0.1 };
        for v in [x, 0.0, 0.0, 0.5, 0.5, 0.5, 2.0, -3.0, -3.0, -3.0, 1.0, 0.0, 0.0, 0.0] {
            bytes.extend(v.to_le_bytes());
        }
    }
    std::fs::write(tmp.path().join("nan.ply"), &bytes).unwrap();
    let drop = write(tmp.path(), "drop.toml", "[job]\nname = \"d\"\n[scene]\npath = \"nan.ply\"\n");
    let out = physsplat(tmp.path(), &["validate", drop.to_str().unwrap()]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    assert!(
        stdout(&out).contains("ok ") && stdout(&out).contains("2 Gaussians"),
        "{}",
        stdout(&out)
    );
    assert!(stdout(&out).contains("dropped 1 of 3"), "{}", stdout(&out));
    let strict = write(
        tmp.path(),
        "strict.toml",
        "[job]\nname = \"e\"\n[scene]\npath = \"nan.ply\"\ninvalid_gaussians = \"error\"\n",
    );
    let out = physsplat(tmp.path(), &["validate", strict.to_str().unwrap()]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(stderr(&out).contains("Gaussian 1"), "{}", stderr(&out));
}

#[test]
fn output_into_a_closed_pipe_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let tmp = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .current_dir(tmp.path())
        .args(["bench", "segment", "--count", "100", "--frames", "1", "--dir", "."])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The reader hangs up before the table is printed.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = stderr(&out);
    assert!(!err.contains("panicked"), "{err}");
    let signal = out.status.signal();
    assert!(out.status.success() || signal == Some(libc::SIGPIPE), "{:?} {err}", out.status);
}

#[test]
fn a_headless_machine_gets_no_display_server_noise() {
    // Without XDG_RUNTIME_DIR (CI, containers, batch jobs), Mesa's device-select Vulkan layer
    // made libwayland print "error: XDG_RUNTIME_DIR is invalid ..." on every GPU command.
    let out = Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .arg("devices")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("NODEVICE_SELECT")
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .output()
        .unwrap();
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    assert!(stdout(&out).contains("llvmpipe"), "lavapipe is installed here: {}", stdout(&out));
    assert!(!stderr(&out).contains("XDG_RUNTIME_DIR"), "{}", stderr(&out));
}

#[test]
fn schema_is_json_with_every_section() {
    let out = physsplat(&repo(), &["schema"]);
    assert_eq!(code(&out), 0);
    let schema: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in ["job", "scene", "camera", "render", "output"] {
        assert!(schema["properties"].get(key).is_some(), "{key}");
    }
}

#[test]
fn render_scene_writes_a_png_of_the_requested_size() {
    let tmp = tempfile::tempdir().unwrap();
    // The built-in torus at 120×90 into `file`, with `extra` options.
    let torus = |file: &str, extra: &[&str]| {
        let mut args = vec!["render-scene", "--builtin", "torus", "--count", "3000"];
        args.extend(["--width", "120", "--height", "90", "-o", file]);
        args.extend(extra);
        let out = physsplat(tmp.path(), &args);
        assert_eq!(code(&out), 0, "{}", stderr(&out));
        image::open(tmp.path().join(file)).unwrap().to_rgb8()
    };
    let img = torus("t.png", &[]);
    assert_eq!(img.dimensions(), (120, 90));
    // The torus is in view: the centre row is not all background.
    assert!((0..120).any(|x| img.get_pixel(x, 45).0 != [0, 0, 0]));
    // --antialiased lowers the opacity of Gaussians near or below the dilation's size: on black
    // the frame is darker overall.
    let dim = torus("aa.png", &["--antialiased"]);
    let sum = |i: &image::RgbImage| {
        i.pixels().map(|p| p.0.iter().map(|&v| v as u64).sum::<u64>()).sum::<u64>()
    };
    assert!(sum(&dim) < sum(&img), "{} against {}", sum(&dim), sum(&img));
    // A file that is not a scene is bad input.
    write(tmp.path(), "x.ply", "not a ply");
    let out = physsplat(tmp.path(), &["render-scene", "x.ply"]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
}

#[test]
fn help_explains_commands_and_exit_codes_and_bad_flags_exit_2() {
    let out = physsplat(&repo(), &["--help"]);
    assert_eq!(code(&out), 0);
    let text = stdout(&out);
    for word in ["run", "validate", "schema", "render-scene", "Exit codes", "75"] {
        assert!(text.contains(word), "{word}: {text}");
    }
    let out = physsplat(&repo(), &["run", "--no-such-flag"]);
    assert_eq!(code(&out), 2);
    let out = physsplat(&repo(), &["render-scene", "x.ply", "-o", "x.png", "--dilation", "-1"]);
    assert_eq!(code(&out), 2);
    assert!(
        stderr(&out).contains("is not a dilation: give a variance in pixels²"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn densification_flags_are_checked_before_training() {
    let cases: [(&[&str], &str); 4] = [
        (&["--densify-threshold", "-1"], "is not a gradient threshold: give a number above 0"),
        (&["--densify-threshold", "inf"], "is not a gradient threshold"),
        (&["--densify-threshold", "x"], "`x` is not a number"),
        (&["--max-gaussians", "0"], "must be at least 1"),
    ];
    for (flags, message) in cases {
        for command in
            [&["train", "data", "--out", "out"][..], &["bench", "lattice", "--out", "out"]]
        {
            let args: Vec<&str> = command.iter().chain(flags).copied().collect();
            let out = physsplat(&repo(), &args);
            assert_eq!(code(&out), 2, "{args:?}");
            assert!(stderr(&out).contains(message), "{args:?}: {}", stderr(&out));
        }
    }
}

#[test]
fn a_missing_ffmpeg_is_explained_before_rendering() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write(
        tmp.path(),
        "j.toml",
        "[job]\nname = \"j\"\n[scene]\nbuiltin = \"ball\"\ncount = 100\n[output]\nframes = 2\n",
    );
    let out = Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(["run", spec.to_str().unwrap()])
        .current_dir(tmp.path())
        .env("PATH", tmp.path())
        .output()
        .unwrap();
    assert_eq!(code(&out), 1, "{}", stderr(&out));
    assert!(stderr(&out).contains("apt-get install ffmpeg"), "{}", stderr(&out));
    assert!(!tmp.path().join("out/j/frames/00000.png").exists());
}

/// A small simulated job: an elastic ball dropped on the floor.
const PHYSICS_JOB: &str = "[job]\nname = \"drop\"\n[scene]\nbuiltin = \"ball\"\ncount = 1500\nmargin = 0.3\n\
    [camera]\nwidth = 64\nheight = 48\n[material]\nmodel = \"elastic\"\nE = 2e4\n\
    [simulation]\ngrid_resolution = 24\n[output]\nframes = 6\nfps = 10\nkeep_frames = true\n";

#[test]
fn simulated_frames_are_identical_for_one_and_two_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write(tmp.path(), "drop.toml", PHYSICS_JOB);
    let mut frames = Vec::new();
    for threads in ["1", "2"] {
        let out_dir = format!("out{threads}");
        let out = physsplat(
            tmp.path(),
            &["--threads", threads, "run", spec.to_str().unwrap(), "--out", &out_dir],
        );
        assert_eq!(code(&out), 0, "{}", stderr(&out));
        assert!(stderr(&out).contains("simulating"), "{}", stderr(&out));
        let dir = tmp.path().join(&out_dir).join("drop/frames");
        let bytes: Vec<Vec<u8>> =
            (0..6).map(|k| std::fs::read(dir.join(format!("{k:05}.png"))).unwrap()).collect();
        frames.push(bytes);
    }
    assert_eq!(frames[0], frames[1], "frames differ between 1 and 2 threads");
    // The ball moves: the last frame differs from the first.
    assert_ne!(frames[0][0], frames[0][5]);
}

#[test]
fn a_substep_above_the_cfl_bound_is_refused_with_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let text =
        PHYSICS_JOB.replace("grid_resolution = 24\n", "grid_resolution = 24\nsubstep_dt = 0.01\n");
    let spec = write(tmp.path(), "fast.toml", &text);
    let out = physsplat(tmp.path(), &["validate", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 2, "{}", stderr(&out));
    assert!(stderr(&out).contains("exceeds the CFL bound"), "{}", stderr(&out));
    let out = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 2, "{}", stderr(&out));
}

#[test]
fn a_runaway_simulation_stops_with_exit_4_naming_the_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let text = format!(
        "{}[[boundary]]\nkind = \"impulse\"\ncenter = [1, 1, 1]\nhalf_size = [1, 1, 1]\nforce = [1e9, 0, 0]\n",
        PHYSICS_JOB.replace("grid_resolution = 24\n", "grid_resolution = 24\nsubstep_dt = 1e-3\n")
    );
    let spec = write(tmp.path(), "boom.toml", &text);
    let out = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 4, "{}", stderr(&out));
    assert!(stderr(&out).contains("at frame 1, substep"), "{}", stderr(&out));
    assert!(!tmp.path().join("out/drop/video.mp4").exists());
}

#[test]
fn particles_that_keep_leaving_the_grid_stop_the_job_with_exit_4() {
    // Without walls the ball falls through the floor of the grid; clamping it back frame after
    // frame is not a simulation to deliver.
    let tmp = tempfile::tempdir().unwrap();
    let text = PHYSICS_JOB
        .replace("grid_resolution = 24\n", "grid_resolution = 24\nwalls = 0\n")
        .replace("frames = 6\n", "frames = 16\n");
    let spec = write(tmp.path(), "nowalls.toml", &text);
    let out = physsplat(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 4, "{}", stderr(&out));
    assert!(stderr(&out).contains("particles keep leaving the grid"), "{}", stderr(&out));
    assert!(stderr(&out).contains("simulation.walls"), "{}", stderr(&out));
    assert!(!tmp.path().join("out/drop/video.mp4").exists());
}

/// A 3DGS PLY of the built-in ball, with `bad` (a position and log scale) added last when given.
fn ball_ply(dir: &Path, name: &str, bad: Option<([f32; 3], [f32; 3])>) -> PathBuf {
    use physsplat::scene::procedural::{Builtin, generate};
    let mut scene = generate(Builtin::Ball, 400, 0, 7);
    if let Some((p, s)) = bad {
        scene.positions.push(p.into());
        if let Some(n) = scene.normals.as_mut() {
            n.push(glam::Vec3::ZERO);
        }
        scene.sh.extend([1.0, 1.0, 1.0]);
        scene.opacity_logits.push(3.0);
        scene.log_scales.push(s.into());
        scene.rotations.push([1.0, 0.0, 0.0, 0.0]);
    }
    let path = dir.join(name);
    std::fs::write(&path, physsplat::scene::ply::write(&scene)).unwrap();
    path
}

#[test]
fn one_gaussian_too_large_to_render_is_dropped_or_refused_on_the_render_only_path() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = |name: &str, extra: &str| {
        let text = format!(
            "[job]\nname = \"{name}\"\n[scene]\npath = \"{name}.ply\"\n{extra}[camera]\nwidth = 64\n\
             height = 48\n[output]\nframes = 1\nvideo = false\nkeep_frames = true\n"
        );
        write(tmp.path(), &format!("{name}.toml"), &text)
    };
    let frame = |name: &str| std::fs::read(tmp.path().join(format!("out/{name}/frames/00000.png")));
    ball_ply(tmp.path(), "clean.ply", None);
    let out = physsplat(tmp.path(), &["run", spec("clean", "").to_str().unwrap()]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    // A Gaussian at x = 1e30 stretched the camera fit until the ball was a dot; one whose log
    // scale overflows has an infinite covariance. Each is dropped with a count, and the frame
    // is the clean scene's.
    for (name, bad) in [("far", ([1e30, 0.0, 0.0], [-3.0; 3])), ("huge", ([0.0; 3], [100.0; 3]))] {
        ball_ply(tmp.path(), &format!("{name}.ply"), Some(bad));
        let out = physsplat(tmp.path(), &["run", spec(name, "").to_str().unwrap()]);
        assert_eq!(code(&out), 0, "{}", stderr(&out));
        assert!(stderr(&out).contains("dropped 1 of 401 Gaussians"), "{}", stderr(&out));
        assert_eq!(frame(name).unwrap(), frame("clean").unwrap(), "{name}");
        // The strict policy refuses it, naming the file and the Gaussian.
        let strict = spec(&format!("{name}_strict"), "invalid_gaussians = \"error\"\n");
        std::fs::copy(
            tmp.path().join(format!("{name}.ply")),
            tmp.path().join(format!("{name}_strict.ply")),
        )
        .unwrap();
        let out = physsplat(tmp.path(), &["run", strict.to_str().unwrap()]);
        assert_eq!(code(&out), 3, "{}", stderr(&out));
        assert!(stderr(&out).contains(&format!("{name}_strict.ply")), "{}", stderr(&out));
        assert!(stderr(&out).contains("Gaussian 400"), "{}", stderr(&out));
        assert!(frame(&format!("{name}_strict")).is_err());
    }
}

#[test]
fn a_ply_header_that_counts_too_few_vertices_is_warned_about() {
    let tmp = tempfile::tempdir().unwrap();
    let path = ball_ply(tmp.path(), "short.ply", None);
    let bytes = std::fs::read(&path).unwrap();
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap();
    let header = String::from_utf8(bytes[..header_end].to_vec()).unwrap();
    let mut fewer = header.replacen("element vertex 400\n", "element vertex 300\n", 1).into_bytes();
    fewer.extend_from_slice(&bytes[header_end..]);
    std::fs::write(&path, fewer).unwrap();
    let stride = (bytes.len() - header_end - 11) / 400;
    let spec = write(
        tmp.path(),
        "short.toml",
        "[job]\nname = \"short\"\n[scene]\npath = \"short.ply\"\n[output]\nframes = 1\nvideo = false\nkeep_frames = true\n",
    );
    let out = physsplat(tmp.path(), &["validate", spec.to_str().unwrap()]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let want =
        format!("{} bytes after the 300 Gaussians the header counts are ignored", 100 * stride);
    assert!(stderr(&out).contains(&want), "{}", stderr(&out));
}

#[test]
fn render_scene_and_train_check_their_outputs_before_working() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (args, want) in [
        (&["render-scene", "--builtin", "ball", "-o", "x.jpg"][..], "give a name ending in .png"),
        (&["render-scene", "--builtin", "ball", "-o", "."][..], "is a folder"),
        (&["render-scene", "--builtin", "ball", "-o", "no/such/x.png"][..], "does not exist"),
        (&["render-scene", "--builtin", "ball", "--radius=-1"][..], "must be a number > 0"),
    ] {
        let out = physsplat(d, args);
        assert_eq!(code(&out), 2, "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(want), "{args:?}: {}", stderr(&out));
    }
    assert_eq!(std::fs::read_dir(d).unwrap().count(), 0, "render-scene wrote something");
    // A training run that fails leaves no empty folder behind.
    let out = physsplat(d, &["train", "missing-dataset", "-o", "made/for/it/scene.ply"]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(!d.join("made").exists());
}

#[test]
fn bench_segment_prints_both_precisions_and_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_str().unwrap();
    let out = physsplat(
        tmp.path(),
        &["bench", "segment", "--count", "3000", "--frames", "2", "--dir", dir],
    );
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let text = stdout(&out);
    for precision in ["f32", "f16"] {
        let line = text.lines().find(|l| l.trim_start().starts_with(precision)).unwrap_or_default();
        let bytes: f64 = line.split_whitespace().nth(5).and_then(|v| v.parse().ok()).unwrap_or(0.0);
        // Payload and point cloud: 52 + 16 bytes (f32) or 36 + 16 (f16) before compression.
        assert!(bytes > 5.0 && bytes < 80.0, "{precision}: {line}\n{text}");
    }
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0, "the scratch folder stayed");
    let out = physsplat(tmp.path(), &["bench", "segment", "--count", "0"]);
    assert_eq!(code(&out), 2);
}
