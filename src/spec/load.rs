//! Parsing a spec: TOML syntax, then serde into the typed sections, then range checks, each error
//! located at its line and column.

use std::ops::Range;
use std::path::Path;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::JobSpec;
use super::errors::{MESSAGE_WIDTH, SpecError, SpecErrorKind, SpecErrors, clip, locate, nearest};
use super::validate::{Issue, SceneKeys, validate};

/// Reads and parses a spec file.
pub fn load_file(path: &Path) -> Result<JobSpec, SpecErrors> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| {
        SpecErrors::single(SpecError {
            kind: SpecErrorKind::Io,
            file: name.clone(),
            location: None,
            message: format!("cannot read the job spec: {e}"),
            hint: Some("check the path given on the command line".into()),
            snippet: None,
        })
    })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        // The file was read: what is wrong is its encoding, at the first byte that is not UTF-8.
        let valid = e.utf8_error().valid_up_to();
        let lossy = String::from_utf8_lossy(e.as_bytes()).into_owned();
        let message = format!("the job spec is not UTF-8 text (byte {valid} is not UTF-8)");
        let hint = Some(
            "TOML files are UTF-8: save the file as UTF-8 in your editor, or convert it, e.g. \
             `iconv -f latin1 -t utf-8`"
                .into(),
        );
        SpecErrors::single(error_at(
            &lossy,
            &name,
            SpecErrorKind::Syntax,
            message,
            hint,
            Some(valid..valid + 1),
        ))
    })?;
    parse(&text, &name)
}

/// Parses spec text; `file` names it in error messages.
pub fn parse(text: &str, file: &str) -> Result<JobSpec, SpecErrors> {
    let doc = DeTable::parse(text).map_err(|e| {
        let message = format!("invalid TOML: {}", e.message().trim_end());
        SpecErrors::single(error_at(text, file, SpecErrorKind::Syntax, message, None, e.span()))
    })?;
    let mut spec: JobSpec = toml::from_str(text)
        .map_err(|e| SpecErrors::single(from_serde(text, file, doc.get_ref(), &e)))?;
    let issues = validate(&spec, scene_keys(doc.get_ref()));
    if issues.is_empty() {
        super::resolve::resolve(&mut spec);
        return Ok(spec);
    }
    Err(SpecErrors(issues.into_iter().map(|i| from_issue(text, file, doc.get_ref(), i)).collect()))
}

/// Which of the scene's keys the text writes: serde fills `builtin` with its default, so only the
/// document tells whether the user chose it.
fn scene_keys(doc: &DeTable) -> SceneKeys {
    match doc.get("scene").map(|v| v.get_ref()) {
        Some(DeValue::Table(t)) => SceneKeys {
            table: true,
            path: t.contains_key("path"),
            builtin: t.contains_key("builtin"),
        },
        Some(_) => SceneKeys { table: true, ..SceneKeys::default() },
        None => SceneKeys::default(),
    }
}

fn error_at(
    text: &str,
    file: &str,
    kind: SpecErrorKind,
    message: String,
    hint: Option<String>,
    span: Option<Range<usize>>,
) -> SpecError {
    // A message may echo a value of the spec, which can be of any length.
    let message = clip(&message, MESSAGE_WIDTH);
    let (location, snippet) = match span {
        Some(span) => {
            let (loc, snip) = locate(text, span);
            (Some(loc), Some(snip))
        }
        None => (None, None),
    };
    SpecError { kind, file: file.to_string(), location, message, hint, snippet }
}

