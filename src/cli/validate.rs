//! `physsplat validate` and `physsplat schema`.

use std::io::Write;

use std::path::Path;

use super::args::ValidateArgs;
use super::exit::{Exit, Failure};
use crate::job::setup::{self, SimulationSetup};
use crate::job::{JobError, JobInputs};
use crate::spec;

/// Validates each spec and its input files; prints `ok` lines on stdout, problems on stderr. The exit
/// code is that of the first failure.
pub fn validate(args: &ValidateArgs) -> Result<(), Failure> {
    let mut first_failure: Option<Failure> = None;
    for path in &args.jobs {
        match check(path) {
            Ok((inputs, setup)) => {
                let mut out = std::io::stdout().lock();
                let _ = writeln!(
                    out,
                    "ok {}: {} Gaussians, {} frames, spec hash {}",
                    path.display(),
                    inputs.scene.len(),
                    inputs.spec.output.frames,
                    &inputs.spec_hash[..16]
                );
                if let Some(setup) = setup {
                    let sim = &setup.simulation;
                    let _ = writeln!(
                        out,
                        "   simulates {} particles on a {}³ grid, {} substeps of {:.3e} s per frame",
                        sim.state.particles.len(),
                        sim.params.grid.n[0],
                        sim.clock.substeps_per_frame,
                        sim.clock.substep_dt
                    );
                }
                if !inputs.repair.is_clean() {
                    let _ = writeln!(out, "   note: {}", inputs.repair);
                }
                if args.resolved {
                    let text = toml::to_string(&inputs.spec).unwrap_or_default();
                    let _ = writeln!(out, "# spec hash {}\n{text}", inputs.spec_hash);
                }
            }
            Err(e) => {
                let f = Failure::from(e);
                super::print_error(&f.error);
                first_failure.get_or_insert(f);
            }
        }
    }
    match first_failure {
        Some(f) => Err(Failure::new(f.exit, anyhow::anyhow!("validation failed")).quiet()),
        None => Ok(()),
    }
}

/// Loads a spec and its inputs; a physics job is also set up (preparation, filling, CFL check)
/// without running it, and the camera path is made.
fn check(path: &Path) -> Result<(JobInputs, Option<SimulationSetup>), JobError> {
    let inputs = JobInputs::load(path)?;
    let setup = match &inputs.physics {
        Some(physics) => Some(setup::build(&inputs.spec.scene, physics, &inputs.scene)?),
        None => None,
    };
    inputs.camera_path(setup.as_ref().map(|s| &s.map.transform))?;
    Ok((inputs, setup))
}

/// Prints the JSON Schema of the job spec.
pub fn schema() -> Result<(), Failure> {
    let text = serde_json::to_string_pretty(&spec::json_schema())
        .map_err(|e| Failure::new(Exit::Transient, e))?;
    let mut out = std::io::stdout().lock();
    // A closed pipe (`physsplat schema | head`) is not an error.
    let _ = writeln!(out, "{text}");
    Ok(())
}
