//! `physsplat validate` and `physsplat schema`. The checks themselves are
//! `job::check::check_file`, which `submit`, `export`, `import-physgaussian` and the dashboard
//! run too.

use std::io::Write;

use super::args::ValidateArgs;
use super::exit::{Exit, Failure};
use crate::job::check::{Checked, check_file};
use crate::job::setup::ImpulseStep;
use crate::spec::{self, Overrides};

/// Validates each spec and its input files; prints `ok` lines on stdout, problems on stderr. The exit
/// code is that of the first failure.
pub fn validate(args: &ValidateArgs) -> Result<(), Failure> {
    let mut first_failure: Option<Failure> = None;
    let overrides = args.spec.overrides();
    for path in &args.jobs {
        match check_file(path, None, &overrides) {
            Ok(Checked { inputs, setup }) => {
                let mut out = std::io::stdout().lock();
                let _ = writeln!(
                    out,
                    "ok {}: {} Gaussians, {} frames, spec hash {}",
                    path.display(),
                    inputs.scene.len(),
                    inputs.spec.output.frames,
                    &inputs.spec_hash[..16]
                );
                if !overrides.is_empty() {
                    let _ = writeln!(out, "   with {}", overrides_note(&overrides));
                }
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
                    if let Some(step) = &setup.impulse_step {
                        let _ = writeln!(out, "   note: {}", impulse_note(step));
                    }
                    if setup.moved_inside > 0 {
                        let note = crate::job::setup::moved_inside_note(
                            setup.moved_inside,
                            sim.state.particles.len(),
                        );
                        let _ = writeln!(out, "   note: {note}");
                    }
                }
                if !inputs.repair.is_clean() {
                    let _ = writeln!(out, "   note: {}", inputs.repair);
                }
                if args.resolved {
                    let text = spec::resolved_toml(&inputs.spec).unwrap_or_default();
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

/// Why an impulse made the automatic substep shorter, and what to do about it.
pub fn impulse_note(step: &ImpulseStep) -> String {
    let shrink = step.without / step.with;
    let why = if step.force {
        "its `force` gives the lightest particle force / mass · substep · substeps"
    } else {
        "its `delta_v` adds that speed to every particle in its box"
    };
    let mut text = format!(
        "the impulse `boundary[{}]` shrinks the automatic substep {shrink:.1}× (from {:.3e} s to \
         {:.3e} s): {why}, up to {:.3} m/s, and the CFL bound makes room for that speed",
        step.boundary, step.without, step.with, step.gain
    );
    if step.force {
        text.push_str(
            "; a force per particle is hard to size, so give the impulse as `delta_v`, the \
             velocity change in m/s, instead",
        );
    }
    text
}

/// The overrides as the command line gives them: `--set a.b=1 --preview`.
pub fn overrides_note(overrides: &Overrides) -> String {
    let mut words: Vec<String> = overrides.set.iter().map(|o| format!("--set {o}")).collect();
    if overrides.preview {
        words.push("--preview".into());
    }
    words.join(" ")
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
