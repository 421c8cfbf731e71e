//! Exports of a job to farm managers: Slurm batch scripts (`simulate.sbatch`, `render.sbatch`,
//! `encode.sbatch`, `submit.sh`) and an Open Job Description job template (`job.template.yaml`).
//!
//! Text generation only: the caller resolves the paths (all absolute, on storage every node
//! shares) and writes the files. The scripts run the same idempotent stage commands as a local
//! run, so a farm job gives the same frames and video as `physsplat run`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What a farm needs to know about a job to run its stages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// `job.name`; the job's folder is `<job_out>/<job_name>/`.
    pub job_name: String,
    /// The job spec, absolute.
    pub spec: PathBuf,
    /// The folder that receives `<job_name>/` (the stages' `--out`), absolute.
    pub job_out: PathBuf,
    /// The physsplat binary every node runs, absolute.
    pub physsplat: PathBuf,
    /// `output.frames`.
    pub frames: u32,
    /// Frames per render task.
    pub frames_per_task: u32,
    /// The job has a `[material]`, so a simulate stage.
    pub simulate: bool,
    /// `output.video`: an encode stage.
    pub encode: bool,
    /// `output.keep_frames`: without it, the frames are removed once the video is written.
    pub keep_frames: bool,
    /// `render.backend = "gpu"`: each render task asks for a GPU unless told otherwise.
    pub render_on_gpu: bool,
    /// `simulation.backend = "gpu"`: the simulate job asks for a GPU unless `--gres` says what.
    pub simulate_on_gpu: bool,
    /// Arguments every stage gets after the spec: the export's `--set KEY.PATH=VALUE` overrides
    /// and `--preview`.
    pub spec_args: Vec<String>,
}

impl Plan {
    /// `<job_out>/<job_name>/`.
    pub fn job_dir(&self) -> PathBuf {
        self.job_out.join(&self.job_name)
    }

    /// Number of render tasks.
    pub fn render_tasks(&self) -> u32 {
        self.frames.div_ceil(self.frames_per_task.max(1))
    }

    /// The inclusive frame range of render task `task`.
    pub fn task_frames(&self, task: u32) -> (u32, u32) {
        let first = task * self.frames_per_task;
        (first, (first + self.frames_per_task - 1).min(self.frames - 1))
    }
}

/// Slurm settings passed through to the batch scripts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    /// Generic resources of the simulate job only (e.g. `gpu:1`).
    pub gres: Option<String>,
    /// Generic resources of each render task (default `gpu:1` when the spec renders on the GPU).
    pub render_gres: Option<String>,
    /// Time limit of each job, in any form sbatch takes (`MM`, `HH:MM:SS`, `D-HH`).
    pub time: Option<String>,
    pub cpus_per_task: Option<u32>,
    /// Memory per node, in any form sbatch takes (`16G`).
    pub mem: Option<String>,
    /// Seconds before the time limit at which Slurm warns the simulate job (USR1), so that it can
    /// checkpoint and requeue itself.
    pub signal_lead: u32,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        Self {
            partition: None,
            gres: None,
            render_gres: None,
            time: None,
            cpus_per_task: None,
            mem: None,
            signal_lead: 120,
        }
    }
}

/// Open Job Description settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpenJdOptions {
    /// Seconds between the cancel notice (SIGTERM) to the simulate step and its termination: the
    /// time physsplat has to finish a frame and write a checkpoint. OpenJD allows 1 to 600.
    pub notify_period: u32,
}

impl Default for OpenJdOptions {
    fn default() -> Self {
        Self { notify_period: 120 }
    }
}

/// One file of an export.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportFile {
    /// File name inside the export folder.
    pub name: &'static str,
    pub contents: String,
    /// Scripts are made executable.
    pub executable: bool,
}

/// Why an export cannot be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExportError {
    #[error("{what} `{}` is not an absolute path; farm nodes need absolute paths", path.display())]
    Relative { what: &'static str, path: PathBuf },
    #[error("{what} `{}` is not valid UTF-8", path.display())]
    NotUtf8 { what: &'static str, path: PathBuf },
    #[error("{what} `{value}` cannot be written into {target}: it contains {why}")]
    Unusable { what: &'static str, value: String, target: &'static str, why: String },
    #[error("the job has no frames to render")]
    NoFrames,
    #[error("--frames-per-task must be at least 1")]
    NoFramesPerTask,
    #[error("--notify-period must be between 1 and 600 seconds (OpenJD's limits), not {0}")]
    NotifyPeriod(u32),
    #[error(
        "--time `{0}` is not a Slurm time limit; give minutes (`90`), `MM:SS`, `HH:MM:SS`, \
         `D-HH`, `D-HH:MM` or `D-HH:MM:SS` (e.g. `2:00:00`), or `unlimited`"
    )]
    TimeLimit(String),
}

