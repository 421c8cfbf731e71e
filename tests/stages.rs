//! Stages, checkpoints and resuming, through the real binary: interrupted runs must give the same
//! frames as uninterrupted ones, bit for bit.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_physsplat"));
    c.env("RUST_LOG", "physsplat=info");
    c
}

fn run(dir: &Path, args: &[&str]) -> Output {
    bin().args(args).current_dir(dir).output().expect("the physsplat binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A simulated job large enough that a stage takes a second or two in the test profile.
const JOB: &str = "[job]\nname = \"resume\"\n[scene]\nbuiltin = \"ball\"\ncount = 6000\nmargin = 0.3\n\
    [camera]\nwidth = 64\nheight = 48\n[material]\nmodel = \"elastic\"\nE = 2e4\n\
    [simulation]\ngrid_resolution = 32\ncheckpoint_every = 3\n[output]\nframes = 24\nfps = 12\n\
    video = false\nkeep_frames = true\n";

fn job_in(dir: &Path) -> PathBuf {
    let p = dir.join("job.toml");
    std::fs::write(&p, JOB).unwrap();
    p
}

fn frames_of(job_dir: &Path) -> Vec<Vec<u8>> {
    (0..24).map(|k| std::fs::read(job_dir.join(format!("frames/{k:05}.png"))).unwrap()).collect()
}

/// Frames of an uninterrupted run.
fn reference_frames() -> Vec<Vec<u8>> {
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let out = run(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    frames_of(&tmp.path().join("out/resume"))
}

/// Starts `simulate`, waits `after`, then sends `signal`; returns the exit code (None: killed).
fn interrupt(dir: &Path, spec: &Path, after: Duration, signal: &str) -> Option<i32> {
    interrupt_with(bin(), dir, spec, after, signal)
}

fn interrupt_with(
    mut command: Command,
    dir: &Path,
    spec: &Path,
    after: Duration,
    signal: &str,
) -> Option<i32> {
    let mut child = command
        .args(["simulate", spec.to_str().unwrap()])
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while start.elapsed() < after {
        if let Some(status) = child.try_wait().unwrap() {
            return status.code();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = Command::new("kill").arg(format!("-{signal}")).arg(child.id().to_string()).status();
    child.wait().unwrap().code()
}

#[test]
fn sigkill_at_five_points_then_resume_gives_identical_frames() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    // Fixed, spread-out kill times; some may land after the stage already finished.
    for ms in [150u64, 420, 260, 700, 330] {
        interrupt(tmp.path(), &spec, Duration::from_millis(ms), "KILL");
    }
    let out = run(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let got = frames_of(&tmp.path().join("out/resume"));
    for (k, (a, b)) in want.iter().zip(&got).enumerate() {
        assert!(a == b, "frame {k} differs after resuming");
    }
    // Nothing partial is left with a final name.
    for e in std::fs::read_dir(tmp.path().join("out/resume/sim")).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.ends_with(".partial"), "{name}");
    }
}

#[test]
fn several_writer_threads_cut_each_interval_and_resume_to_the_same_frames() {
    let want = reference_frames();
    let threads = || {
        let mut c = bin();
        c.env("PHYSSPLAT_FILE_THREADS", "3");
        c
    };
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let out = threads().args(["run", spec.to_str().unwrap()]).current_dir(tmp.path()).output();
    let out = out.unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("writing frames on 3 threads"), "{}", stderr(&out));
    // Checkpoints every 3 frames, 3 threads: a segment a frame, a state every third.
    let sim = tmp.path().join("out/resume/sim");
    let segments = names(&sim, "seg-");
    assert_eq!(segments.len(), 24, "{segments:?}");
    assert!(segments.iter().enumerate().all(|(k, n)| *n == format!("seg-{k:05}-{k:05}.mcap")));
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);

    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    for ms in [180u64, 450, 300] {
        interrupt_with(threads(), tmp.path(), &spec, Duration::from_millis(ms), "KILL");
    }
    let out = threads().args(["run", spec.to_str().unwrap()]).current_dir(tmp.path()).output();
    let out = out.unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let got = frames_of(&tmp.path().join("out/resume"));
    for (k, (a, b)) in want.iter().zip(&got).enumerate() {
        assert!(a == b, "frame {k} differs after resuming");
    }
}

#[test]
fn sigterm_writes_a_checkpoint_exits_75_and_the_run_resumes_from_it() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let code = interrupt(tmp.path(), &spec, Duration::from_millis(400), "TERM");
    assert_eq!(code, Some(75), "SIGTERM mid-simulation exits 75");
    let sim = tmp.path().join("out/resume/sim");
    let states: Vec<String> = std::fs::read_dir(&sim)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("state-") && n.ends_with(".mcap"))
        .collect();
    assert!(!states.is_empty(), "a checkpoint is on disk");
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(tmp.path().join("out/resume/manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(manifest["stages"]["simulate"]["status"], "interrupted");
    let out = run(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("resuming from the checkpoint of frame"), "{}", stderr(&out));
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);
}

