//! Which files of a job's output folder the dashboard serves, and how: a path below the job's
//! folder made only of plain names (no `..`, no absolute path, no hidden or partial file), none
//! of whose components is a symbolic link, so no request reaches outside the folder; byte
//! ranges, so a video can seek.

use std::fs;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::{Component, Path, PathBuf};

/// Why a path is not served.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error("`{0}` is not a plain path inside the job's folder")]
    NotPlain(String),
    #[error("`{0}` is a symbolic link; links are not followed")]
    Link(String),
    #[error("no file `{0}` in the job's folder")]
    Missing(String),
}

/// The file `rel` (as the URL gives it) inside `job_dir`.
pub fn resolve(job_dir: &Path, rel: &str) -> Result<PathBuf, Refused> {
    let plain = || Refused::NotPlain(rel.chars().take(200).collect());
    if rel.is_empty() || rel.contains('\\') || rel.contains('\0') {
        return Err(plain());
    }
    let mut path = job_dir.to_path_buf();
    let mut shown = PathBuf::new();
    for c in Path::new(rel).components() {
        let Component::Normal(name) = c else { return Err(plain()) };
        if name.to_string_lossy().starts_with('.') {
            return Err(plain());
        }
        path.push(name);
        shown.push(name);
        match fs::symlink_metadata(&path) {
            Ok(m) if m.file_type().is_symlink() => {
                return Err(Refused::Link(shown.display().to_string()));
            }
            Ok(_) => {}
            Err(_) => return Err(Refused::Missing(shown.display().to_string())),
        }
    }
    if !path.is_file() {
        return Err(Refused::Missing(shown.display().to_string()));
    }
    Ok(path)
}

/// The MIME type by extension.
pub fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "png" => "image/png",
        "mp4" => "video/mp4",
        "json" => "application/json",
        "jsonl" | "log" | "txt" | "toml" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// A byte range of a file, as `Range: bytes=a-b` asks (one range; suffix ranges too).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ByteRange {
    pub start: u64,
    /// Inclusive.
    pub end: u64,
}

/// A `Range` header that no byte of the file satisfies (HTTP 416).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unsatisfiable;

/// The range a `Range` header asks of a file of `len` bytes: `Ok(None)` for the whole file
/// (no header, or one this server does not split, such as several ranges).
pub fn parse_range(header: Option<&str>, len: u64) -> Result<Option<ByteRange>, Unsatisfiable> {
    let Some(spec) = header.and_then(|h| h.trim().strip_prefix("bytes=")) else { return Ok(None) };
    if spec.contains(',') {
        return Ok(None);
    }
    let (a, b) = spec.split_once('-').ok_or(Unsatisfiable)?;
    let (a, b) = (a.trim(), b.trim());
    let range = if a.is_empty() {
        let n: u64 = b.parse().map_err(|_| Unsatisfiable)?;
        if n == 0 || len == 0 {
            return Err(Unsatisfiable);
        }
        ByteRange { start: len.saturating_sub(n), end: len - 1 }
    } else {
        let start: u64 = a.parse().map_err(|_| Unsatisfiable)?;
        let end = if b.is_empty() {
            len.saturating_sub(1)
        } else {
            b.parse().map_err(|_| Unsatisfiable)?
        };
        if start >= len || end < start {
            return Err(Unsatisfiable);
        }
        ByteRange { start, end: end.min(len - 1) }
    };
    Ok(Some(range))
}

/// The largest piece one ranged response carries; a player asks again for the rest.
pub const MAX_RANGE: u64 = 8 << 20;

/// Reads `range` of the file (at most [`MAX_RANGE`] bytes of it); returns the bytes and the
/// range they cover.
pub fn read_range(path: &Path, range: ByteRange) -> io::Result<(Vec<u8>, ByteRange)> {
    let end = range.end.min(range.start + MAX_RANGE - 1);
    let mut f = fs::File::open(path)?;
    f.seek(SeekFrom::Start(range.start))?;
    let mut bytes = Vec::new();
    f.take(end - range.start + 1).read_to_end(&mut bytes)?;
    let got = ByteRange { start: range.start, end: range.start + bytes.len() as u64 - 1 };
    Ok((bytes, got))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_paths_inside_the_folder_without_links_are_served() {
        let dir = tempfile::tempdir().unwrap();
        let job = dir.path().join("job");
        fs::create_dir_all(job.join("frames")).unwrap();
        fs::write(job.join("frames/00000.png"), b"png").unwrap();
        fs::write(job.join("video.mp4"), b"mp4").unwrap();
        fs::write(dir.path().join("secret"), b"s").unwrap();
        std::os::unix::fs::symlink(dir.path().join("secret"), job.join("frames/00001.png"))
            .unwrap();
        std::os::unix::fs::symlink(dir.path(), job.join("up")).unwrap();
        assert_eq!(resolve(&job, "frames/00000.png").unwrap(), job.join("frames/00000.png"));
        assert_eq!(resolve(&job, "video.mp4").unwrap(), job.join("video.mp4"));
        for bad in ["../secret", "frames/../../secret", "/etc/passwd", "", "./video.mp4", "a\\b"] {
            assert!(matches!(resolve(&job, bad), Err(Refused::NotPlain(_))), "{bad}");
        }
        assert!(matches!(resolve(&job, "frames/.00002.png.partial"), Err(Refused::NotPlain(_))));
        assert_eq!(
            resolve(&job, "frames/00001.png"),
            Err(Refused::Link("frames/00001.png".into()))
        );
        assert_eq!(resolve(&job, "up/secret"), Err(Refused::Link("up".into())));
        assert_eq!(resolve(&job, "frames"), Err(Refused::Missing("frames".into())));
        assert_eq!(resolve(&job, "nope.png"), Err(Refused::Missing("nope.png".into())));
    }

    #[test]
    fn ranges_parse_as_http_says_and_long_ones_are_cut() {
        assert_eq!(parse_range(None, 10), Ok(None));
        assert_eq!(parse_range(Some("bytes=0-"), 10), Ok(Some(ByteRange { start: 0, end: 9 })));
        assert_eq!(parse_range(Some("bytes=2-4"), 10), Ok(Some(ByteRange { start: 2, end: 4 })));
        assert_eq!(parse_range(Some("bytes=5-99"), 10), Ok(Some(ByteRange { start: 5, end: 9 })));
        assert_eq!(parse_range(Some("bytes=-3"), 10), Ok(Some(ByteRange { start: 7, end: 9 })));
        assert_eq!(parse_range(Some("bytes=0-1,4-5"), 10), Ok(None));
        assert_eq!(parse_range(Some("bytes=10-"), 10), Err(Unsatisfiable));
        assert_eq!(parse_range(Some("bytes=4-2"), 10), Err(Unsatisfiable));
        assert_eq!(parse_range(Some("bytes=x-"), 10), Err(Unsatisfiable));
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("big");
        fs::write(&f, vec![7u8; (MAX_RANGE + 10) as usize]).unwrap();
        let (bytes, got) = read_range(&f, ByteRange { start: 5, end: MAX_RANGE + 9 }).unwrap();
        assert_eq!(
            (bytes.len() as u64, got),
            (MAX_RANGE, ByteRange { start: 5, end: MAX_RANGE + 4 })
        );
    }
}
