//! What `physsplat validate` checks of a job without running it: the spec, its input files, the
//! simulation set-up (preparation, filling, boundaries, the CFL clock), the camera path and the
//! output folder. `submit`, `export` and `import-physgaussian` run the same checks, so none of
//! them hands on a job that `validate` refuses.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use super::error::JobError;
use super::inputs::JobInputs;
use super::inputs::load_spec_with;
use super::output::OutputLayout;
use super::setup::{self, SimulationSetup};
use crate::spec::{JobSpec, Overrides};

/// A job that passed the checks: its inputs, and its simulation set up when it has one.
pub struct Checked {
    pub inputs: JobInputs,
    pub setup: Option<SimulationSetup>,
}

/// Loads the inputs of `spec` (read from `spec_path`, against whose folder its relative paths
/// resolve), sets its simulation up without running it and makes the camera path.
pub fn check(spec_path: &Path, spec: JobSpec) -> Result<Checked, JobError> {
    let inputs = JobInputs::from_spec(spec_path, spec)?;
    let setup = match &inputs.physics {
        Some(physics) => Some(setup::build(&inputs.spec.scene, physics, &inputs.scene)?),
        None => None,
    };
    inputs.camera_path(setup.as_ref().map(|s| &s.map.transform))?;
    Ok(Checked { inputs, setup })
}

/// The checks of `validate` on the spec file at `path` with `overrides`; `out` replaces its
/// `job.output_dir`.
pub fn check_file(
    path: &Path,
    out: Option<&Path>,
    overrides: &Overrides,
) -> Result<Checked, JobError> {
    check_spec(path, load_spec_with(path, overrides)?, out, true)
}

/// The checks of `validate` on `spec`, read from (or to be written to) `spec_path`: its inputs,
/// its simulation set-up and camera path and, with `output`, its output folder (under `out` when
/// given).
pub fn check_spec(
    spec_path: &Path,
    spec: JobSpec,
    out: Option<&Path>,
    output: bool,
) -> Result<Checked, JobError> {
    if output {
        output_folder(&OutputLayout::for_spec(spec_path, &spec, out).job_dir)?;
    }
    check(spec_path, spec)
}

/// Checks that the job's output folder `job_dir` can be made and written into: no part of its path
/// is a file, and the nearest folder of it that exists takes new entries. The test makes and
/// removes an empty folder there, since permission bits do not tell (root ignores them; a
/// read-only mount or a virtual file system refuses anyway).
pub fn output_folder(job_dir: &Path) -> Result<(), JobError> {
    let mut dir = job_dir.to_path_buf();
    loop {
        match fs::metadata(&dir) {
            Ok(m) if m.is_dir() => break,
            Ok(_) => {
                return Err(JobError::OutputNotAFolder { job_dir: job_dir.into(), file: dir });
            }
            // Missing (or below a file, which the walk up finds): look at the folder above.
            Err(e)
                if matches!(e.kind(), io::ErrorKind::NotFound | io::ErrorKind::NotADirectory) =>
            {
                dir = match dir.parent() {
                    Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
                    _ if dir == Path::new(".") => break,
                    _ => PathBuf::from("."),
                };
            }
            Err(source) => {
                return Err(JobError::OutputNotWritable { job_dir: job_dir.into(), dir, source });
            }
        }
    }
    let probe = dir.join(format!(".physsplat-write-test-{}", std::process::id()));
    match fs::create_dir(&probe) {
        Ok(()) => {
            let _ = fs::remove_dir(&probe);
            Ok(())
        }
        // Left by an earlier check of this process id: the folder takes entries.
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(()),
        Err(source) => Err(JobError::OutputNotWritable { job_dir: job_dir.into(), dir, source }),
    }
}

/// A failure to make folder `dir` of the output, said as [`output_folder`] would: a file in its
/// way is named, so the message says what to move.
pub fn folder_error(dir: &Path, source: io::Error) -> JobError {
    if matches!(source.kind(), io::ErrorKind::AlreadyExists | io::ErrorKind::NotADirectory)
        && let Err(e @ JobError::OutputNotAFolder { .. }) = output_folder(dir)
    {
        return e;
    }
    JobError::io("create the folder", dir, source)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exit::{Exit, ExitClass};

    #[test]
    fn an_output_folder_below_a_file_is_named_and_not_retried() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("out");
        fs::write(&file, "").unwrap();
        let e = output_folder(&file.join("job")).unwrap_err();
        assert!(matches!(&e, JobError::OutputNotAFolder { file: f, .. } if *f == file), "{e}");
        assert_eq!(e.exit(), Exit::BadInput);
        assert!(e.to_string().contains("is a file"), "{e}");
        let e = output_folder(&file).unwrap_err();
        assert!(matches!(e, JobError::OutputNotAFolder { .. }), "{e}");
        // A folder that does not exist yet, below one that takes entries, is fine, and the
        // check leaves nothing behind.
        output_folder(&tmp.path().join("new/deeper/job")).unwrap();
        assert_eq!(fs::read_dir(tmp.path()).unwrap().count(), 1);
        assert!(!tmp.path().join("new").exists());
    }

    #[test]
    fn an_output_folder_that_refuses_entries_is_not_retried() {
        // Nothing may make folders in /proc, root included.
        let e = output_folder(Path::new("/proc/physsplat-output/job")).unwrap_err();
        assert!(matches!(&e, JobError::OutputNotWritable { dir, .. } if dir == Path::new("/proc")));
        assert!(e.to_string().contains("cannot be written"), "{e}");
        // Permission and read-only errors, wherever the stages meet them, are not retried.
        for kind in [io::ErrorKind::PermissionDenied, io::ErrorKind::ReadOnlyFilesystem] {
            let e = JobError::io("create the folder", "/x", io::Error::from(kind));
            assert_eq!(e.exit(), Exit::BadInput, "{kind:?}");
        }
        let e = JobError::io("write", "/x", io::Error::from(io::ErrorKind::StorageFull));
        assert_eq!(e.exit(), Exit::Transient);
    }
}