#[test]
fn a_corrupted_newest_checkpoint_is_skipped_for_the_previous_one() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let out = run(tmp.path(), &["simulate", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let sim = tmp.path().join("out/resume/sim");
    let mut names: Vec<String> = std::fs::read_dir(&sim)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    // Flip a byte in the middle of the newest state and cut the newest segment short.
    let state = sim.join(names.iter().rev().find(|n| n.starts_with("state-")).unwrap());
    let mut bytes = std::fs::read(&state).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5a;
    std::fs::write(&state, &bytes).unwrap();
    let segment = sim.join(names.iter().rev().find(|n| n.starts_with("seg-")).unwrap());
    let bytes = std::fs::read(&segment).unwrap();
    std::fs::write(&segment, &bytes[..bytes.len() * 2 / 3]).unwrap();
    // Mark the stage as not done so the run looks at the files.
    let manifest = tmp.path().join("out/resume/manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    m["stages"]["simulate"]["status"] = "interrupted".into();
    std::fs::write(&manifest, serde_json::to_vec(&m).unwrap()).unwrap();
    let out = run(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("skipping a checkpoint"), "{}", stderr(&out));
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);
}

#[test]
fn stages_run_separately_and_render_takes_frame_ranges() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let s = spec.to_str().unwrap();
    // Rendering before simulating is a clear error that names the fix; retrying cannot help.
    let out = run(tmp.path(), &["render", s, "--frames", "0-3"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("run the simulate stage first"), "{}", stderr(&out));
    assert_eq!(run(tmp.path(), &["simulate", s]).status.code(), Some(0));
    assert_eq!(run(tmp.path(), &["render", s, "--frames", "10-23"]).status.code(), Some(0));
    let out = run(tmp.path(), &["render", s, "--frames", "0-9"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);
    let out = run(tmp.path(), &["render", s, "--frames", "5-30"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let out = run(tmp.path(), &["render", s, "--frames", "9-3"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}

#[test]
fn a_file_size_limit_is_a_clear_transient_error_and_the_job_resumes_once_lifted() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    // `ulimit -f` (in KiB) stands in for a full disk: writes past it fail with EFBIG.
    let limited = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "ulimit -f 256; exec {} run {}",
            env!("CARGO_BIN_EXE_physsplat"),
            spec.display()
        ))
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(limited.status.code(), Some(1), "{}", stderr(&limited));
    assert!(stderr(&limited).contains("File too large"), "{}", stderr(&limited));
    // Every file with a final name is complete: the MCAP files that exist all read back.
    let sim = tmp.path().join("out/resume/sim");
    for e in std::fs::read_dir(&sim).unwrap() {
        let path = e.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("state-") {
            physsplat::checkpoint::read_checkpoint(&path, physsplat::checkpoint::Owner::ANY)
                .expect("a state with a final name is complete");
        }
    }
    let out = run(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);
}

/// The names of the files in `dir` that start with `prefix`, sorted.
fn names(dir: &Path, prefix: &str) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix) && n.ends_with(".mcap"))
        .collect();
    names.sort();
    names
}