/// Rewrites a serde error into our vocabulary ("key", the dotted path, a suggestion).
fn from_serde(text: &str, file: &str, doc: &DeTable, e: &toml::de::Error) -> SpecError {
    let msg = e.message().trim_end().to_string();
    let span = e.span();
    let path = span.clone().and_then(|s| key_path_at(doc, s.start)).unwrap_or_default();
    let parent = path.rsplit_once('.').map_or("", |(p, _)| p);
    let section =
        if parent.is_empty() { "the top level".to_string() } else { format!("[{parent}]") };

    if let Some(rest) = msg.strip_prefix("unknown field `") {
        let (word, expected) = split_backticked(rest);
        let hint = nearest(&word, expected.iter().map(String::as_str))
            .map(|s| format!("did you mean `{s}`?"))
            .or_else(|| {
                (!expected.is_empty()).then(|| format!("{section} accepts {}", list(&expected)))
            });
        let message = format!("unknown key `{word}` in {section}");
        return error_at(text, file, SpecErrorKind::UnknownKey, message, hint, span);
    }
    if let Some(rest) = msg.strip_prefix("unknown variant `") {
        let (word, expected) = split_backticked(rest);
        let hint = nearest(&word, expected.iter().map(String::as_str))
            .map(|s| format!("did you mean `{s}`?"))
            .or_else(|| Some(format!("choose one of {}", list(&expected))));
        let message = format!("`{path}` = \"{word}\" is not a known choice");
        return error_at(text, file, SpecErrorKind::UnknownVariant, message, hint, span);
    }
    if let Some(rest) = msg.strip_prefix("missing field `") {
        let key = rest.split('`').next().unwrap_or_default();
        if path.is_empty() && key == "job" {
            // The one required table: `job = ...` would be the wrong advice.
            let message = "missing the `[job]` table".to_string();
            let hint = Some(
                "start the spec with a `[job]` line and, below it, the job's name: \
                 `name = \"my_job\"`"
                    .into(),
            );
            return error_at(text, file, SpecErrorKind::MissingKey, message, hint, span);
        }
        let full = if path.is_empty() { key.to_string() } else { format!("{path}.{key}") };
        let message = format!("missing key `{full}`");
        let hint = Some(format!("add `{key} = ...` to {}", table_name(&path)));
        return error_at(text, file, SpecErrorKind::MissingKey, message, hint, span);
    }
    if let Some(rest) = msg.strip_prefix("invalid type: ") {
        let (found, expected) = rest.split_once(", expected ").unwrap_or((rest, "another type"));
        let message = format!(
            "`{path}` has the wrong type: expected {}, found {found}",
            plain_type(expected)
        );
        return error_at(text, file, SpecErrorKind::WrongType, message, None, span);
    }
    if let Some(message) = msg.strip_prefix("invalid value: integer `").and_then(|rest| {
        let (value, expected) = rest.split_once("`, expected ")?;
        integer_out_of_range(&path, value, expected.trim())
    }) {
        return error_at(text, file, SpecErrorKind::OutOfRange, message, None, span);
    }
    if msg.starts_with("invalid value: ") || msg.starts_with("invalid length ") {
        let message = format!("`{path}`: {msg}");
        return error_at(text, file, SpecErrorKind::WrongType, message, None, span);
    }
    let message = if path.is_empty() { msg } else { format!("`{path}`: {msg}") };
    error_at(text, file, SpecErrorKind::Invalid, message, None, span)
}

fn from_issue(text: &str, file: &str, doc: &DeTable, issue: Issue) -> SpecError {
    let span = span_of_path(doc, &issue.path);
    let message = format!("`{}` {}", issue.path, issue.message);
    error_at(text, file, issue.kind, message, issue.hint, span)
}

fn table_name(path: &str) -> String {
    if path.is_empty() { "the top level".into() } else { format!("[{path}]") }
}

/// Splits "word`, expected one of `a`, `b`" into the word and the backticked candidates.
fn split_backticked(rest: &str) -> (String, Vec<String>) {
    let (word, tail) = rest.split_once('`').unwrap_or((rest, ""));
    let expected = tail.split('`').skip(1).step_by(2).map(str::to_string).collect();
    (word.to_string(), expected)
}

fn list(items: &[String]) -> String {
    items.iter().map(|s| format!("`{s}`")).collect::<Vec<_>>().join(", ")
}

/// An integer that does not fit the key's integer type, said without Rust's type names.
fn integer_out_of_range(path: &str, value: &str, expected: &str) -> Option<String> {
    let max: u64 = match expected {
        "u8" => u8::MAX.into(),
        "u16" => u16::MAX.into(),
        "u32" => u32::MAX.into(),
        "u64" | "usize" => u64::MAX,
        _ => return None,
    };
    let allowed = if value.starts_with('-') {
        "allowed a whole number of 0 or more".to_string()
    } else {
        format!("allowed a whole number up to {max}")
    };
    Some(format!("`{path}` = {value} is out of range ({allowed})"))
}

