//! The local scheduler through the real binary: `submit`, `worker` (killed, signalled, two at
//! once), `status` and `cancel`, on tiny jobs. The job records' histories are the evidence: every
//! run of every stage with its start, end, exit and outcome.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use physsplat::farm::{JobRecord, JobState, Queue, Stage, StageExit};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_physsplat"));
    c.env("RUST_LOG", "physsplat=info").env_remove("PHYSSPLAT_QUEUE");
    c
}

fn run(dir: &Path, args: &[&str]) -> Output {
    bin().args(args).current_dir(dir).output().expect("the physsplat binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Short leases and waits, so recoveries take a fraction of a second.
const FAST: &[&str] = &[
    "--poll",
    "0.1",
    "--renew",
    "0.1",
    "--lease-ttl",
    "0.6",
    "--kill-grace",
    "1",
    "--backoff",
    "0.2",
];

fn worker_cmd(queue: &Path, extra: &[&str]) -> Command {
    let mut c = bin();
    c.arg("worker").arg("--queue").arg(queue).args(FAST).args(extra);
    c
}

/// A worker process, killed when dropped, so a failing test leaves no worker behind.
struct Worker(Child);

impl std::ops::Deref for Worker {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Worker {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_worker(queue: &Path, extra: &[&str], log: &Path) -> Worker {
    let f = std::fs::OpenOptions::new().create(true).append(true).open(log).unwrap();
    Worker(
        worker_cmd(queue, extra).stdout(Stdio::null()).stderr(f).spawn().expect("a worker starts"),
    )
}

/// Waits for a child, killing it and failing past `limit` (a safety net, not a timing check).
fn wait_for(child: &mut Child, limit: Duration, what: &str) -> i32 {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s.code().unwrap_or(-1);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Polls `cond` until it holds, failing past `limit`.
fn wait_until(limit: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Tiny job specs; each kind renders different frames.
fn spec_text(name: &str, kind: &str) -> String {
    let (scene, camera, output, physics) = match kind {
        "static" => (
            "builtin = \"ball\"\ncount = 300",
            "width = 32\nheight = 24",
            "frames = 3\nfps = 3\nvideo = false\nkeep_frames = true",
            "",
        ),
        "cube" => (
            "builtin = \"cube\"\ncount = 300",
            "width = 32\nheight = 24",
            "frames = 4\nfps = 4\nvideo = false\nkeep_frames = true",
            "",
        ),
        "video" => (
            "builtin = \"torus\"\ncount = 300",
            "width = 32\nheight = 24",
            "frames = 3\nfps = 3\nvideo = true\nkeep_frames = true",
            "",
        ),
        "sim" => (
            "builtin = \"ball\"\ncount = 300",
            "width = 32\nheight = 24",
            "frames = 3\nfps = 3\nvideo = false\nkeep_frames = true",
            "[material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 16\n",
        ),
        "sim_long" => (
            "builtin = \"ball\"\ncount = 2000\nmargin = 0.3",
            "width = 32\nheight = 24",
            "frames = 8\nfps = 8\nvideo = false\nkeep_frames = true",
            "[material]\nmodel = \"elastic\"\nE = 2e4\n[simulation]\ngrid_resolution = 16\ncheckpoint_every = 2\n",
        ),
        // Some seconds of simulation, for stopping it half-way.
        "sim_big" => (
            "builtin = \"ball\"\ncount = 6000\nmargin = 0.3",
            "width = 64\nheight = 48",
            "frames = 200\nfps = 24\nvideo = false\nkeep_frames = true",
            "[material]\nmodel = \"elastic\"\nE = 2e4\n[simulation]\ngrid_resolution = 32\ncheckpoint_every = 3\n",
        ),
        other => panic!("no kind {other}"),
    };
    format!(
        "[job]\nname = \"{name}\"\n[scene]\n{scene}\n[camera]\n{camera}\n[output]\n{output}\n{physics}"
    )
}

fn write_spec(dir: &Path, name: &str, kind: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, spec_text(name, kind)).unwrap();
    p
}

fn submit(dir: &Path, queue: &Path, spec: &Path, extra: &[&str]) -> String {
    let out = bin()
        .arg("submit")
        .arg(spec)
        .arg("--queue")
        .arg(queue)
        .args(extra)
        .current_dir(dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let id = text(&out.stdout).trim().to_string();
    assert_eq!(id.len(), 20, "an ID like 20261214-231500-xxxx: {id}");
    id
}

fn job(queue: &Path, id: &str) -> JobRecord {
    Queue::at(queue).unwrap().read_job(id).unwrap()
}

fn frames_of(job_dir: &Path) -> Vec<Vec<u8>> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(job_dir.join("frames"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    names.sort();
    names.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

/// Frames of an uninterrupted `physsplat run` of a kind.
fn reference_frames(kind: &str) -> Vec<Vec<u8>> {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), "reference", kind);
    let out = run(tmp.path(), &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    frames_of(&tmp.path().join("out/reference"))
}

/// The job's first simulate run is past start-up: its signal handlers are installed (a SIGTERM
/// before that ends it as a signal, not with a checkpoint) and it is simulating.
fn simulating(q: &Queue, id: &str) -> bool {
    let started = q.read_lease(id).ok().flatten().is_some_and(|l| l.child_pid.is_some());
    let log =
        std::fs::read_to_string(q.job_dir(id).join("logs/simulate-1.log")).unwrap_or_default();
    started && log.contains("simulating ")
}

/// No two runs of one stage of a job overlap in time, and every run has ended.
fn assert_no_overlaps(j: &JobRecord) {
    let mut by_stage: BTreeMap<Stage, Vec<(u64, u64)>> = BTreeMap::new();
    for r in &j.history {
        let end = r
            .ended_ms
            .unwrap_or_else(|| panic!("job {}: {} run {} never ended", j.id, r.stage, r.run));
        assert!(end >= r.started_ms);
        by_stage.entry(r.stage).or_default().push((r.started_ms, end));
    }
    for (stage, mut runs) in by_stage {
        runs.sort();
        for w in runs.windows(2) {
            assert!(w[1].0 >= w[0].1, "job {}: two runs of {stage} overlap: {:?}", j.id, w);
        }
    }
}

/// Each stage of the job succeeded once, in order: every success starts after the previous
/// stage's success ended.
fn assert_stages_in_order(j: &JobRecord) {
    let mut last_end = 0;
    for stage in &j.stages {
        let ok: Vec<_> = j
            .history
            .iter()
            .filter(|r| r.stage == *stage && r.exit == Some(StageExit::Code(0)))
            .collect();
        assert!(!ok.is_empty(), "job {}: {stage} never succeeded", j.id);
        let first = ok[0];
        assert!(
            first.started_ms >= last_end,
            "job {}: {stage} ran before the stage before it",
            j.id
        );
        last_end = first.ended_ms.unwrap();
    }
}

#[test]
fn twenty_jobs_survive_five_sigkills_of_the_worker_with_identical_frames() {
    let started = Instant::now();
    let kinds = ["static", "sim", "cube", "sim_long", "video"];
    let want: BTreeMap<&str, Vec<Vec<u8>>> =
        kinds.iter().map(|k| (*k, reference_frames(k))).collect();
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let mut ids = vec![];
    for i in 0..20 {
        let kind = kinds[i % kinds.len()];
        let spec = write_spec(tmp.path(), &format!("j{i:02}"), kind);
        ids.push((submit(tmp.path(), &queue, &spec, &[]), kind));
    }
    let log = tmp.path().join("workers.log");
    // Fixed, spread-out kill times after each start; a kill may land in any stage or between.
    for ms in [350u64, 600, 250, 800, 450] {
        let mut w = spawn_worker(&queue, &["--render-slots", "2"], &log);
        std::thread::sleep(Duration::from_millis(ms));
        w.kill().unwrap();
        w.wait().unwrap();
    }
    let mut w = spawn_worker(&queue, &["--render-slots", "2", "--once"], &log);
    let code = wait_for(&mut w, Duration::from_secs(120), "the last worker");
    assert_eq!(code, 0, "{}", std::fs::read_to_string(&log).unwrap());
    let mut lost = 0;
    for (id, kind) in &ids {
        let j = job(&queue, id);
        assert_eq!(j.state, JobState::Done, "job {id}: {:?}", j.last_error);
        assert_no_overlaps(&j);
        assert_stages_in_order(&j);
        lost += j.history.iter().filter(|r| r.exit == Some(StageExit::Lost)).count();
        assert!(
            frames_of(&j.job_dir) == want[kind],
            "job {id} ({kind}): frames differ from an uninterrupted run"
        );
        if *kind == "video" {
            assert!(j.job_dir.join("video.mp4").is_file());
        }
        assert!(!Queue::at(&queue).unwrap().job_dir(id).join("lease.json").exists());
    }
    let log_text = std::fs::read_to_string(&log).unwrap();
    let orphans = log_text.matches("outlived its worker").count();
    eprintln!(
        "20 jobs, 5 SIGKILLs: {lost} runs lost with their worker, {orphans} orphaned stages stopped, {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

#[test]
fn two_workers_on_one_queue_run_each_stage_exactly_once() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let kinds =
        ["static", "sim", "cube", "sim", "static", "sim_long", "cube", "sim", "static", "sim"];
    let ids: Vec<String> = kinds
        .iter()
        .enumerate()
        .map(|(i, k)| submit(tmp.path(), &queue, &write_spec(tmp.path(), &format!("t{i}"), k), &[]))
        .collect();
    let log = tmp.path().join("workers.log");
    let mut a = spawn_worker(&queue, &["--once"], &log);
    let mut b = spawn_worker(&queue, &["--once"], &log);
    assert_eq!(wait_for(&mut a, Duration::from_secs(120), "worker a"), 0);
    assert_eq!(wait_for(&mut b, Duration::from_secs(120), "worker b"), 0);
    let mut workers = std::collections::BTreeSet::new();
    for id in &ids {
        let j = job(&queue, id);
        assert_eq!(j.state, JobState::Done, "job {id}: {:?}", j.last_error);
        assert_no_overlaps(&j);
        for stage in &j.stages {
            let runs: Vec<_> = j.history.iter().filter(|r| r.stage == *stage).collect();
            assert_eq!(runs.len(), 1, "job {id}: {stage} ran {} times", runs.len());
            assert_eq!(runs[0].exit, Some(StageExit::Code(0)));
        }
        assert_eq!(j.history.len(), j.stages.len());
        workers.extend(j.history.iter().map(|r| r.worker.clone()));
    }
    eprintln!("stages were run by {} worker(s)", workers.len());
}

#[test]
fn exit_codes_fail_at_once_or_retry_with_backoff() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    // Invalid after submitting: exit 2, no retry.
    let edited = write_spec(tmp.path(), "edited", "sim");
    let edited_id = submit(tmp.path(), &queue, &edited, &[]);
    std::fs::write(&edited, spec_text("edited", "sim").replace("frames = 3", "fram = 3")).unwrap();
    // A scene file deleted after submitting: exit 3, no retry.
    let scene = physsplat::scene::procedural::generate(
        physsplat::scene::procedural::Builtin::Ball,
        200,
        0,
        1,
    );
    physsplat::scene::load::save_ply(&tmp.path().join("scene.ply"), &scene).unwrap();
    let gone = tmp.path().join("gone.toml");
    std::fs::write(
        &gone,
        spec_text("gone", "static")
            .replace("builtin = \"ball\"\ncount = 300", "path = \"scene.ply\""),
    )
    .unwrap();
    let gone_id = submit(tmp.path(), &queue, &gone, &[]);
    std::fs::remove_file(tmp.path().join("scene.ply")).unwrap();
    // No ffmpeg on PATH: encode exits 1, is retried with backoff, then fails with its log.
    let video = write_spec(tmp.path(), "video", "video");
    let video_id = submit(tmp.path(), &queue, &video, &[]);

    let mut w = Worker(
        worker_cmd(&queue, &["--once", "--max-attempts", "3"])
            .env("PATH", "/nonexistent")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let code = wait_for(&mut w, Duration::from_secs(60), "the worker");
    let mut err = String::new();
    std::io::Read::read_to_string(w.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(code, 0, "{err}");

    let j = job(&queue, &edited_id);
    assert_eq!(j.state, JobState::Failed);
    assert_eq!(j.history.len(), 1, "exit 2 is not retried");
    assert_eq!(j.history[0].exit, Some(StageExit::Code(2)));
    let e = j.last_error.unwrap();
    assert!(e.contains("exit 2") && e.contains("fram"), "the spec's own error: {e}");

    let j = job(&queue, &gone_id);
    assert_eq!(j.state, JobState::Failed);
    assert_eq!(j.history.len(), 1, "exit 3 is not retried");
    assert_eq!(j.history[0].exit, Some(StageExit::Code(3)));
    assert!(j.last_error.unwrap().contains("scene.ply"));

    let j = job(&queue, &video_id);
    assert_eq!(j.state, JobState::Failed);
    let encodes: Vec<_> = j.history.iter().filter(|r| r.stage == Stage::Encode).collect();
    assert_eq!(encodes.len(), 3, "three attempts");
    assert_eq!(j.attempts, 3);
    assert!(encodes.iter().all(|r| r.exit == Some(StageExit::Code(1))));
    // Each retry waited for its backoff (0.2 s, then 0.4 s) after the failure before it.
    for (k, pair) in encodes.windows(2).enumerate() {
        let gap = pair[1].started_ms - pair[0].ended_ms.unwrap();
        assert!(gap >= 200 << k, "retry {} came {gap} ms after the failure", k + 1);
    }
    let e = j.last_error.unwrap();
    assert!(e.contains("ffmpeg") && e.contains("3 attempts") && e.contains("encode-3.log"), "{e}");
    let dir = Queue::at(&queue).unwrap().job_dir(&video_id);
    for n in 1..=3 {
        let log = std::fs::read_to_string(dir.join(format!("logs/encode-{n}.log"))).unwrap();
        assert!(log.contains("ffmpeg"), "the log of attempt {n} holds the stage's stderr: {log}");
    }

    // Status shows all three failed, with their errors.
    let out = run(tmp.path(), &["status", "--queue", queue.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0));
    let table = text(&out.stdout);
    let failed = table.lines().filter(|l| l.split_whitespace().nth(2) == Some("failed")).count();
    assert_eq!(failed, 3, "{table}");
}

#[test]
fn a_spec_that_fails_validation_is_refused_at_submit() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("bad.toml");
    std::fs::write(&spec, spec_text("bad", "static").replace("frames = 3", "fram = 3")).unwrap();
    let out = run(tmp.path(), &["submit", "bad.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("unknown key `fram`") && err.contains("bad.toml:"), "{err}");
    // Nothing was queued (the default queue is ./queue).
    let ids = Queue::at(&tmp.path().join("queue")).unwrap().ids().unwrap();
    assert!(ids.is_empty());
}

#[test]
fn submit_runs_the_checks_of_validate_and_status_lists_an_unreadable_record() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let q = queue.to_str().unwrap();
    // Parses, but asks for a step above the CFL bound: every worker would fail on it.
    let spec = tmp.path().join("fast.toml");
    let fast = spec_text("fast", "sim")
        .replace("grid_resolution = 16", "grid_resolution = 16\nsubstep_dt = 0.01");
    std::fs::write(&spec, fast).unwrap();
    let out = run(tmp.path(), &["submit", "fast.toml", "--queue", q]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("CFL"), "{}", text(&out.stderr));
    // An output folder that is a file is refused too, as `validate` refuses it.
    let ok = write_spec(tmp.path(), "ok", "static");
    std::fs::write(tmp.path().join("blocked"), "").unwrap();
    let out = run(tmp.path(), &["submit", ok.to_str().unwrap(), "--queue", q, "--out", "blocked"]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("is a file"), "{}", text(&out.stderr));
    assert!(Queue::at(&queue).map(|q| q.ids().unwrap_or_default()).unwrap().is_empty());
    // A damaged record stays in the listing, as an error row.
    let id = submit(tmp.path(), &queue, &ok, &[]);
    std::fs::write(queue.join("jobs").join(&id).join("job.json"), "{ not json").unwrap();
    let out = run(tmp.path(), &["status", "--queue", q]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let listing = text(&out.stdout);
    assert!(listing.contains(&id) && listing.contains("unreadable"), "{listing}");
}

#[test]
fn status_json_shows_states_and_cancel_stops_queued_jobs() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let q = queue.to_str().unwrap();
    let ids: Vec<String> = (0..3)
        .map(|i| {
            let spec = write_spec(tmp.path(), &format!("s{i}"), "static");
            submit(tmp.path(), &queue, &spec, &["--priority", &i.to_string()])
        })
        .collect();
    let status = || {
        let out = run(tmp.path(), &["status", "--queue", q, "--json"]);
        assert_eq!(out.status.code(), Some(0));
        let v: serde_json::Value =
            serde_json::from_slice(&out.stdout).expect("status --json is JSON");
        v["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| (j["id"].as_str().unwrap().to_string(), j.clone()))
            .collect::<BTreeMap<_, _>>()
    };
    // A unique beginning of the ID is enough.
    let prefix = &ids[1][..18];
    let ambiguous = ids.iter().filter(|i| i.starts_with(prefix)).count() > 1;
    let handle = if ambiguous { ids[1].as_str() } else { prefix };
    let out = run(tmp.path(), &["cancel", handle, "--queue", q]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("cancelled"));
    let s = status();
    assert_eq!(s.len(), 3);
    assert_eq!(s[&ids[0]]["state"], "queued");
    assert_eq!(s[&ids[1]]["state"], "cancelled");
    assert_eq!(s[&ids[2]]["stage"], "render");
    assert_eq!(s[&ids[2]]["priority"], 2);
    assert_eq!(s[&ids[2]]["progress"]["frames"], 3);

    let mut w = Worker(worker_cmd(&queue, &["--once"]).stderr(Stdio::null()).spawn().unwrap());
    assert_eq!(wait_for(&mut w, Duration::from_secs(60), "the worker"), 0);
    let s = status();
    for i in [0, 2] {
        assert_eq!(s[&ids[i]]["state"], "done");
        assert_eq!(s[&ids[i]]["progress"]["rendered"], 3);
        assert_eq!(s[&ids[i]]["progress"]["percent"], 100.0);
    }
    assert_eq!(s[&ids[1]]["state"], "cancelled");
    assert_eq!(s[&ids[1]]["runs"], 0, "a cancelled job never ran");
    // Highest priority first.
    let (a, b) = (job(&queue, &ids[0]), job(&queue, &ids[2]));
    assert!(b.history[0].started_ms <= a.history[0].started_ms);

    let out = run(tmp.path(), &["cancel", &ids[0], "--queue", q]);
    assert_eq!(out.status.code(), Some(0));
    assert!(text(&out.stdout).contains("already done"));
    let out = run(tmp.path(), &["cancel", "nope", "--queue", q]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(tmp.path(), &["status", "--queue", q]);
    assert!(text(&out.stdout).contains("cancelled"), "{}", text(&out.stdout));
}

#[test]
fn an_orphan_of_a_killed_worker_is_stopped_and_a_running_job_can_be_cancelled() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let spec = write_spec(tmp.path(), "big", "sim_big");
    let id = submit(tmp.path(), &queue, &spec, &[]);
    let q = Queue::at(&queue).unwrap();
    let log = tmp.path().join("workers.log");
    let mut w = spawn_worker(&queue, &[], &log);
    wait_until(Duration::from_secs(30), "the simulation to start", || simulating(&q, &id));
    let orphan = q.read_lease(&id).unwrap().unwrap().child_pid.unwrap();
    w.kill().unwrap();
    w.wait().unwrap();
    let alive = |pid: u32| {
        Path::new(&format!("/proc/{pid}")).exists() && {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
            !stat.rsplit(')').next().unwrap_or("").trim_start().starts_with('Z')
        }
    };
    assert!(alive(orphan), "the stage outlives its SIGKILLed worker");

    let mut w = spawn_worker(&queue, &[], &log);
    wait_until(Duration::from_secs(30), "a second simulate run", || {
        job(&queue, &id).history.iter().any(|r| r.stage == Stage::Simulate && r.run == 2)
    });
    assert!(!alive(orphan), "the orphan was stopped before the new run started");
    let j = job(&queue, &id);
    assert_eq!(j.history[0].exit, Some(StageExit::Lost));
    // The second run is still going; it started only after the first had ended.
    assert!(j.history[0].ended_ms.unwrap() <= j.history[1].started_ms);
    let first = std::fs::read_to_string(q.job_dir(&id).join("logs/simulate-1.log")).unwrap();
    assert!(first.contains("interrupted by a signal"), "SIGTERM let it checkpoint: {first}");

    let out = run(tmp.path(), &["cancel", &id, "--queue", queue.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0));
    assert!(text(&out.stdout).contains("cancel requested"), "{}", text(&out.stdout));
    wait_until(Duration::from_secs(30), "the cancel", || {
        job(&queue, &id).state == JobState::Cancelled
    });
    let j = job(&queue, &id);
    assert_eq!(j.history.last().unwrap().exit, Some(StageExit::Code(75)), "it checkpointed");
    assert_no_overlaps(&j);
    // SIGTERM with nothing running: the worker leaves with 0.
    let _ = Command::new("kill").arg("-TERM").arg(w.id().to_string()).status();
    assert_eq!(wait_for(&mut w, Duration::from_secs(30), "the worker"), 0);
}

#[test]
fn sigterm_to_the_worker_checkpoints_requeues_and_the_job_completes() {
    let want = reference_frames("sim_long");
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let big = write_spec(tmp.path(), "big", "sim_big");
    let big_id = submit(tmp.path(), &queue, &big, &[]);
    let small = write_spec(tmp.path(), "small", "sim_long");
    let small_id = submit(tmp.path(), &queue, &small, &[]);
    let q = Queue::at(&queue).unwrap();
    let log = tmp.path().join("worker.log");
    let mut w = spawn_worker(&queue, &[], &log);
    wait_until(Duration::from_secs(30), "the simulation to start", || simulating(&q, &big_id));
    let _ = Command::new("kill").arg("-TERM").arg(w.id().to_string()).status();
    assert_eq!(wait_for(&mut w, Duration::from_secs(60), "the stopping worker"), 0);
    let j = job(&queue, &big_id);
    assert_eq!(j.state, JobState::Queued);
    assert_eq!(j.attempts, 0, "an interruption is not a failed attempt");
    assert_eq!(j.history[0].exit, Some(StageExit::Code(75)));
    assert!(!q.job_dir(&big_id).join("lease.json").exists());
    // The small job takes over the simulate slot; the big one is cancelled to keep this short.
    let out = run(tmp.path(), &["cancel", &big_id, "--queue", queue.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0));
    let mut w = spawn_worker(&queue, &["--once"], &log);
    assert_eq!(wait_for(&mut w, Duration::from_secs(60), "the worker"), 0);
    let j = job(&queue, &small_id);
    assert_eq!(j.state, JobState::Done, "{:?}", j.last_error);
    assert!(frames_of(&j.job_dir) == want);
    assert_eq!(job(&queue, &big_id).state, JobState::Cancelled);
}

#[test]
fn submit_refuses_a_folder_that_belongs_to_another_spec() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let spec = write_spec(tmp.path(), "same", "static");
    submit(tmp.path(), &queue, &spec, &[]);
    // Another spec under the same name, while the first is queued.
    std::fs::write(&spec, spec_text("same", "cube")).unwrap();
    let out = run(tmp.path(), &["submit", "same.toml", "--queue", queue.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(err.contains("output folder of another spec") && err.contains("not finished"), "{err}");
    // The same spec again is only a warning.
    std::fs::write(&spec, spec_text("same", "static")).unwrap();
    submit(tmp.path(), &queue, &spec, &[]);
    // A folder that another spec's run has written is refused too.
    let other = write_spec(tmp.path(), "ran", "static");
    assert_eq!(run(tmp.path(), &["run", "ran.toml"]).status.code(), Some(0));
    std::fs::write(&other, spec_text("ran", "cube")).unwrap();
    let out = run(tmp.path(), &["submit", "ran.toml", "--queue", queue.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("spec hash"), "{}", text(&out.stderr));
    assert_eq!(Queue::at(&queue).unwrap().ids().unwrap().len(), 2);
}

#[test]
fn a_worker_refuses_a_gpu_it_lacks_and_a_stage_given_one_falls_back_to_the_cpu() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let spec = write_spec(tmp.path(), "ongpu", "static");
    let id = submit(tmp.path(), &queue, &spec, &[]);
    // Only lavapipe is named, so GPU 3 does not exist: the worker says so and takes nothing,
    // rather than have every render it gives GPU 3 fall back to the CPU.
    let out = worker_cmd(&queue, &["--once", "--gpus", "0,3"])
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(err.contains("--gpus 0,3: this machine has 1 usable GPU") && err.contains("no GPU 3"));
    assert_eq!(job(&queue, &id).state, JobState::Queued);
    // A stage given a device that does not exist, as a worker elsewhere might: its `auto` render
    // falls back to the CPU and its manifest says why, naming the device.
    let out = bin()
        .args(["run", spec.to_str().unwrap(), "--device", "3"])
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let manifest = std::fs::read_to_string(tmp.path().join("out/ongpu/manifest.json")).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    let note = manifest["stages"]["render"]["backend_note"].as_str().unwrap_or_default();
    assert!(note.contains("--device 3"), "{manifest}");
}

#[test]
fn a_gpu_only_render_waits_for_a_worker_with_a_gpu() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let spec = write_spec(tmp.path(), "gpuonly", "static");
    let id = submit(tmp.path(), &queue, &spec, &["--set", "render.backend=gpu"]);
    assert!(job(&queue, &id).needs_gpu);
    // A worker without a usable adapter leaves the job queued and, with --once, ends.
    let out = worker_cmd(&queue, &["--once"])
        .env("PHYSSPLAT_ADAPTER", "no-such-adapter")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("renders on the GPU only"), "{}", text(&out.stderr));
    assert_eq!(job(&queue, &id).state, JobState::Queued);
    // One with a GPU (lavapipe, named) runs it there.
    let out = worker_cmd(&queue, &["--once"])
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(job(&queue, &id).state, JobState::Done);
    let manifest = std::fs::read_to_string(tmp.path().join("out/gpuonly/manifest.json")).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert_eq!(manifest["stages"]["render"]["backend"], "gpu", "{manifest}");
}

#[test]
fn a_gpu_only_simulation_waits_for_a_worker_with_a_gpu() {
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let spec = write_spec(tmp.path(), "simgpu", "sim");
    let id = submit(tmp.path(), &queue, &spec, &["--set", "simulation.backend=gpu"]);
    assert!(job(&queue, &id).simulate_needs_gpu && !job(&queue, &id).needs_gpu);
    let out = worker_cmd(&queue, &["--once"])
        .env("PHYSSPLAT_ADAPTER", "no-such-adapter")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("simulates on the GPU only"), "{}", text(&out.stderr));
    assert_eq!(job(&queue, &id).state, JobState::Queued);
    // A worker with lavapipe named and `--gpus 0` simulates it there, on the device it was given.
    let out = worker_cmd(&queue, &["--once", "--gpus", "0"])
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(job(&queue, &id).state, JobState::Done);
    let manifest = std::fs::read_to_string(tmp.path().join("out/simgpu/manifest.json")).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert_eq!(manifest["stages"]["simulate"]["backend"], "gpu", "{manifest}");
}

/// The smallest job that succeeds: a few Gaussians, a tiny image, two frames, no video.
fn write_tiny_spec(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let text = format!(
        "[job]\nname = \"{name}\"\n[scene]\nbuiltin = \"ball\"\ncount = 100\n[camera]\nwidth = 16\n\
         height = 12\n[output]\nframes = 2\nfps = 2\nvideo = false\nkeep_frames = true\n"
    );
    std::fs::write(&p, text).unwrap();
    p
}

/// Whether a process exists and is not a zombie.
fn process_alive(pid: u32) -> bool {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    !stat.is_empty() && !stat.rsplit(')').next().unwrap_or("").trim_start().starts_with('Z')
}

#[test]
fn worker_registry_and_notifications_on_done_and_on_fail() {
    use physsplat::farm::{WorkerState, read_notifications, read_workers};
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let q = Queue::at(&queue).unwrap();
    let ok_id = submit(tmp.path(), &queue, &write_tiny_spec(tmp.path(), "ok"), &[]);
    // A scene that passes the checks at submit, then becomes a FIFO: the render stage blocks on
    // it (so the registry can be seen listing it) until garbage is written to it, which it
    // refuses as bad input (exit 3, failed at once).
    let scene = physsplat::scene::procedural::generate(
        physsplat::scene::procedural::Builtin::Ball,
        50,
        0,
        1,
    );
    let ply = tmp.path().join("scene.ply");
    physsplat::scene::load::save_ply(&ply, &scene).unwrap();
    let bad = tmp.path().join("bad.toml");
    let bad_text = std::fs::read_to_string(write_tiny_spec(tmp.path(), "bad"))
        .unwrap()
        .replace("builtin = \"ball\"\ncount = 100", "path = \"scene.ply\"");
    std::fs::write(&bad, bad_text).unwrap();
    let bad_id = submit(tmp.path(), &queue, &bad, &["--priority", "1"]);
    std::fs::remove_file(&ply).unwrap();
    let c = std::ffi::CString::new(ply.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");

    let log = tmp.path().join("notified.txt");
    let on_done = format!(
        "echo \"$PHYSSPLAT_JOB_ID $PHYSSPLAT_JOB_STATE\" >> '{0}'; \
         test -d \"$PHYSSPLAT_JOB_DIR/frames\" && test -f \"$PHYSSPLAT_JOB_QUEUE_DIR/job.json\" \
         && echo \"dir $PHYSSPLAT_JOB_NAME $PHYSSPLAT_JOB_SPEC [$PHYSSPLAT_JOB_ERROR]\" >> '{0}'",
        log.display()
    );
    let on_fail = format!(
        "echo \"$PHYSSPLAT_JOB_ID $PHYSSPLAT_JOB_STATE\" >> '{}'; echo \"to the log\"; \
         echo \"$PHYSSPLAT_JOB_ERROR\" >&2; test \"$PHYSSPLAT_QUEUE\" = '{}' && exit 7",
        log.display(),
        q.root().display()
    );
    let worker_log = tmp.path().join("worker.log");
    let args = ["--once", "--render-slots", "2", "--on-done", &on_done, "--on-fail", &on_fail];
    let mut w = spawn_worker(&queue, &args, &worker_log);
    let pid = w.id();

    // While the bad job's render blocks, the worker's file lists it.
    let mut seen = None;
    let start = Instant::now();
    while seen.is_none() && start.elapsed() < Duration::from_secs(30) {
        if let Ok(list) = read_workers(&q) {
            seen = list.workers.into_iter().find(|i| i.running.iter().any(|r| r.job == bad_id));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Garbage for every reader of the FIFO until the job has ended.
    let feed = Instant::now();
    while !job(&queue, &bad_id).state.is_final() && feed.elapsed() < Duration::from_secs(30) {
        use std::os::unix::fs::OpenOptionsExt;
        if let Ok(mut f) =
            std::fs::OpenOptions::new().write(true).custom_flags(libc::O_NONBLOCK).open(&ply)
        {
            let _ = std::io::Write::write_all(&mut f, b"not a ply file\n");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let seen = seen.expect("the registry lists the running stage");
    assert_eq!(seen.state, WorkerState::Running);
    assert_eq!(seen.pid, pid);
    let r = seen.running.iter().find(|r| r.job == bad_id).unwrap();
    assert_eq!((r.stage, r.run, r.device), (Stage::Render, 1, None));

    let code = wait_for(&mut w, Duration::from_secs(60), "the worker");
    let worker_text = std::fs::read_to_string(&worker_log).unwrap();
    assert_eq!(code, 0, "{worker_text}");
    let (ok, bad) = (job(&queue, &ok_id), job(&queue, &bad_id));
    assert_eq!(ok.state, JobState::Done, "{:?}", ok.last_error);
    assert_eq!(bad.state, JobState::Failed);
    assert_eq!(bad.history.len(), 1, "failed at once: {:?}", bad.history);
    assert_eq!(bad.history[0].exit, Some(StageExit::Code(3)), "{:?}", bad.last_error);

    // Each command ran once, with its job's environment.
    let mut lines: Vec<String> =
        std::fs::read_to_string(&log).unwrap().lines().map(str::to_string).collect();
    lines.sort();
    let spec = std::fs::canonicalize(tmp.path().join("ok.toml")).unwrap();
    let mut want = vec![
        format!("{ok_id} done"),
        format!("{bad_id} failed"),
        format!("dir ok {} []", spec.display()),
    ];
    want.sort();
    assert_eq!(lines, want, "{worker_text}");

    // The registry: one file, the worker as it left.
    let files: Vec<_> = std::fs::read_dir(q.workers_dir()).unwrap().flatten().collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let list = read_workers(&q).unwrap();
    assert!(list.unreadable.is_empty(), "{:?}", list.unreadable);
    let me = &list.workers[0];
    assert_eq!(me.id, seen.id);
    assert_eq!(me.state, WorkerState::Stopped);
    assert!(me.running.is_empty(), "{:?}", me.running);
    assert_eq!((me.sim_slots, me.render_slots, me.pid), (1, 2, pid));
    assert!(me.gpus.is_empty());
    assert_eq!(me.ttl_ms, 600, "--lease-ttl 0.6");
    assert!(me.started_ms <= seen.heartbeat_ms && seen.heartbeat_ms <= me.heartbeat_ms);
    assert!(!me.is_dead(u64::MAX), "stopped is not dead");
    assert!(ok.history.iter().chain(&bad.history).all(|r| r.worker == me.id));

    // The records, newest first, each ended.
    let (notes, unreadable) = read_notifications(&q, 10).unwrap();
    assert!(unreadable.is_empty(), "{unreadable:?}");
    assert_eq!(notes.len(), 2, "{notes:?}");
    assert!(notes[0].started_ms >= notes[1].started_ms);
    for n in &notes {
        assert_eq!(n.worker, me.id);
        assert!(n.ended_ms.is_some_and(|e| e >= n.started_ms), "{n:?}");
        assert!(!n.timed_out);
        assert!(q.notifications_dir().join(&n.log).is_file(), "{n:?}");
    }
    let done = notes.iter().find(|n| n.job == ok_id).unwrap();
    assert_eq!((done.state, done.name.as_str()), (JobState::Done, "ok"));
    assert_eq!(done.command, on_done);
    assert_eq!(done.exit, Some(StageExit::Code(0)));
    let failed = notes.iter().find(|n| n.job == bad_id).unwrap();
    assert_eq!((failed.state, failed.name.as_str()), (JobState::Failed, "bad"));
    assert_eq!(failed.command, on_fail);
    assert_eq!(failed.exit, Some(StageExit::Code(7)), "PHYSSPLAT_QUEUE is the queue's root");
    assert!(failed.log.ends_with(&format!("-{bad_id}-failed.log")), "{}", failed.log);
    let out = std::fs::read_to_string(q.notifications_dir().join(&failed.log)).unwrap();
    assert!(out.contains("to the log") && out.contains("exit 3"), "stdout and stderr: {out}");
}

#[test]
fn a_notification_past_its_timeout_is_killed_with_its_group_and_waited_for() {
    use physsplat::farm::read_notifications;
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let q = Queue::at(&queue).unwrap();
    let id = submit(tmp.path(), &queue, &write_tiny_spec(tmp.path(), "slow"), &[]);
    let pid_file = tmp.path().join("sleep.pid");
    // A child of the shell that would outlive it: the whole group is killed.
    let on_done = format!("echo started; sleep 30 & echo $! > '{}'; wait", pid_file.display());
    let args = ["--once", "--on-done", &on_done, "--on-fail", "exit 1", "--notify-timeout", "0.5"];
    let started = Instant::now();
    let out = worker_cmd(&queue, &args).output().unwrap();
    let took = started.elapsed();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(took < Duration::from_secs(20), "the timeout ended it: {took:?}");
    assert_eq!(job(&queue, &id).state, JobState::Done);
    let (notes, _) = read_notifications(&q, 10).unwrap();
    assert_eq!(notes.len(), 1, "{notes:?}");
    let n = &notes[0];
    assert!(n.timed_out, "{n:?}");
    assert_eq!(n.exit, Some(StageExit::Signal(9)));
    let ran = n.ended_ms.expect("the worker waited for it") - n.started_ms;
    assert!((500..20_000).contains(&ran), "ran {ran} ms");
    let log = std::fs::read_to_string(q.notifications_dir().join(&n.log)).unwrap();
    assert_eq!(log.trim(), "started");
    let sleep: u32 = std::fs::read_to_string(&pid_file).unwrap().trim().parse().unwrap();
    wait_until(Duration::from_secs(5), "the group's sleep to die", || !process_alive(sleep));
    assert!(text(&out.stderr).contains("was killed"), "{}", text(&out.stderr));
}

#[test]
fn a_worker_stopped_by_sigterm_waits_for_its_running_notification() {
    use physsplat::farm::{WorkerState, read_notifications, read_workers};
    let tmp = tempfile::tempdir().unwrap();
    let queue = tmp.path().join("queue");
    let q = Queue::at(&queue).unwrap();
    let id = submit(tmp.path(), &queue, &write_tiny_spec(tmp.path(), "late"), &[]);
    let log = tmp.path().join("notified.txt");
    let on_done = format!("sleep 2; echo \"$PHYSSPLAT_JOB_ID late\" >> '{}'", log.display());
    let worker_log = tmp.path().join("worker.log");
    let mut w = spawn_worker(&queue, &["--on-done", &on_done], &worker_log);
    wait_until(Duration::from_secs(30), "the notification to start", || {
        read_notifications(&q, 1).is_ok_and(|(n, _)| n.len() == 1)
    });
    let _ = Command::new("kill").arg("-TERM").arg(w.id().to_string()).status();
    let code = wait_for(&mut w, Duration::from_secs(30), "the stopping worker");
    let worker_text = std::fs::read_to_string(&worker_log).unwrap();
    assert_eq!(code, 0, "{worker_text}");
    // It left only once the command had ended.
    assert_eq!(std::fs::read_to_string(&log).unwrap(), format!("{id} late\n"), "{worker_text}");
    let (notes, _) = read_notifications(&q, 10).unwrap();
    assert_eq!(notes[0].exit, Some(StageExit::Code(0)), "{:?}", notes[0]);
    let workers = read_workers(&q).unwrap().workers;
    assert_eq!(workers.len(), 1);
    assert_eq!(workers[0].state, WorkerState::Stopped);
}
