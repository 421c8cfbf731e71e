//! `physsplat import-physgaussian CONFIG.json MODEL_DIR`: turns an official PhysGaussian scene config
//! and a trained model folder into a job spec. This reads the files and writes the result; the
//! conversion itself is [`crate::spec::physgaussian`].

use std::path::{Path, PathBuf};

use clap::Args;

use super::exit::{Exit, Failure, WithExit};
use crate::job::JobError;
use crate::job::check::Checked;
use crate::job::setup::SetupError;
use crate::physics::clock::{CflBound, ClockError};
use crate::spec::{
    self,
    physgaussian::{self, ModelListing},
};

/// Arguments of `physsplat import-physgaussian`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The official scene config (PhysGaussian's config/*.json).
    pub config: PathBuf,
    /// The trained 3DGS model folder: point_cloud/iteration_N/point_cloud.ply and cameras.json.
    pub model_dir: PathBuf,
    /// Write the job spec to this file instead of printing it.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// Lists `dir` for the conversion. A missing `point_cloud/` gives an empty list, which the
/// conversion reports.
pub fn read_listing(dir: &Path) -> std::io::Result<ModelListing> {
    let root = std::path::absolute(dir)?;
    let mut entries = Vec::new();
    if let Ok(rd) = std::fs::read_dir(root.join("point_cloud")) {
        for e in rd.flatten() {
            if e.path().join("point_cloud.ply").is_file() {
                entries.push(e.file_name().to_string_lossy().into_owned());
            }
        }
    }
    entries.sort();
    let cameras = root.join("cameras.json");
    let cameras_json =
        if cameras.is_file() { Some(std::fs::read_to_string(cameras)?) } else { None };
    Ok(ModelListing { root, point_cloud_entries: entries, cameras_json })
}

/// Runs `physsplat import-physgaussian`.
pub fn import_physgaussian(args: &ImportArgs) -> Result<(), Failure> {
    let config = std::fs::read_to_string(&args.config)
        .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", args.config.display()))
        .exit(Exit::BadInput)?;
    let listing = read_listing(&args.model_dir)
        .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", args.model_dir.display()))
        .exit(Exit::BadInput)?;
    let source = args
        .config
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| args.config.display().to_string());
    // The error keeps its exit class; the message names the config it is about.
    let in_config = |e: physgaussian::ImportError| {
        let mut failure = Failure::from(e);
        failure.error = failure.error.context(args.config.display().to_string());
        failure
    };
    let mut imported = physgaussian::convert(&config, &source, &listing).map_err(in_config)?;
    // Spec errors point into the text that would be written.
    let name = match &args.out {
        Some(out) => out.display().to_string(),
        None => format!("{} (converted)", args.config.display()),
    };
    // Relative paths of the spec (only `job.output_dir`) resolve against where it is written;
    // printed, it has no place yet, so its output folder is not checked.
    let spec_path = args.out.clone().unwrap_or_else(|| PathBuf::from("job.toml"));
    let mut text = imported.to_toml().map_err(in_config)?;
    let checked = match check_text(&text, &name, &spec_path, args.out.is_some()) {
        Err(JobError::Setup(SetupError::Clock(ClockError::AboveCfl {
            cfl,
            dx,
            max_speed,
            wave_speed,
            ..
        }))) => {
            // The official configs name steps the official solver runs without a stability
            // check; physsplat refuses them, so the spec takes the automatic step instead.
            let bound = CflBound { dx, wave_speed, max_speed, cfl };
            let requested = imported.use_automatic_step(&bound);
            text = imported.to_toml().map_err(in_config)?;
            let checked = check_text(&text, &name, &spec_path, args.out.is_some());
            if let (Some(requested), Ok(c)) = (requested, &checked)
                && let Some(setup) = &c.setup
            {
                let clock = &setup.simulation.clock;
                tracing::warn!(
                    "{}: substep_dt = {requested:e} s exceeds the CFL bound {:.3e} s, so the spec \
                     says substep_dt = \"auto\": {} substeps of {:.3e} s per frame (see the \
                     comment above it)",
                    args.config.display(),
                    bound.max_dt(),
                    clock.substeps_per_frame,
                    clock.substep_dt
                );
            }
            checked
        }
        other => other,
    };
    if let Err(e) = checked {
        let f = Failure::from(e);
        super::print_error(&f.error);
        eprintln!(
            "error: {}: the converted spec does not pass `physsplat validate`, so nothing was \
             written",
            args.config.display()
        );
        return Err(Failure::new(f.exit, anyhow::anyhow!("import failed")).quiet());
    }
    match &args.out {
        Some(out) => {
            crate::atomic_file::write(out, text.as_bytes())
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", out.display()))
                .exit(Exit::Transient)?;
            println!("{}", out.display());
        }
        None => print!("{text}"),
    }
    Ok(())
}

/// The checks of `physsplat validate` on the converted text, named `name` in its errors and
/// placed at `spec_path`; `output` checks its output folder too.
fn check_text(text: &str, name: &str, spec_path: &Path, output: bool) -> Result<Checked, JobError> {
    let spec = spec::parse(text, name)?;
    crate::job::check::check_spec(spec_path, spec, None, output)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAMERAS: &str = r#"[{"id": 0, "img_name": "r_0", "width": 800, "height": 600,
        "position": [0, 0, 4], "rotation": [[1,0,0],[0,1,0],[0,0,1]], "fx": 1111.0, "fy": 1111.0},
        {"id": 1, "img_name": "r_1", "width": 800, "height": 600,
        "position": [0, 4, 0], "rotation": [[1,0,0],[0,1,0],[0,0,1]], "fx": 1111.0, "fy": 1111.0}]"#;

    #[test]
    fn listing_reads_a_model_folder() {
        let dir = tempfile::tempdir().unwrap();
        for it in ["iteration_7000", "iteration_30000"] {
            let p = dir.path().join("point_cloud").join(it);
            std::fs::create_dir_all(&p).unwrap();
            std::fs::write(p.join("point_cloud.ply"), b"ply").unwrap();
        }
        std::fs::create_dir_all(dir.path().join("point_cloud/iteration_90000")).unwrap();
        std::fs::write(dir.path().join("cameras.json"), CAMERAS).unwrap();
        let l = read_listing(dir.path()).unwrap();
        assert_eq!(l.point_cloud_entries, vec!["iteration_30000", "iteration_7000"]);
        assert_eq!(physgaussian::latest_iteration(&l).unwrap(), "iteration_30000");
        assert!(l.cameras_json.is_some());
        assert!(l.root.is_absolute());
    }
}