/// Serde's Rust type names in words a user knows.
fn plain_type(expected: &str) -> String {
    let t = expected.trim();
    let words = match t {
        "u8" | "u16" | "u32" | "u64" | "usize" => "a non-negative integer",
        "i8" | "i16" | "i32" | "i64" | "isize" => "an integer",
        "f32" | "f64" => "a number",
        "a boolean" | "bool" => "true or false",
        "a string" => "a string",
        _ if t.starts_with("an array of length") => return t.to_string(),
        _ if t.starts_with("struct") => "a table",
        _ => return t.to_string(),
    };
    words.to_string()
}

/// The dotted key path (with `[i]` for array items) whose key or value covers byte `offset`.
pub(crate) fn key_path_at(doc: &DeTable, offset: usize) -> Option<String> {
    let mut path = String::new();
    walk_table(doc, offset, &mut path).then_some(path)
}

fn walk_table(table: &DeTable, offset: usize, path: &mut String) -> bool {
    for (key, value) in table.iter() {
        let sub = if path.is_empty() {
            key.get_ref().to_string()
        } else {
            format!("{path}.{}", key.get_ref())
        };
        if key.span().contains(&offset) {
            *path = sub;
            return true;
        }
        // Tables declared with a `[header]` do not span their keys, so look inside first.
        let mut inner = sub.clone();
        if descend(value, offset, &mut inner) || value.span().contains(&offset) {
            *path = if inner.is_empty() { sub } else { inner };
            return true;
        }
    }
    false
}

fn descend(value: &Spanned<DeValue>, offset: usize, path: &mut String) -> bool {
    match value.get_ref() {
        DeValue::Table(t) => walk_table(t, offset, path),
        DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                let mut sub = format!("{path}[{i}]");
                if descend(item, offset, &mut sub) || item.span().contains(&offset) {
                    *path = sub;
                    return true;
                }
            }
            false
        }
        _ => false,
    }
}