/// Whether `t` is a time limit sbatch accepts: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`, `D-H:M:S` (each
/// part digits), or `infinite`/`unlimited`. sbatch would refuse anything else only when the
/// scripts are submitted, after the export looked fine.
fn is_slurm_time(t: &str) -> bool {
    if t.eq_ignore_ascii_case("infinite") || t.eq_ignore_ascii_case("unlimited") {
        return true;
    }
    let digits = |p: &str| !p.is_empty() && p.len() <= 9 && p.bytes().all(|b| b.is_ascii_digit());
    let (days, rest) = match t.split_once('-') {
        Some((d, rest)) => (Some(d), rest),
        None => (None, t),
    };
    // Without days the parts are M[:S] or H:M:S, with them H[:M[:S]]: three at most either way.
    let parts: Vec<&str> = rest.split(':').collect();
    days.is_none_or(digits) && parts.len() <= 3 && parts.iter().all(|p| digits(p))
}

/// A path as UTF-8 text, absolute.
fn path_text<'a>(what: &'static str, path: &'a Path) -> Result<&'a str, ExportError> {
    if !path.is_absolute() {
        return Err(ExportError::Relative { what, path: path.to_path_buf() });
    }
    path.to_str().ok_or_else(|| ExportError::NotUtf8 { what, path: path.to_path_buf() })
}

/// Control characters break a line-based file whatever the quoting.
fn check_no_control(
    what: &'static str,
    value: &str,
    target: &'static str,
) -> Result<(), ExportError> {
    match value.chars().find(|c| c.is_control()) {
        Some(c) => Err(ExportError::Unusable {
            what,
            value: value.escape_debug().to_string(),
            target,
            why: format!("the control character {c:?}"),
        }),
        None => Ok(()),
    }
}

/// `#SBATCH` lines are split on blanks without shell quoting, and `%` starts a file-name pattern.
fn check_sbatch_token(what: &'static str, value: &str) -> Result<(), ExportError> {
    const TARGET: &str = "an #SBATCH line";
    check_no_control(what, value, TARGET)?;
    if value.is_empty() {
        return Err(ExportError::Unusable {
            what,
            value: String::new(),
            target: TARGET,
            why: "nothing".into(),
        });
    }
    if let Some(c) = value.chars().find(|c| c.is_whitespace() || "'\"\\%".contains(*c)) {
        return Err(ExportError::Unusable {
            what,
            value: value.to_string(),
            target: TARGET,
            why: format!("{c:?}; choose a path or value without blanks, quotes, `\\` or `%`"),
        });
    }
    Ok(())
}

/// Quotes `s` for bash: single quotes, with each `'` written as `'\''`.
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// `s` as one bash word: as it is when it holds only characters bash takes literally, else
/// quoted.
fn shell_word(s: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c);
    if !s.is_empty() && s.chars().all(plain) { s.to_string() } else { shell_quote(s) }
}

/// The plan's spec arguments as they follow `"$spec"` in a script: ` --set 'a.b=[1, 0]'`.
fn script_spec_args(plan: &Plan) -> String {
    plan.spec_args.iter().map(|a| format!(" {}", shell_word(a))).collect()
}

/// Spec arguments must fit on the command line of a script or template.
fn check_spec_args(plan: &Plan, target: &'static str) -> Result<(), ExportError> {
    for a in &plan.spec_args {
        check_no_control("the override", a, target)?;
    }
    Ok(())
}

/// Quotes `s` as a YAML single-quoted scalar.
fn yaml_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}

/// `start-end:step` (or just `start`) as an OpenJD range expression.
fn progression(start: u32, step: u32, count: u32) -> String {
    if count == 1 {
        start.to_string()
    } else {
        format!("{start}-{}:{step}", start + step * (count - 1))
    }
}

fn check_plan(plan: &Plan) -> Result<(), ExportError> {
    if plan.frames == 0 {
        return Err(ExportError::NoFrames);
    }
    if plan.frames_per_task == 0 {
        return Err(ExportError::NoFramesPerTask);
    }
    Ok(())
}

/// Paths of a plan, checked and quoted once.
struct Paths {
    physsplat: String,
    spec: String,
    job_out: String,
    job_dir: String,
}

impl Paths {
    fn of(plan: &Plan, target: &'static str) -> Result<Self, ExportError> {
        let text = |what, p: &Path| -> Result<String, ExportError> {
            let t = path_text(what, p)?;
            check_no_control(what, t, target)?;
            Ok(t.to_string())
        };
        Ok(Self {
            physsplat: text("the physsplat binary", &plan.physsplat)?,
            spec: text("the job spec", &plan.spec)?,
            job_out: text("the job output folder", &plan.job_out)?,
            job_dir: text("the job folder", &plan.job_dir())?,
        })
    }
}

