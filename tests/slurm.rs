//! `physsplat export slurm` against a real one-node Slurm cluster that the test starts itself
//! (`ci/slurm/start.sh`, Debian's Slurm 22.05 without systemd): the simulate job is preempted by
//! `scontrol requeue` after its first checkpoint and warned with USR1 (as `--signal=B:USR1@T`
//! does ahead of a time limit) after it resumed, and the job must still end with the frames and
//! video of a local `physsplat run`, byte for byte.
//!
//! Needs root and the slurmctld, slurmd, slurm-client and munge packages (ci/install-deps.sh
//! installs them); without them the test says why it skips.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// An elastic ball whose simulation takes a few seconds, checkpointing every 3 frames.
const JOB: &str = "[job]\nname = \"s\"\n[scene]\nbuiltin = \"ball\"\ncount = 4000\nmargin = 0.3\n\
    [camera]\nwidth = 64\nheight = 48\n[material]\nmodel = \"elastic\"\nE = 2e5\n\
    [simulation]\ngrid_resolution = 32\ncheckpoint_every = 3\n[output]\nframes = 24\nfps = 12\n\
    keep_frames = true\n";
const FRAMES: u32 = 24;

/// Everything the test waits for must happen within this.
const DEADLINE: Duration = Duration::from_secs(150);

/// Says why the test skips, past the test harness's output capture.
fn skip(why: &str) {
    let _ = writeln!(std::io::stderr(), "skipping the Slurm test: {why}");
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn out_text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Why this machine cannot run a cluster, if it cannot.
fn unavailable() -> Option<String> {
    let uid = Command::new("id").arg("-u").output().ok()?;
    if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
        return Some("not running as root (the Slurm daemons and munged need it)".into());
    }
    let found = |tool: &str| {
        std::env::var_os("PATH")
            .into_iter()
            .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
            .chain([PathBuf::from("/usr/sbin"), PathBuf::from("/sbin")])
            .any(|d| d.join(tool).is_file())
    };
    let missing: Vec<_> =
        ["slurmctld", "slurmd", "sbatch", "munged"].into_iter().filter(|t| !found(t)).collect();
    if !missing.is_empty() {
        return Some(format!(
            "{} not installed (ci/install-deps.sh installs slurmctld slurmd slurm-client munge)",
            missing.join(", ")
        ));
    }
    None
}

/// A running cluster; stopped when dropped, also when the test fails.
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Self {
        let out = Command::new(repo().join("ci/slurm/start.sh")).arg(dir).output().unwrap();
        let cluster = Self { dir: dir.to_path_buf() };
        assert!(out.status.success(), "ci/slurm/start.sh failed:\n{}", out_text(&out));
        cluster
    }

    /// A Slurm client command for this cluster.
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", self.dir.join("slurm.conf"));
        c
    }

    fn run(&self, program: &str, args: &[&str]) -> String {
        let out = self.cmd(program).args(args).output().unwrap();
        assert!(out.status.success(), "{program} {args:?} failed:\n{}", out_text(&out));
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `Key=value` fields of `scontrol show job -o ID`, one map per job (array tasks included).
    fn jobs(&self, id: &str) -> Vec<Vec<(String, String)>> {
        let out = self.cmd("scontrol").args(["show", "job", "-o", id]).output().unwrap();
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|line| {
                line.split_whitespace()
                    .filter_map(|kv| kv.split_once('='))
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect()
            })
            .collect()
    }

    fn field(&self, id: &str, key: &str) -> String {
        self.jobs(id)
            .first()
            .and_then(|j| j.iter().find(|(k, _)| k == key).map(|(_, v)| v.clone()))
            .unwrap_or_default()
    }

    /// The state of every job (array tasks one by one), for messages.
    fn summary(&self) -> String {
        let o = self.cmd("squeue").args(["-t", "all", "-o", "%i %j %T %r"]).output().unwrap();
        out_text(&o)
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(repo().join("ci/slurm/stop.sh")).arg(&self.dir).status();
    }
}