/// The span of the value at a dotted path such as `camera.keyframes[1].time`, or of the nearest
/// enclosing key that exists in the document.
pub(crate) fn span_of_path(doc: &DeTable, path: &str) -> Option<Range<usize>> {
    let mut table = doc;
    let mut best: Option<Range<usize>> = None;
    let mut parts = path.split('.').peekable();
    while let Some(part) = parts.next() {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, i.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        let (key, value) = std::iter::once(name)
            .chain(super::aliases_of(name).iter().copied())
            .find_map(|n| table.get_key_value(n))?;
        best = Some(key.span());
        let mut value = value;
        if let (Some(i), DeValue::Array(items)) = (index, value.get_ref()) {
            value = items.get(i)?;
            best = Some(value.span());
        }
        match value.get_ref() {
            DeValue::Table(t) if parts.peek().is_some() => table = t,
            _ => {
                if parts.peek().is_none() && !matches!(value.get_ref(), DeValue::Table(_)) {
                    best = Some(value.span());
                }
                break;
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> SpecError {
        parse(text, "job.toml").unwrap_err().0.remove(0)
    }

    #[test]
    fn minimal_spec_takes_the_defaults() {
        let spec = parse("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n", "job.toml").unwrap();
        assert_eq!(spec.output.frames, 60);
        assert_eq!(spec.render.near_plane, 0.2);
        assert_eq!(spec.job.output_dir, std::path::PathBuf::from("out"));
    }

    #[test]
    fn unknown_key_names_line_column_and_the_nearest_key() {
        let e = err(
            "[job]\nname = \"a\"\n\n[output]\nfps = 24\nfram = 10\n[scene]\nbuiltin = \"ball\"\n",
        );
        assert_eq!(e.kind, SpecErrorKind::UnknownKey);
        assert_eq!(e.location, Some(super::super::errors::Location { line: 6, column: 1 }));
        let text = e.to_string();
        assert!(
            text.starts_with(
                "unknown key `fram` in [output] at job.toml:6:1; did you mean `frames`?"
            ),
            "{text}"
        );
    }

    #[test]
    fn unknown_key_in_a_nested_table_and_at_the_top() {
        let e =
            err("[job]\nname = \"a\"\n[camera.orbit]\nradus = 3.0\n[scene]\nbuiltin = \"ball\"\n");
        assert_eq!(e.kind, SpecErrorKind::UnknownKey);
        assert!(
            e.to_string().contains("in [camera.orbit] at job.toml:4:1; did you mean `radius`?"),
            "{e}"
        );
        let e = err("[job]\nname = \"a\"\n[rendr]\n[scene]\nbuiltin = \"ball\"\n");
        assert!(e.to_string().contains("did you mean `render`?"), "{e}");
    }

    #[test]
    fn unknown_variant_suggests_a_choice() {
        let e = err("[job]\nname = \"a\"\n[scene]\nbuiltin = \"bal\"\n");
        assert_eq!(e.kind, SpecErrorKind::UnknownVariant);
        assert!(e.to_string().contains("`scene.builtin` = \"bal\""), "{e}");
        assert!(e.to_string().contains("did you mean `ball`?"), "{e}");
        assert_eq!(e.location.unwrap().line, 4);
    }

    #[test]
    fn wrong_type_is_named_in_words() {
        let e =
            err("[job]\nname = \"a\"\n[camera]\nwidth = \"wide\"\n[scene]\nbuiltin = \"ball\"\n");
        assert_eq!(e.kind, SpecErrorKind::WrongType);
        let text = e.to_string();
        assert!(
            text.contains("`camera.width` has the wrong type: expected a non-negative integer"),
            "{text}"
        );
        assert!(text.contains("job.toml:4:9"), "{text}");
    }

    #[test]
    fn missing_key_and_syntax_errors() {
        let e = err("[job]\noutput_dir = \"x\"\n");
        assert_eq!(e.kind, SpecErrorKind::MissingKey);
        assert!(e.to_string().contains("missing key `job.name`"), "{e}");
        let e = err("[job\nname = 1\n");
        assert_eq!(e.kind, SpecErrorKind::Syntax);
        assert_eq!(e.location.unwrap().line, 1);
    }

    #[test]
    fn out_of_range_values_are_located_and_give_the_range() {
        let errs =
            parse("[job]\nname = \"a\"\n[camera]\nwidth = 0\n[output]\nfps = -1.0\n[scene]\nbuiltin = \"ball\"\n", "job.toml")
                .unwrap_err();
        assert_eq!(errs.0.len(), 2, "{errs}");
        let text = errs.to_string();
        assert!(
            text.contains("`camera.width` = 0 is out of range (allowed 1..=16384) at job.toml:4:9"),
            "{text}"
        );
        assert!(text.contains("`output.fps` = -1 is out of range"), "{text}");
        assert!(errs.0.iter().all(|e| e.kind == SpecErrorKind::OutOfRange));
    }

    #[test]
    fn array_item_paths() {
        let text = "[job]\nname = \"a\"\n[[camera.keyframes]]\ntime = 0.0\nposition = [0,0,5]\nlook_at = [0,0,0]\n\
                    [[camera.keyframes]]\ntime = 0.0\nposition = [0,0,4]\nlook_at = [0,0,0]\nfov_y_deg = 500\n[scene]\nbuiltin = \"ball\"\n";
        let errs = parse(text, "job.toml").unwrap_err();
        let all = errs.to_string();
        assert!(all.contains("`camera.keyframes[1].time`"), "{all}");
        assert!(all.contains("`camera.keyframes[1].fov_y_deg` = 500 is out of range"), "{all}");
        assert!(all.contains("job.toml:11:13"), "{all}");
        let e = err(
            "[job]\nname = \"a\"\n[[camera.keyframes]]\ntime = 0.0\nposition = [0,0,5]\nlook_at = [0,0,0]\nfov = 3\n[scene]\nbuiltin = \"ball\"\n",
        );
        assert!(e.to_string().contains("unknown key `fov` in [camera.keyframes[0]]"), "{e}");
    }

    #[test]
    fn a_negative_or_huge_integer_is_out_of_range_in_words() {
        let e = err("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\ncount = -10\n");
        assert_eq!(e.kind, SpecErrorKind::OutOfRange);
        let text = e.to_string();
        assert!(
            text.starts_with(
                "`scene.count` = -10 is out of range (allowed a whole number of 0 or more) at \
                 job.toml:5:9"
            ),
            "{text}"
        );
        assert!(!text.contains("usize"), "{text}");
        let e = err(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\nframes = 5000000000\n",
        );
        let text = e.to_string();
        assert!(
            text.contains("= 5000000000 is out of range (allowed a whole number up to 4294967295)")
        );
        assert!(!text.contains("u32"), "{text}");
    }

    #[test]
    fn a_spec_names_exactly_one_scene() {
        // No `[scene]` at all used to render the default ball.
        let e = err("[job]\nname = \"a\"\n[output]\nframes = 3\n");
        assert_eq!(e.kind, SpecErrorKind::MissingKey);
        assert!(e.to_string().contains("a job needs a scene"), "{e}");
        assert!(e.to_string().contains("builtin = \"ball\""), "{e}");
        // A table that names neither: its other keys do not choose a scene.
        let e = err("[job]\nname = \"a\"\n[scene]\ncount = 300\n");
        assert!(e.to_string().contains("neither `path` nor `builtin`"), "{e}");
        // Both: `builtin` used to be ignored without a word.
        let e = err("[job]\nname = \"a\"\n[scene]\npath = \"s.ply\"\nbuiltin = \"torus\"\n");
        assert_eq!(e.kind, SpecErrorKind::Invalid);
        assert!(e.to_string().contains("together with `scene.path`"), "{e}");
        assert_eq!(e.location.map(|l| l.line), Some(5), "{e}");
        // Either one alone is fine, the default built-in scene included.
        parse("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n", "job.toml").unwrap();
        parse("[job]\nname = \"a\"\n[scene]\npath = \"s.ply\"\n", "job.toml").unwrap();
    }

    #[test]
    fn an_empty_spec_asks_for_the_job_table() {
        let e = err("");
        assert_eq!(e.kind, SpecErrorKind::MissingKey);
        let text = e.to_string();
        assert!(text.starts_with("missing the `[job]` table at job.toml"), "{text}");
        assert!(text.contains("`[job]` line") && text.contains("name = \"my_job\""), "{text}");
        assert!(!text.contains("job = ..."), "{text}");
    }

    #[test]
    fn a_spec_file_that_is_not_utf8_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("latin1.toml");
        std::fs::write(&path, b"[job]\nname = \"caf\xe9\"\n").unwrap();
        let e = load_file(&path).unwrap_err().0.remove(0);
        assert_eq!(e.kind, SpecErrorKind::Syntax);
        assert_eq!(e.location, Some(super::super::errors::Location { line: 2, column: 12 }));
        let text = e.to_string();
        assert!(text.contains("is not UTF-8 text") && text.contains("save the file as UTF-8"));
        assert!(!text.contains("check the path"), "{text}");
        // A file that is not there still points at the path.
        let e = load_file(&dir.path().join("missing.toml")).unwrap_err().0.remove(0);
        assert!(e.to_string().contains("check the path"), "{e}");
    }

    #[test]
    fn a_huge_value_gives_a_short_error() {
        let value = "x".repeat(10_000_000);
        for text in [
            format!("[job]\nname = \"{value}\"\n[scene]\nbuiltin = \"ball\"\n"),
            format!(
                "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\nfps = \"{value}\"\n"
            ),
            format!("[job]\nname = \"a\"\n[scene]\nbuiltin = \"{value}\"\n"),
            format!("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n{value} = 1\n"),
        ] {
            let e = parse(&text, "job.toml").unwrap_err().to_string();
            assert!(e.len() < 2000, "{} bytes: {}", e.len(), &e[..300]);
        }
    }

    #[test]
    fn physgaussian_aliases_are_accepted() {
        let spec = parse(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[camera.orbit]\ninit_azimuthm = 30.0\ndelta_a = 1.5\ninit_radius = 2.0\n",
            "job.toml",
        )
        .unwrap();
        let orbit = spec.camera.orbit.unwrap();
        assert_eq!(
            (orbit.azimuth_deg, orbit.delta_azimuth_deg, orbit.radius),
            (30.0, Some(1.5), Some(2.0))
        );
    }
}