#[test]
fn files_of_another_job_are_never_rendered_or_resumed_from() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let spec_a = job_in(&a);
    let spec_b = b.join("job.toml");
    std::fs::write(&spec_b, JOB.replace("E = 2e4", "E = 3e4")).unwrap();
    assert_eq!(run(&a, &["simulate", spec_a.to_str().unwrap()]).status.code(), Some(0));
    assert_eq!(run(&b, &["simulate", spec_b.to_str().unwrap()]).status.code(), Some(0));
    let (sim_a, sim_b) = (a.join("out/resume/sim"), b.join("out/resume/sim"));
    // A segment of the stiffer job, under the same name, in this job's folder.
    let first = &names(&sim_a, "seg-")[0];
    let own = std::fs::read(sim_a.join(first)).unwrap();
    std::fs::copy(sim_b.join(first), sim_a.join(first)).unwrap();
    let out = run(&a, &["render", spec_a.to_str().unwrap(), "--frames", "0-2"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("belongs to another job"), "{}", stderr(&out));
    assert!(stderr(&out).contains("physsplat simulate"), "{}", stderr(&out));
    // Every state of the other job, beside this job's own segments: none may be resumed from,
    // so the run starts over.
    std::fs::write(sim_a.join(first), own).unwrap();
    for name in names(&sim_b, "state-") {
        std::fs::copy(sim_b.join(&name), sim_a.join(&name)).unwrap();
    }
    let manifest = a.join("out/resume/manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    m["stages"]["simulate"]["status"] = "interrupted".into();
    std::fs::write(&manifest, serde_json::to_vec(&m).unwrap()).unwrap();
    let out = run(&a, &["run", spec_a.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("belongs to another job"), "{}", stderr(&out));
    assert!(!stderr(&out).contains("resuming from"), "{}", stderr(&out));
    assert_eq!(frames_of(&a.join("out/resume")), want);
}

#[test]
fn a_simulation_recorded_as_done_is_checked_before_it_is_skipped() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let s = spec.to_str().unwrap();
    assert_eq!(run(tmp.path(), &["simulate", s]).status.code(), Some(0));
    let sim = tmp.path().join("out/resume/sim");
    let segments = names(&sim, "seg-");
    // One segment deleted, another cut short: the manifest still says done.
    std::fs::remove_file(sim.join(&segments[2])).unwrap();
    let cut = sim.join(&segments[5]);
    let bytes = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = run(tmp.path(), &["simulate", s]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("recorded as done is incomplete"), "{}", stderr(&out));
    assert!(!stderr(&out).contains("already done"), "{}", stderr(&out));
    assert_eq!(names(&sim, "seg-"), segments);
    assert_eq!(run(tmp.path(), &["render", s]).status.code(), Some(0));
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);
    // Complete again: now it is skipped.
    let out = run(tmp.path(), &["simulate", s]);
    assert!(stderr(&out).contains("already done from the same inputs"), "{}", stderr(&out));
}