/// The Slurm export: `simulate.sbatch` (when the job simulates), `render.sbatch`,
/// `encode.sbatch` (when it makes a video) and `submit.sh`, which submits them in order with
/// `afterok` dependencies. `export_dir` is where the files will be written (absolute), since
/// `submit.sh` names the scripts by absolute path.
pub fn slurm(
    plan: &Plan,
    opts: &SlurmOptions,
    export_dir: &Path,
) -> Result<Vec<ExportFile>, ExportError> {
    check_plan(plan)?;
    check_spec_args(plan, "a batch script")?;
    let paths = Paths::of(plan, "a batch script")?;
    let export_dir = path_text("the export folder", export_dir)?.to_string();
    check_no_control("the export folder", &export_dir, "submit.sh")?;
    check_sbatch_token("the job folder", &paths.job_dir)?;
    if let Some(t) = &opts.time
        && !is_slurm_time(t)
    {
        return Err(ExportError::TimeLimit(t.escape_debug().to_string()));
    }
    for (what, v) in [
        ("--partition", &opts.partition),
        ("--gres", &opts.gres),
        ("--render-gres", &opts.render_gres),
        ("--time", &opts.time),
        ("--mem", &opts.mem),
    ] {
        if let Some(v) = v {
            check_sbatch_token(what, v)?;
        }
    }

    let mut files = Vec::new();
    if plan.simulate {
        files.push(ExportFile {
            name: "simulate.sbatch",
            contents: simulate_sbatch(plan, opts, &paths),
            executable: true,
        });
    }
    files.push(ExportFile {
        name: "render.sbatch",
        contents: render_sbatch(plan, opts, &paths),
        executable: true,
    });
    if plan.encode {
        files.push(ExportFile {
            name: "encode.sbatch",
            contents: encode_sbatch(plan, opts, &paths),
            executable: true,
        });
    }
    files.push(ExportFile {
        name: "submit.sh",
        contents: submit_sh(plan, &paths, &export_dir),
        executable: true,
    });
    Ok(files)
}

/// `#SBATCH` lines every stage shares.
fn sbatch_header(
    plan: &Plan,
    opts: &SlurmOptions,
    paths: &Paths,
    stage: &str,
    log: &str,
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "#SBATCH --job-name=physsplat-{}-{stage}", plan.job_name);
    let _ = writeln!(s, "#SBATCH --chdir={}", paths.job_dir);
    let _ = writeln!(s, "#SBATCH --output={}/logs/{log}", paths.job_dir);
    // A requeued job keeps its id, so its runs append to one log.
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str("#SBATCH --requeue\n");
    if let Some(p) = &opts.partition {
        let _ = writeln!(s, "#SBATCH --partition={p}");
    }
    if let Some(t) = &opts.time {
        let _ = writeln!(s, "#SBATCH --time={t}");
    }
    if let Some(c) = opts.cpus_per_task {
        let _ = writeln!(s, "#SBATCH --cpus-per-task={c}");
    }
    if let Some(m) = &opts.mem {
        let _ = writeln!(s, "#SBATCH --mem={m}");
    }
    s
}

/// The shell variables every stage script starts with.
fn script_variables(paths: &Paths) -> String {
    format!(
        "physsplat={}\nspec={}\nout={}\n",
        shell_quote(&paths.physsplat),
        shell_quote(&paths.spec),
        shell_quote(&paths.job_out)
    )
}

const EXIT_CODES_DOC: &str = "\
# Exit codes: 0 done. 2 (invalid spec), 3 (bad input data), 4 (simulation unstable): failed, never
# worth retrying as is. 1 (transient) and 76 (GPU error, try another node): failed, worth retrying:
# run submit.sh again; every stage resumes where it stopped. 75: interrupted after a checkpoint.
";

fn simulate_sbatch(plan: &Plan, opts: &SlurmOptions, paths: &Paths) -> String {
    let mut s = String::from("#!/bin/bash\n");
    let _ = write!(
        s,
        "\
# physsplat job `{name}`, stage 1: simulate, as a requeueable Slurm job. Written by
# `physsplat export slurm`; submit.sh submits it with the render and encode stages.
#
# Slurm's warning ahead of the time limit (--signal=B:USR1, to this shell only) is passed on to
# physsplat, which finishes the frame in progress, writes a checkpoint and exits 75; the script
# then requeues the job and exits 0, and the next run resumes from that checkpoint.
# `scancel --batch --signal=USR1 ID` does the same by hand (not --full: a second signal makes
# physsplat stop at once, without a checkpoint). On a requeue, a preemption, a cancel or the time
# limit itself, Slurm sends SIGTERM to every process of the job, physsplat included, which then
# checkpoints the same way (KillWait must leave it the time for a frame); this shell keeps waiting
# for it and Slurm requeues the job or not.
#
{EXIT_CODES_DOC}",
        name = plan.job_name
    );
    s.push_str(&sbatch_header(plan, opts, paths, "simulate", "slurm-simulate-%j.log"));
    let _ = writeln!(s, "#SBATCH --signal=B:USR1@{}", opts.signal_lead);
    let gres = opts.gres.clone().or_else(|| plan.simulate_on_gpu.then(|| "gpu:1".into()));
    if let Some(g) = gres {
        let _ = writeln!(s, "#SBATCH --gres={g}");
    }
    s.push_str("\nset -u\n");
    s.push_str(&script_variables(paths));
    s.push_str(&SIMULATE_BODY.replace("{SPEC_ARGS}", &script_spec_args(plan)));
    s
}

const SIMULATE_BODY: &str = r#"
child=
warned=0
forwarded=0
# Passes the warning on once: a second signal would end physsplat without a checkpoint.
pass_usr1() {
    if [ -n "$child" ] && [ "$forwarded" = 0 ]; then
        forwarded=1
        kill -USR1 "$child" 2>/dev/null || true
    fi
}
trap 'warned=1; pass_usr1' USR1
# Slurm has signalled physsplat itself; this shell must outlive it, because Slurm kills what is
# left of the job once the batch shell exits.
trap ':' TERM INT

"$physsplat" --progress plain simulate "$spec"{SPEC_ARGS} --out "$out" &
child=$!
# A warning that came before physsplat started.
if [ "$warned" = 1 ]; then pass_usr1; fi