fn physsplat(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat")).args(args).output().unwrap()
}

/// The newest checkpoint's frame in `sim/` (`state-FRAME.mcap`).
fn newest_checkpoint(job_dir: &Path) -> Option<u32> {
    std::fs::read_dir(job_dir.join("sim"))
        .ok()?
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_prefix("state-")?.strip_suffix(".mcap")?.parse().ok()
        })
        .max()
}

/// The frames the runs in a simulate log resumed from, in order.
fn resumed_from(log: &str) -> Vec<u32> {
    const MARK: &str = "resuming from the checkpoint of frame ";
    log.match_indices(MARK)
        .filter_map(|(at, _)| {
            let rest = &log[at + MARK.len()..];
            rest[..rest.find(|c: char| !c.is_ascii_digit())?].parse().ok()
        })
        .collect()
}

fn read_or_empty(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// Every Slurm log of the job, for failure messages.
fn logs(job_dir: &Path) -> String {
    let mut s = String::new();
    if let Ok(entries) = std::fs::read_dir(job_dir.join("logs")) {
        let mut paths: Vec<_> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths.into_iter().filter(|p| p.extension().is_some_and(|e| e == "log")) {
            s += &format!("--- {}\n{}\n", p.display(), read_or_empty(&p));
        }
    }
    s
}

/// Polls `check` until it returns a value; panics with the cluster's state past the deadline.
fn wait_for<T>(
    start: Instant,
    what: &str,
    cluster: &Cluster,
    job_dir: &Path,
    mut check: impl FnMut() -> Option<T>,
) -> T {
    loop {
        if let Some(v) = check() {
            return v;
        }
        if start.elapsed() > DEADLINE {
            panic!(
                "timed out waiting for {what}\n{}\n{}\n{}",
                cluster.summary(),
                logs(job_dir),
                read_or_empty(&cluster.dir.join("log/slurmctld.log"))
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

const FAILED_STATES: [&str; 8] = [
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "NODE_FAIL",
    "OUT_OF_MEMORY",
    "BOOT_FAIL",
    "DEADLINE",
    "PREEMPTED",
];

#[test]
fn a_requeued_and_warned_slurm_job_matches_a_local_run() {
    if let Some(why) = unavailable() {
        skip(&why);
        return;
    }
    let start = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();

    // The reference: the same spec run locally, in one process.
    std::fs::create_dir_all(root.join("local")).unwrap();
    std::fs::write(root.join("local/job.toml"), JOB).unwrap();
    let local = physsplat(&["run", root.join("local/job.toml").to_str().unwrap()]);
    assert!(local.status.success(), "local run failed:\n{}", out_text(&local));
    let local_dir = root.join("local/out/s");
    let local_time = start.elapsed();

    let cluster = Cluster::start(&root.join("slurm"));
    std::fs::create_dir_all(root.join("farm")).unwrap();
    let spec = root.join("farm/job.toml");
    std::fs::write(&spec, JOB).unwrap();
    let job_out = root.join("shared");
    let export_dir = root.join("export");
    let export = physsplat(&[
        "export",
        "slurm",
        spec.to_str().unwrap(),
        "--out",
        export_dir.to_str().unwrap(),
        "--job-out",
        job_out.to_str().unwrap(),
        "--frames-per-task",
        "10",
        "--gres",
        "gpu:1",
        "--time",
        "10",
        "--cpus-per-task",
        "1",
        "--mem",
        "1G",
        "--signal-lead",
        "60",
    ]);
    assert!(export.status.success(), "export failed:\n{}", out_text(&export));
    let job_dir = job_out.join("s");

    let submitted = cluster.run(export_dir.join("submit.sh").to_str().unwrap(), &[]);
    let id_of = |stage: &str| -> String {
        submitted
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{stage} ")))
            .unwrap_or_else(|| panic!("submit.sh printed no {stage} job id:\n{submitted}"))
            .to_string()
    };
    let (sim, render, encode) = (id_of("simulate"), id_of("render"), id_of("encode"));
    assert!(cluster.field(&render, "Dependency").contains(&format!("afterok:{sim}")));
    assert!(cluster.field(&encode, "Dependency").contains(&format!("afterok:{render}")));
    assert_eq!(cluster.field(&sim, "Requeue"), "1", "the simulate job must be requeueable");
    let sim_log = job_dir.join(format!("logs/slurm-simulate-{sim}.log"));

    // Preemption: Slurm's requeue sends SIGTERM to every process of the job.
    let first = wait_for(start, "the first checkpoint", &cluster, &job_dir, || {
        (cluster.field(&sim, "JobState") == "RUNNING").then(|| newest_checkpoint(&job_dir))?
    });
    cluster.run("scontrol", &["requeue", &sim]);

    // The next run resumes; once it has written a newer checkpoint, warn it as a time limit
    // near would (`--signal=B:USR1@T` reaches the batch shell only, like `--batch` here).
    let resumed = wait_for(start, "the resumed run's checkpoint", &cluster, &job_dir, || {
        let log = read_or_empty(&sim_log);
        let from = resumed_from(&log).into_iter().next()?;
        let running =
            cluster.field(&sim, "JobState") == "RUNNING" && cluster.field(&sim, "Restarts") == "1";
        let newest = newest_checkpoint(&job_dir)?;
        (running && newest > from).then_some(newest)
    });
    cluster.run("scancel", &["--batch", "--signal=USR1", &sim]);

    wait_for(start, "the encode job", &cluster, &job_dir, || {
        for id in [&sim, &render, &encode] {
            for job in cluster.jobs(id) {
                let state = job.iter().find(|(k, _)| k == "JobState").map(|(_, v)| v.as_str());
                if let Some(bad) = state.filter(|s| FAILED_STATES.contains(s)) {
                    panic!("job {id} ended {bad}\n{}\n{}", cluster.summary(), logs(&job_dir));
                }
            }
        }
        (cluster.field(&encode, "JobState") == "COMPLETED").then_some(())
    });
    let farm_time = start.elapsed() - local_time;

    // Both interruptions checkpointed, the warned run requeued itself, and both later runs
    // resumed from a checkpoint.
    let log = read_or_empty(&sim_log);
    let from = resumed_from(&log);
    assert_eq!(from.len(), 2, "{log}");
    assert!(from[0] >= first && from[1] >= resumed, "resumed from {from:?}\n{log}");
    assert_eq!(log.matches("checkpoint written at frame").count(), 2, "{log}");
    assert!(log.contains(&format!("requeueing job {sim}")), "{log}");
    assert_eq!(cluster.field(&sim, "Restarts"), "2", "{log}");
    assert_eq!(cluster.field(&sim, "ExitCode"), "0:0");
    let tasks = cluster.jobs(&render);
    assert_eq!(tasks.len(), 3, "24 frames at 10 a task: {}", cluster.summary());
    for t in &tasks {
        assert!(t.contains(&("JobState".into(), "COMPLETED".into())), "{}", cluster.summary());
    }
    assert!(
        read_or_empty(&job_dir.join(format!("logs/slurm-render-{render}_2.log")))
            .contains("rendered 4 frames"),
        "the last task renders frames 20-23\n{}",
        logs(&job_dir)
    );

    for k in 0..FRAMES {
        let name = format!("frames/{k:05}.png");
        let a = std::fs::read(local_dir.join(&name)).unwrap();
        let b = std::fs::read(job_dir.join(&name)).unwrap();
        assert!(a == b, "frame {k} differs from the local run");
    }
    let a = std::fs::read(local_dir.join("video.mp4")).unwrap();
    let b = std::fs::read(job_dir.join("video.mp4")).unwrap();
    assert!(a == b, "the video differs from the local run ({} vs {} bytes)", a.len(), b.len());

    let _ = writeln!(
        std::io::stderr(),
        "slurm test: local run {:.1} s, farm run {:.1} s (first checkpoint frame {first}, \
         warned after frame {resumed})",
        local_time.as_secs_f64(),
        farm_time.as_secs_f64()
    );
}