#[test]
fn a_folder_belongs_to_one_spec_until_fresh_takes_it_over() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let s = spec.to_str().unwrap();
    let short = |text: &str| text.replace("frames = 24", "frames = 3");
    std::fs::write(&spec, short(JOB)).unwrap();
    assert_eq!(run(tmp.path(), &["simulate", s]).status.code(), Some(0));
    // The same name and folder, another spec: its files would interleave with the first one's.
    std::fs::write(&spec, short(&JOB.replace("E = 2e4", "E = 3e4"))).unwrap();
    for stage in ["simulate", "render", "run"] {
        let out = run(tmp.path(), &[stage, s]);
        assert_eq!(out.status.code(), Some(2), "{stage}: {}", stderr(&out));
        assert!(stderr(&out).contains("holds the outputs of another spec"), "{}", stderr(&out));
        assert!(stderr(&out).contains("--fresh"), "{}", stderr(&out));
    }
    let out = run(tmp.path(), &["run", s, "--fresh"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    // Now the folder is the second spec's: it runs without --fresh, and the first is refused.
    assert_eq!(run(tmp.path(), &["render", s]).status.code(), Some(0));
    std::fs::write(&spec, short(JOB)).unwrap();
    assert_eq!(run(tmp.path(), &["render", s]).status.code(), Some(2));
}

#[test]
fn two_simulate_runs_of_one_job_never_overlap() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("job.toml");
    // Long enough that the first run is still simulating when the second one starts.
    std::fs::write(&spec, JOB.replace("frames = 24", "frames = 400")).unwrap();
    let s = spec.to_str().unwrap();
    let mut first = bin()
        .args(["simulate", s])
        .current_dir(tmp.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Once the first run holds its stage lock (its manifest says so), a second is turned away.
    let manifest = tmp.path().join("out/resume/manifest.json");
    let start = Instant::now();
    while !std::fs::read_to_string(&manifest).is_ok_and(|m| m.contains("\"running\"")) {
        assert!(start.elapsed() < Duration::from_secs(60), "the first simulate never started");
        std::thread::sleep(Duration::from_millis(10));
    }
    let second = run(tmp.path(), &["simulate", s]);
    let still_running = first.try_wait().unwrap().is_none();
    let _ = first.kill();
    let _ = first.wait();
    assert!(still_running, "the first run ended before the second one was tried");
    assert_eq!(second.status.code(), Some(1), "{}", stderr(&second));
    assert!(stderr(&second).contains("another simulate of this job is running"));
    // The lock went with the killed process: a shorter job takes the folder over and runs.
    std::fs::write(&spec, JOB.replace("frames = 24", "frames = 3")).unwrap();
    let out = run(tmp.path(), &["simulate", s, "--fresh"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
}

#[test]
fn render_frame_ranges_of_one_job_run_at_once() {
    let want = reference_frames();
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let s = spec.to_str().unwrap();
    assert_eq!(run(tmp.path(), &["simulate", s]).status.code(), Some(0));
    let manifest = tmp.path().join("out/resume/manifest.json");
    // Render frame ranges of one job run at once, as array tasks do, and give the same frames.
    let ranges = ["0-7", "8-15", "16-23"].map(|r| {
        bin()
            .args(["render", s, "--frames", r])
            .current_dir(tmp.path())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    });
    for child in ranges {
        let out = child.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    }
    assert_eq!(frames_of(&tmp.path().join("out/resume")), want);
    // Each range's record survived the others' writes of the manifest.
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    assert_eq!(m["stages"]["simulate"]["status"], "done", "{m}");
    assert_eq!(m["stages"]["render"]["status"], "done", "{m}");
}

#[test]
fn clean_removes_a_jobs_outputs_only_with_its_own_spec_and_not_while_a_stage_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = job_in(tmp.path());
    let spec_arg = spec.to_str().unwrap();
    let out = run(tmp.path(), &["run", spec_arg]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("this job still writes up to"), "{}", stderr(&out));
    let job_dir = tmp.path().join("out/resume");
    let outside = tmp.path().join("outside.txt");
    std::fs::write(&outside, b"not the job's").unwrap();
    std::os::unix::fs::symlink(&outside, job_dir.join("frames/link.png")).unwrap();

    // Another spec under the same name: its folder is not this spec's to remove.
    let other = tmp.path().join("other.toml");
    std::fs::write(&other, JOB.replace("E = 2e4", "E = 3e4")).unwrap();
    let out = run(tmp.path(), &["clean", other.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("another spec"), "{}", stderr(&out));
    assert!(job_dir.join("sim").is_dir());

    // A running stage holds its lock: clean waits for it (exit 1, retry later).
    let held = physsplat::lock::FileLock::try_acquire(&job_dir.join(".encode.lock")).unwrap();
    let out = run(tmp.path(), &["clean", spec_arg]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("another encode of this job is running"), "{}", stderr(&out));
    drop(held);

    let sim_bytes: u64 = std::fs::read_dir(job_dir.join("sim"))
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    let out = run(tmp.path(), &["clean", spec_arg]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("removed ") && stdout.contains("/sim ("), "{stdout}");
    let freed: u64 = stdout
        .lines()
        .last()
        .and_then(|l| l.split('(').nth(1))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no byte count in: {stdout}"));
    assert!(freed > sim_bytes, "freed {freed} of at least {sim_bytes}: {stdout}");
    assert!(!job_dir.exists());
    assert_eq!(std::fs::read(&outside).unwrap(), b"not the job's");
    let out = run(tmp.path(), &["clean", spec_arg]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("nothing to remove"));
}

#[test]
fn without_keep_segments_the_simulation_goes_once_the_video_is_encoded() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("job.toml");
    let text = JOB
        .replace("frames = 24", "frames = 6")
        .replace("video = false\nkeep_frames = true", "keep_segments = false");
    std::fs::write(&spec, text).unwrap();
    let spec_arg = spec.to_str().unwrap();
    let out = run(tmp.path(), &["run", spec_arg]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let job_dir = tmp.path().join("out/resume");
    assert!(job_dir.join("video.mp4").is_file());
    let left: Vec<String> = std::fs::read_dir(job_dir.join("sim"))
        .map(|d| d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "sim/ still holds {left:?}");
    let manifest = std::fs::read_to_string(job_dir.join("manifest.json")).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert!(manifest["stages"].get("simulate").is_none(), "{manifest}");
    assert_eq!(manifest["stages"]["encode"]["status"], "done", "{manifest}");

    // The job is done; rendering it again needs the simulation again.
    let out = run(tmp.path(), &["run", spec_arg]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stderr(&out).contains("already done"), "{}", stderr(&out));
    let out = run(tmp.path(), &["render", spec_arg]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("run the simulate stage first"), "{}", stderr(&out));
}

#[test]
fn a_job_larger_than_the_free_space_is_refused_before_simulating() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("job.toml");
    // A million frames of 6000 Gaussians at 16384×16384 pixels: nearly a pebibyte, more than any
    // file system has free.
    let text = JOB
        .replace("frames = 24", "frames = 1000000")
        .replace("width = 64\nheight = 48", "width = 16384\nheight = 16384");
    std::fs::write(&spec, text).unwrap();
    let out = run(tmp.path(), &["simulate", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    for part in
        ["free, and this job still writes up to", "TiB", "physsplat clean", "--out", "out/resume"]
    {
        assert!(err.contains(part), "`{part}` missing: {err}");
    }
    let sim = tmp.path().join("out/resume/sim");
    assert!(names(&sim, "seg-").is_empty() && names(&sim, "state-").is_empty());
}

/// PSNR in dB between two 8-bit images.
fn psnr(a: &image::RgbaImage, b: &image::RgbaImage) -> f64 {
    let se: f64 =
        a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum();
    let mse = se / a.as_raw().len() as f64;
    if mse == 0.0 { f64::INFINITY } else { 10.0 * (255.0f64 * 255.0 / mse).log10() }
}

fn segment_bytes(sim: &Path) -> u64 {
    std::fs::read_dir(sim)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_name().to_string_lossy().starts_with("seg-"))
        .map(|e| e.metadata().unwrap().len())
        .sum()
}

#[test]
fn f16_segments_are_smaller_and_render_within_rounding_of_f32_ones() {
    let (exact, compact) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut sizes = Vec::new();
    for (dir, set) in [
        (&exact, "output.segment_precision=\"f32\""),
        (&compact, "output.segment_precision=\"f16\""),
    ] {
        let spec = job_in(dir.path());
        let out = run(dir.path(), &["run", spec.to_str().unwrap(), "--set", set]);
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        sizes.push(segment_bytes(&dir.path().join("out/resume/sim")));
    }
    let resolved =
        std::fs::read_to_string(compact.path().join("out/resume/job.resolved.toml")).unwrap();
    assert!(resolved.contains("segment_precision = \"f16\""), "{resolved}");
    let (a, b) = (
        frames_of(&exact.path().join("out/resume")),
        frames_of(&compact.path().join("out/resume")),
    );
    let mut worst = f64::INFINITY;
    for (x, y) in a.iter().zip(&b) {
        let (x, y) = (
            image::load_from_memory(x).unwrap().to_rgba8(),
            image::load_from_memory(y).unwrap().to_rgba8(),
        );
        worst = worst.min(psnr(&x, &y));
    }
    // The job's 6000 Gaussians over its 24 frames.
    let per = |b: u64| b as f64 / (6000.0 * 24.0);
    println!(
        "segments: f32 {} bytes ({:.1} a Gaussian a frame), f16 {} bytes ({:.1}); lowest frame \
         PSNR f16 vs f32 {worst:.1} dB",
        sizes[0],
        per(sizes[0]),
        sizes[1],
        per(sizes[1])
    );
    assert!(sizes[1] < sizes[0], "f16 segments are not smaller: {sizes:?}");
    assert!(worst >= 45.0, "an f16 frame is {worst:.1} dB from the f32 one");
}