rc=
while :; do
    wait "$child"
    status=$?
    # A trapped signal ends `wait` early (128+n) while physsplat runs on.
    if kill -0 "$child" 2>/dev/null; then continue; fi
    rc=$status
    if [ "$status" -gt 128 ]; then
        # physsplat may have exited while the trap ran; bash keeps its status for one more `wait`.
        wait "$child" 2>/dev/null
        status=$?
        if [ "$status" -ne 127 ]; then rc=$status; fi
    fi
    break
done

case "$rc" in
    0) exit 0 ;;
    75)
        if [ "$warned" = 1 ] && [ -n "${SLURM_JOB_ID:-}" ]; then
            echo "physsplat: checkpoint written ahead of the time limit; requeueing job $SLURM_JOB_ID" >&2
            # The requeue sends SIGTERM to this shell as well; the trap above ignores it.
            if scontrol requeue "$SLURM_JOB_ID"; then exit 0; fi
            echo "physsplat: the requeue failed; submit again and the simulation resumes from its checkpoint" >&2
        fi
        exit 75
        ;;
    1 | 76)
        echo "physsplat: simulate failed with exit $rc, worth retrying: run submit.sh again (it resumes from the last checkpoint)" >&2
        exit "$rc"
        ;;
    *) exit "$rc" ;;
esac
"#;

fn render_sbatch(plan: &Plan, opts: &SlurmOptions, paths: &Paths) -> String {
    let tasks = plan.render_tasks();
    let mut s = String::from("#!/bin/bash\n");
    let _ = write!(
        s,
        "\
# physsplat job `{name}`, stage 2: render, as a Slurm job array of {tasks} task(s), each
# rendering {fpt} frame(s) of {frames}. Written by `physsplat export slurm`; submit.sh submits it
# after the simulate job succeeded. A task skips frames already rendered from the same inputs, so
# a requeued or repeated task only renders what is missing.
#
{EXIT_CODES_DOC}",
        name = plan.job_name,
        fpt = plan.frames_per_task,
        frames = plan.frames,
    );
    s.push_str(&sbatch_header(plan, opts, paths, "render", "slurm-render-%A_%a.log"));
    let _ = writeln!(s, "#SBATCH --array=0-{}", tasks - 1);
    let render_gres =
        opts.render_gres.clone().or_else(|| plan.render_on_gpu.then(|| "gpu:1".into()));
    if let Some(g) = render_gres {
        let _ = writeln!(s, "#SBATCH --gres={g}");
    }
    // Without it, a failed simulate leaves this job pending forever.
    s.push_str("#SBATCH --kill-on-invalid-dep=yes\n");
    s.push_str("\nset -u\n");
    s.push_str(&script_variables(paths));
    let _ = write!(
        s,
        "frames={frames}\nframes_per_task={fpt}\n",
        frames = plan.frames,
        fpt = plan.frames_per_task
    );
    s.push_str(&RENDER_BODY.replace("{SPEC_ARGS}", &script_spec_args(plan)));
    s
}

const RENDER_BODY: &str = r#"
task=${SLURM_ARRAY_TASK_ID:?render.sbatch runs as a job array: submit it with submit.sh}
first=$((task * frames_per_task))
last=$((first + frames_per_task - 1))
if [ "$last" -ge "$frames" ]; then last=$((frames - 1)); fi

# Exit 1 is transient (a file system hiccup, a sibling task writing beside this one); the render
# skips the frames it already has, so trying again costs little.
for attempt in 1 2 3; do
    "$physsplat" --progress plain render "$spec"{SPEC_ARGS} --frames "$first-$last" --out "$out"
    rc=$?
    if [ "$rc" -ne 1 ] || [ "$attempt" -eq 3 ]; then exit "$rc"; fi
    echo "physsplat: rendering frames $first-$last failed with exit 1 (transient); trying again in 5 s" >&2
    sleep 5
done
"#;

fn encode_sbatch(plan: &Plan, opts: &SlurmOptions, paths: &Paths) -> String {
    let mut s = String::from("#!/bin/bash\n");
    let _ = write!(
        s,
        "\
# physsplat job `{name}`, stage 3: encode the frames into video.mp4. Written by
# `physsplat export slurm`; submit.sh submits it after every render task succeeded.
#
{EXIT_CODES_DOC}",
        name = plan.job_name
    );
    s.push_str(&sbatch_header(plan, opts, paths, "encode", "slurm-encode-%j.log"));
    s.push_str("#SBATCH --kill-on-invalid-dep=yes\n");
    s.push_str("\nset -u\n");
    s.push_str(&script_variables(paths));
    let _ = writeln!(
        s,
        "\n\"$physsplat\" --progress plain encode \"$spec\"{} --out \"$out\" || exit $?",
        script_spec_args(plan)
    );
    if !plan.keep_frames {
        let _ = write!(
            s,
            "# output.keep_frames is off: the frames go once the video is written, as with `physsplat run`.\n\
             rm -rf -- {}\n",
            shell_quote(&format!("{}/frames", paths.job_dir))
        );
    }
    s
}

fn submit_sh(plan: &Plan, paths: &Paths, export_dir: &str) -> String {
    let mut s = String::from("#!/usr/bin/env bash\n");
    let stages = match (plan.simulate, plan.encode) {
        (true, true) => "simulate, then render (a job array), then encode",
        (true, false) => "simulate, then render (a job array)",
        (false, true) => "render (a job array), then encode",
        (false, false) => "render (a job array)",
    };
    let _ = write!(
        s,
        "\
# Submits physsplat job `{name}` to Slurm: {stages}, each once the one before succeeded
# (afterok). Written by `physsplat export slurm`. Arguments go to every sbatch (e.g.
# --account=A --qos=Q). Prints one `STAGE JOBID` line per job. Outputs go to {job_dir}/.
set -euo pipefail
",
        name = plan.job_name,
        job_dir = paths.job_dir
    );
    let _ = writeln!(s, "export_dir={}", shell_quote(export_dir));
    // Slurm cannot open the log of a job whose folder does not exist.
    let _ = writeln!(s, "mkdir -p {}", shell_quote(&format!("{}/logs", paths.job_dir)));
    s.push_str(
        r#"
submitted=()
# Prints the id of the job that `sbatch --parsable` submitted (`ID` or `ID;CLUSTER`).
submit() {
    local stage=$1 id
    shift
    if ! id=$(sbatch --parsable "$@"); then
        echo "submit.sh: submitting the $stage job failed${submitted[*]:+; cancel the jobs already submitted with: scancel ${submitted[*]}}" >&2
        exit 1
    fi
    id=${id%%;*}
    submitted+=("$id")
    echo "$stage $id"
    last_id=$id
}
"#,
    );
    let mut after = None;
    if plan.simulate {
        s.push_str("submit simulate \"$@\" \"$export_dir/simulate.sbatch\"\n");
        s.push_str("simulate=$last_id\n");
        after = Some("simulate");
    }
    match after {
        Some(dep) => {
            let _ = writeln!(
                s,
                "submit render --dependency=afterok:\"${dep}\" \"$@\" \"$export_dir/render.sbatch\""
            );
        }
        None => s.push_str("submit render \"$@\" \"$export_dir/render.sbatch\"\n"),
    }
    s.push_str("render=$last_id\n");
    if plan.encode {
        // afterok on an array job waits for every task of it.
        s.push_str(
            "submit encode --dependency=afterok:\"$render\" \"$@\" \"$export_dir/encode.sbatch\"\n",
        );
    }
    s
}

/// The Open Job Description export: a job template (`job.template.yaml`, specification
/// `jobtemplate-2023-09`) with the steps simulate → render (one task per frame range) → encode, and
/// the values of its path parameters (`parameters.json`). OpenJD allows a PATH parameter only a
/// default inside the template's folder, so the template has none and the absolute paths travel
/// beside it: `openjd run job.template.yaml -p file://parameters.json ...`.
pub fn openjd(plan: &Plan, opts: &OpenJdOptions) -> Result<Vec<ExportFile>, ExportError> {
    check_plan(plan)?;
    if !(1..=600).contains(&opts.notify_period) {
        return Err(ExportError::NotifyPeriod(opts.notify_period));
    }
    let paths = Paths::of(plan, "a job template")?;
    check_spec_args(plan, "a job template")?;
    for a in &plan.spec_args {
        if a.contains("{{") {
            return Err(ExportError::Unusable {
                what: "the override",
                value: a.clone(),
                target: "a job template",
                why: "`{{`, which starts an OpenJD expression".into(),
            });
        }
    }
    for (what, p) in [
        ("the physsplat binary", &paths.physsplat),
        ("the job spec", &paths.spec),
        ("the job output folder", &paths.job_out),
    ] {
        // `{{` starts a format-string expression; defaults are limited to 1024 characters.
        if p.contains("{{") || p.len() > 1024 {
            return Err(ExportError::Unusable {
                what,
                value: p.clone(),
                target: "a job template",
                why: "`{{` or more than 1024 characters".into(),
            });
        }
    }
    let parameters = serde_json::json!({
        "Physsplat": paths.physsplat,
        "JobSpec": paths.spec,
        "JobOut": paths.job_out,
    });
    Ok(vec![
        ExportFile {
            name: "job.template.yaml",
            contents: openjd_template(plan, opts),
            executable: false,
        },
        ExportFile {
            name: "parameters.json",
            contents: format!("{parameters:#}\n"),
            executable: false,
        },
    ])
}

fn openjd_template(plan: &Plan, opts: &OpenJdOptions) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        "\
# Open Job Description job template for physsplat job `{name}`, written by `physsplat export
# openjd`. Steps: {steps}. The job's folder is JobOut/{name}/, on storage every worker shares.
# physsplat exits 75 when the simulate step is cancelled after it wrote a checkpoint: a retry of
# the task resumes from it. 1 (transient) and 76 (GPU error) are worth retrying; 2, 3 and 4 are not.
# The path parameters have no defaults (OpenJD allows none outside the template's folder): their
# values are in parameters.json beside it, e.g.
#   openjd run job.template.yaml -p file://parameters.json --step {last} --run-dependencies
specificationVersion: 'jobtemplate-2023-09'
name: {job}
description: {description}
parameterDefinitions:
- name: Physsplat
  type: PATH
  objectType: FILE
  dataFlow: NONE
  description: 'The physsplat binary, as every worker sees it.'
- name: JobSpec
  type: PATH
  objectType: FILE
  dataFlow: IN
  description: 'The job spec (TOML).'
- name: JobOut
  type: PATH
  objectType: DIRECTORY
  dataFlow: OUT
  description: 'The folder that receives the job folder (the stages'' --out).'
steps:
",
        name = plan.job_name,
        steps = match (plan.simulate, plan.encode) {
            (true, true) => "simulate, render, encode",
            (true, false) => "simulate, render",
            (false, true) => "render, encode",
            (false, false) => "render",
        },
        job = yaml_quote(&format!("physsplat {}", plan.job_name)),
        description = yaml_quote(&format!(
            "Simulates, renders and encodes physsplat job {} ({} frames).",
            plan.job_name, plan.frames
        )),
        last = if plan.encode { "encode" } else { "render" },
    );
    let action = |s: &mut String, stage: &str, extra: &[&str]| {
        s.push_str("  script:\n    actions:\n      onRun:\n");
        s.push_str("        command: '{{Param.Physsplat}}'\n        args:\n");
        let mut args = vec!["--progress", "openjd", stage, "{{Param.JobSpec}}"];
        args.extend(plan.spec_args.iter().map(String::as_str));
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", "{{Param.JobOut}}"]);
        for a in args {
            let _ = writeln!(s, "        - {}", yaml_quote(a));
        }
    };
    let mut previous: Option<&str> = None;
    if plan.simulate {
        s.push_str("- name: simulate\n");
        action(&mut s, "simulate", &[]);
        // SIGTERM first: physsplat finishes the frame and writes a checkpoint before it exits.
        let _ = write!(
            s,
            "        cancelation:\n          mode: NOTIFY_THEN_TERMINATE\n          notifyPeriodInSeconds: {}\n",
            opts.notify_period
        );
        previous = Some("simulate");
    }
    s.push_str("- name: render\n");
    if let Some(p) = previous {
        let _ = write!(s, "  dependencies:\n  - dependsOn: {p}\n");
    }
    // Two task parameters combined one to one, as range expressions: no limit on the task count.
    let tasks = plan.render_tasks();
    let fpt = plan.frames_per_task;
    let firsts = progression(0, fpt, tasks);
    let lasts = if tasks == 1 {
        (plan.frames - 1).to_string()
    } else {
        format!("{},{}", progression(fpt - 1, fpt, tasks - 1), plan.frames - 1)
    };
    let _ = write!(
        s,
        "  parameterSpace:\n    taskParameterDefinitions:\n\
         \x20   - name: First\n      type: INT\n      range: {}\n\
         \x20   - name: Last\n      type: INT\n      range: {}\n\
         \x20   combination: '(First, Last)'\n",
        yaml_quote(&firsts),
        yaml_quote(&lasts)
    );
    action(&mut s, "render", &["--frames", "{{Task.Param.First}}-{{Task.Param.Last}}"]);
    if plan.encode {
        s.push_str("- name: encode\n  dependencies:\n  - dependsOn: render\n");
        action(&mut s, "encode", &[]);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(frames: u32, fpt: u32) -> Plan {
        Plan {
            job_name: "s".into(),
            spec: "/shared/jobs/s.toml".into(),
            job_out: "/shared/out".into(),
            physsplat: "/opt/physsplat/bin/physsplat".into(),
            frames,
            frames_per_task: fpt,
            simulate: true,
            encode: true,
            keep_frames: true,
            render_on_gpu: false,
            simulate_on_gpu: false,
            spec_args: vec![],
        }
    }

    fn file<'a>(files: &'a [ExportFile], name: &str) -> &'a str {
        &files.iter().find(|f| f.name == name).unwrap().contents
    }

    #[test]
    fn spec_overrides_reach_every_stage_command() {
        let mut p = plan(20, 10);
        p.spec_args =
            vec!["--set".into(), "render.background=[1, 0, 0]".into(), "--preview".into()];
        let files = slurm(&p, &SlurmOptions::default(), Path::new("/shared/export")).unwrap();
        for name in ["simulate.sbatch", "render.sbatch", "encode.sbatch"] {
            let text = file(&files, name);
            assert!(
                text.contains("\"$spec\" --set 'render.background=[1, 0, 0]' --preview --"),
                "{name}: {text}"
            );
        }
        let files = openjd(&p, &OpenJdOptions::default()).unwrap();
        let t = file(&files, "job.template.yaml");
        let args = "- '{{Param.JobSpec}}'\n        - '--set'\n        - 'render.background=[1, 0, 0]'\n        - '--preview'\n";
        assert_eq!(t.matches(args).count(), 3, "{t}");
        // What a template or script cannot hold is refused, naming it.
        p.spec_args = vec!["--set".into(), "job.name={{x}}".into()];
        let e = openjd(&p, &OpenJdOptions::default()).unwrap_err().to_string();
        assert!(e.contains("the override `job.name={{x}}`"), "{e}");
        p.spec_args = vec!["--set".into(), "job.name=a\nb".into()];
        assert!(slurm(&p, &SlurmOptions::default(), Path::new("/e")).is_err());
    }

    #[test]
    fn task_ranges_cover_every_frame_once() {
        for (frames, fpt) in [(24, 8), (25, 8), (1, 1), (7, 10), (100, 1)] {
            let p = plan(frames, fpt);
            let mut next = 0;
            for t in 0..p.render_tasks() {
                let (a, b) = p.task_frames(t);
                assert_eq!(a, next);
                assert!(b >= a && b < frames);
                next = b + 1;
            }
            assert_eq!(next, frames, "{frames} frames by {fpt}");
        }
    }

    #[test]
    fn slurm_scripts_carry_the_options_and_dependencies() {
        let opts = SlurmOptions {
            partition: Some("gpu".into()),
            gres: Some("gpu:1".into()),
            time: Some("2:00:00".into()),
            cpus_per_task: Some(8),
            mem: Some("16G".into()),
            signal_lead: 300,
            ..SlurmOptions::default()
        };
        let files = slurm(&plan(25, 8), &opts, Path::new("/shared/export")).unwrap();
        let names: Vec<_> = files.iter().map(|f| f.name).collect();
        assert_eq!(names, ["simulate.sbatch", "render.sbatch", "encode.sbatch", "submit.sh"]);
        let sim = file(&files, "simulate.sbatch");
        for line in [
            "#SBATCH --requeue",
            "#SBATCH --signal=B:USR1@300",
            "#SBATCH --open-mode=append",
            "#SBATCH --gres=gpu:1",
            "#SBATCH --partition=gpu",
            "#SBATCH --time=2:00:00",
            "#SBATCH --cpus-per-task=8",
            "#SBATCH --mem=16G",
            "#SBATCH --output=/shared/out/s/logs/slurm-simulate-%j.log",
            "physsplat='/opt/physsplat/bin/physsplat'",
            "\"$physsplat\" --progress plain simulate \"$spec\" --out \"$out\" &",
        ] {
            assert!(sim.lines().any(|l| l == line), "simulate.sbatch lacks `{line}`:\n{sim}");
        }
        let render = file(&files, "render.sbatch");
        assert!(render.contains("#SBATCH --array=0-3\n"), "{render}");
        assert!(!render.contains("--gres"), "a CPU render asks for no GPU");
        // A spec that renders on the GPU asks for one per render task, unless told otherwise.
        let on_gpu = Plan { render_on_gpu: true, ..plan(25, 8) };
        let files = slurm(&on_gpu, &opts, Path::new("/shared/export")).unwrap();
        assert!(file(&files, "render.sbatch").contains("#SBATCH --gres=gpu:1\n"));
        let two = SlurmOptions { render_gres: Some("gpu:a100:2".into()), ..opts.clone() };
        let files = slurm(&on_gpu, &two, Path::new("/shared/export")).unwrap();
        assert!(file(&files, "render.sbatch").contains("#SBATCH --gres=gpu:a100:2\n"));
        // A spec that simulates on the GPU asks for one for the simulate job, unless --gres
        // says what.
        let cpu_opts = SlurmOptions { gres: None, ..opts.clone() };
        let files = slurm(&plan(25, 8), &cpu_opts, Path::new("/shared/export")).unwrap();
        assert!(
            !file(&files, "simulate.sbatch").contains("--gres"),
            "a CPU simulation asks for no GPU"
        );
        let sim_gpu = Plan { simulate_on_gpu: true, ..plan(25, 8) };
        let files = slurm(&sim_gpu, &cpu_opts, Path::new("/shared/export")).unwrap();
        assert!(file(&files, "simulate.sbatch").contains("#SBATCH --gres=gpu:1\n"));
        let files = slurm(&sim_gpu, &opts, Path::new("/shared/export")).unwrap();
        assert_eq!(file(&files, "simulate.sbatch").matches("--gres").count(), 1);
        assert!(render.contains("frames=25\nframes_per_task=8\n"));
        let submit = file(&files, "submit.sh");
        assert!(submit.contains("--dependency=afterok:\"$simulate\""), "{submit}");
        assert!(submit.contains("--dependency=afterok:\"$render\""), "{submit}");
        assert!(submit.contains("export_dir='/shared/export'"));
        // sbatch reads directives only up to the first command.
        for f in &files {
            let first_command = f
                .contents
                .lines()
                .position(|l| !l.is_empty() && !l.starts_with('#'))
                .unwrap_or(usize::MAX);
            let last_directive = f
                .contents
                .lines()
                .enumerate()
                .filter(|(_, l)| l.starts_with("#SBATCH"))
                .last()
                .map(|(i, _)| i);
            assert!(last_directive.is_none_or(|d| d < first_command), "{}", f.name);
        }
    }

    #[test]
    fn jobs_without_simulation_or_video_drop_those_stages() {
        let mut p = plan(10, 4);
        p.simulate = false;
        p.encode = false;
        let files = slurm(&p, &SlurmOptions::default(), Path::new("/e")).unwrap();
        let names: Vec<_> = files.iter().map(|f| f.name).collect();
        assert_eq!(names, ["render.sbatch", "submit.sh"]);
        assert!(!file(&files, "submit.sh").contains("--dependency"));
        let t =
            file(&openjd(&p, &OpenJdOptions::default()).unwrap(), "job.template.yaml").to_string();
        assert!(!t.contains("dependsOn") && !t.contains("- name: simulate"), "{t}");
    }

    #[test]
    fn frames_are_removed_after_encoding_only_without_keep_frames() {
        let mut p = plan(10, 4);
        let opts = SlurmOptions::default();
        assert!(
            !file(&slurm(&p, &opts, Path::new("/e")).unwrap(), "encode.sbatch").contains("rm ")
        );
        p.keep_frames = false;
        let enc = slurm(&p, &opts, Path::new("/e")).unwrap();
        assert!(file(&enc, "encode.sbatch").contains("rm -rf -- '/shared/out/s/frames'\n"));
    }

    #[test]
    fn only_slurm_time_limits_are_accepted() {
        for good in ["90", "30:00", "2:00:00", "1-12", "1-12:30", "2-00:00:00", "UNLIMITED", "0"] {
            assert!(is_slurm_time(good), "{good}");
        }
        for bad in ["forever", "", "1:2:3:4", "1h", "-5", "1-", "2:", "1-2:3:4:5", "1.5", "1 2"] {
            assert!(!is_slurm_time(bad), "{bad}");
        }
        let bad = SlurmOptions { time: Some("forever".into()), ..SlurmOptions::default() };
        let e = slurm(&plan(10, 4), &bad, Path::new("/e")).unwrap_err();
        assert_eq!(e, ExportError::TimeLimit("forever".into()));
        assert!(e.to_string().contains("HH:MM:SS"), "{e}");
    }

    #[test]
    fn unusable_paths_and_values_are_refused() {
        let opts = SlurmOptions::default();
        let mut p = plan(10, 4);
        p.job_out = "out".into();
        assert!(matches!(slurm(&p, &opts, Path::new("/e")), Err(ExportError::Relative { .. })));
        p.job_out = "/shared/my out".into();
        assert!(matches!(slurm(&p, &opts, Path::new("/e")), Err(ExportError::Unusable { .. })));
        let bad = SlurmOptions { time: Some("1:00 --x".into()), ..SlurmOptions::default() };
        assert!(slurm(&plan(10, 4), &bad, Path::new("/e")).is_err());
        assert_eq!(slurm(&plan(0, 4), &opts, Path::new("/e")), Err(ExportError::NoFrames));
        assert_eq!(slurm(&plan(4, 0), &opts, Path::new("/e")), Err(ExportError::NoFramesPerTask));
        let zero = OpenJdOptions { notify_period: 0 };
        assert_eq!(openjd(&plan(4, 1), &zero), Err(ExportError::NotifyPeriod(0)));
        let mut q = plan(4, 1);
        q.spec = "/x/{{Param.A}}.toml".into();
        assert!(openjd(&q, &OpenJdOptions::default()).is_err());
    }

    #[test]
    fn quoting_survives_quotes_in_paths() {
        assert_eq!(shell_quote("/a/it's"), r"'/a/it'\''s'");
        assert_eq!(yaml_quote("/a/it's"), "'/a/it''s'");
        let mut p = plan(4, 2);
        p.spec = "/jobs/it's.toml".into();
        let sim = slurm(&p, &SlurmOptions::default(), Path::new("/e")).unwrap();
        assert!(file(&sim, "simulate.sbatch").contains(r"spec='/jobs/it'\''s.toml'"));
        let t = openjd(&p, &OpenJdOptions::default()).unwrap();
        let params: serde_json::Value = serde_json::from_str(file(&t, "parameters.json")).unwrap();
        assert_eq!(params["JobSpec"], "/jobs/it's.toml");
    }

    #[test]
    fn openjd_paths_travel_in_parameters_json_not_as_defaults() {
        let files = openjd(&plan(4, 2), &OpenJdOptions::default()).unwrap();
        let t = file(&files, "job.template.yaml");
        assert!(!t.contains("default:"), "OpenJD refuses absolute PATH defaults: {t}");
        for name in ["Physsplat", "JobSpec", "JobOut"] {
            assert!(t.contains(&format!("- name: {name}\n  type: PATH\n")), "{t}");
        }
        let params: serde_json::Value =
            serde_json::from_str(file(&files, "parameters.json")).unwrap();
        assert_eq!(params["Physsplat"], "/opt/physsplat/bin/physsplat");
        assert_eq!(params["JobSpec"], "/shared/jobs/s.toml");
        assert_eq!(params["JobOut"], "/shared/out");
    }

    #[test]
    fn openjd_ranges_pair_first_and_last_frames() {
        let range_of = |t: &str, name: &str| -> String {
            let at = t.find(&format!("- name: {name}\n")).unwrap();
            let line = t[at..].lines().find(|l| l.trim_start().starts_with("range:")).unwrap();
            line.trim_start().trim_start_matches("range: ").trim_matches('\'').to_string()
        };
        for (frames, fpt, first, last) in [
            (24, 8, "0-16:8", "7-15:8,23"),
            (25, 8, "0-24:8", "7-23:8,24"),
            (16, 8, "0-8:8", "7,15"),
            (5, 10, "0", "4"),
        ] {
            let t = openjd(&plan(frames, fpt), &OpenJdOptions::default()).unwrap();
            let t = file(&t, "job.template.yaml");
            assert_eq!(range_of(t, "First"), first);
            assert_eq!(range_of(t, "Last"), last);
        }
    }
}
