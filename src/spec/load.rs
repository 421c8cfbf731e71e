//! Parsing a spec: TOML syntax, then serde into the typed sections, then range checks, each error
//! located at its line and column.

use std::ops::Range;
use std::path::Path;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::JobSpec;
use super::errors::{MESSAGE_WIDTH, SpecError, SpecErrorKind, SpecErrors, clip, locate, nearest};
use super::overrides::{self, Override, Overrides};
use super::validate::{Issue, SceneKeys, validate};

/// Reads and parses a spec file.
pub fn load_file(path: &Path) -> Result<JobSpec, SpecErrors> {
    load_file_with(path, &Overrides::none())
}

/// Reads a spec file and parses it with command-line overrides ([`parse_with`]).
pub fn load_file_with(path: &Path, overrides: &Overrides) -> Result<JobSpec, SpecErrors> {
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
    parse_with(&text, &name, overrides)
}

/// Parses spec text; `file` names it in error messages.
pub fn parse(text: &str, file: &str) -> Result<JobSpec, SpecErrors> {
    parse_found(text)
        .map_err(|found| SpecErrors(found.into_iter().map(|f| f.at(text, file)).collect()))
}

/// Parses spec text with command-line overrides: the `--set` ones applied to the text in order,
/// then, with `preview`, the preview set worked out from the spec they make
/// ([`overrides::preview`]). An override is checked as the same key written in the file; an error
/// about an overridden key names the argument (`at --set simulation.substep_dtt=1e-4`), any other
/// error the file's own line and column.
pub fn parse_with(text: &str, file: &str, overrides: &Overrides) -> Result<JobSpec, SpecErrors> {
    if overrides.is_empty() {
        return parse(text, file);
    }
    // The file's own syntax errors are the file's, whatever the overrides.
    let doc =
        DeTable::parse(text).map_err(|e| SpecErrors::single(syntax_error(&e).at(text, file)))?;
    let spec = parse_overridden(text, file, doc.get_ref(), &overrides.set)?;
    if !overrides.preview {
        return Ok(spec);
    }
    let mut all = overrides.set.clone();
    all.extend(overrides::preview(&spec));
    parse_overridden(text, file, doc.get_ref(), &all)
}

/// One mistake found in spec text: what it is, where in the text, and the key path it is about.
struct Found {
    kind: SpecErrorKind,
    message: String,
    hint: Option<String>,
    span: Option<Range<usize>>,
    /// Dotted, with `[i]` for array items; empty for the top level or a syntax error.
    path: String,
}

impl Found {
    fn at(self, text: &str, file: &str) -> SpecError {
        error_at(text, file, self.kind, self.message, self.hint, self.span)
    }
}

fn syntax_error(e: &toml::de::Error) -> Found {
    Found {
        kind: SpecErrorKind::Syntax,
        message: format!("invalid TOML: {}", e.message().trim_end()),
        hint: None,
        span: e.span(),
        path: String::new(),
    }
}

fn parse_found(text: &str) -> Result<JobSpec, Vec<Found>> {
    let doc = DeTable::parse(text).map_err(|e| vec![syntax_error(&e)])?;
    let mut spec: JobSpec =
        toml::from_str(text).map_err(|e| vec![from_serde(doc.get_ref(), &e)])?;
    let issues = validate(&spec, scene_keys(doc.get_ref()));
    if issues.is_empty() {
        super::resolve::resolve(&mut spec);
        return Ok(spec);
    }
    Err(issues.into_iter().map(|i| from_issue(doc.get_ref(), i)).collect())
}

/// Parses `text` (whose document is `doc`) with `set` applied to it.
fn parse_overridden(
    text: &str,
    file: &str,
    doc: &DeTable,
    set: &[Override],
) -> Result<JobSpec, SpecErrors> {
    let edited = overrides::apply(text, set).map_err(|e| {
        SpecErrors::single(SpecError {
            kind: SpecErrorKind::Invalid,
            file: set.get(e.index).map_or_else(|| file.to_string(), Override::label),
            location: None,
            message: clip(&e.message, MESSAGE_WIDTH),
            hint: e.hint,
            snippet: None,
        })
    })?;
    parse_found(&edited).map_err(|found| {
        SpecErrors(found.into_iter().map(|f| place(f, text, file, doc, set)).collect())
    })
}

/// Says where a mistake found in the overridden text is: at the override whose key it is about
/// (the closest, and of equals the last, which is the one that counts), else in the file.
fn place(f: Found, text: &str, file: &str, doc: &DeTable, set: &[Override]) -> SpecError {
    let by = if f.kind == SpecErrorKind::Syntax {
        // The overrides cannot make invalid TOML of valid TOML; should they, they are to blame.
        set.len().checked_sub(1)
    } else {
        let exists = |p: &str| path_exists(doc, p);
        set.iter()
            .enumerate()
            .filter_map(|(i, o)| overrides::match_len(o, &f.path, exists).map(|n| (n, i)))
            .max()
            .map(|(_, i)| i)
    };
    if let Some(i) = by {
        return SpecError {
            kind: f.kind,
            file: set[i].label(),
            location: None,
            message: clip(&f.message, MESSAGE_WIDTH),
            hint: f.hint,
            snippet: None,
        };
    }
    let span = if f.path.is_empty() {
        Some(0..0)
    } else {
        span_in(doc, &f.path, f.kind == SpecErrorKind::UnknownKey)
    };
    error_at(text, file, f.kind, f.message, f.hint, span)
}

/// Whether the document has the key at a dotted path such as `boundary[1]` (in any spelling).
fn path_exists(doc: &DeTable, path: &str) -> bool {
    if path.is_empty() {
        return true;
    }
    let mut table = doc;
    let mut parts = path.split('.').peekable();
    while let Some(part) = parts.next() {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, i.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        let Some(value) = overrides::spellings(name).into_iter().find_map(|n| table.get(n)) else {
            return false;
        };
        let mut value = value.get_ref();
        if let Some(i) = index {
            match value {
                DeValue::Array(items) => match items.get(i) {
                    Some(v) => value = v.get_ref(),
                    None => return false,
                },
                _ => return false,
            }
        }
        if parts.peek().is_none() {
            return true;
        }
        match value {
            DeValue::Table(t) => table = t,
            _ => return false,
        }
    }
    true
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
fn from_serde(doc: &DeTable, e: &toml::de::Error) -> Found {
    let msg = e.message().trim_end().to_string();
    let span = e.span();
    let path = span.clone().and_then(|s| key_path_at(doc, s.start)).unwrap_or_default();
    let located = |kind, message: String, hint: Option<String>| Found {
        kind,
        message,
        hint,
        span: span.clone(),
        path: path.clone(),
    };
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
        return located(SpecErrorKind::UnknownKey, message, hint);
    }
    if let Some(rest) = msg.strip_prefix("unknown variant `") {
        let (word, expected) = split_backticked(rest);
        let hint = nearest(&word, expected.iter().map(String::as_str))
            .map(|s| format!("did you mean `{s}`?"))
            .or_else(|| Some(format!("choose one of {}", list(&expected))));
        let message = format!("`{path}` = \"{word}\" is not a known choice");
        return located(SpecErrorKind::UnknownVariant, message, hint);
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
            return located(SpecErrorKind::MissingKey, message, hint);
        }
        let full = if path.is_empty() { key.to_string() } else { format!("{path}.{key}") };
        let message = format!("missing key `{full}`");
        let hint = Some(format!("add `{key} = ...` to {}", table_name(&path)));
        return located(SpecErrorKind::MissingKey, message, hint);
    }
    if let Some(rest) = msg.strip_prefix("invalid type: ") {
        let (found, expected) = rest.split_once(", expected ").unwrap_or((rest, "another type"));
        let message = format!(
            "`{path}` has the wrong type: expected {}, found {found}",
            plain_type(expected)
        );
        return located(SpecErrorKind::WrongType, message, None);
    }
    if let Some(message) = msg.strip_prefix("invalid value: integer `").and_then(|rest| {
        let (value, expected) = rest.split_once("`, expected ")?;
        integer_out_of_range(&path, value, expected.trim())
    }) {
        return located(SpecErrorKind::OutOfRange, message, None);
    }
    if msg.starts_with("invalid value: ") || msg.starts_with("invalid length ") {
        let message = format!("`{path}`: {msg}");
        return located(SpecErrorKind::WrongType, message, None);
    }
    let message = if path.is_empty() { msg } else { format!("`{path}`: {msg}") };
    located(SpecErrorKind::Invalid, message, None)
}

fn from_issue(doc: &DeTable, issue: Issue) -> Found {
    Found {
        kind: issue.kind,
        message: format!("`{}` {}", issue.path, issue.message),
        hint: issue.hint,
        span: span_of_path(doc, &issue.path),
        path: issue.path,
    }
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
    span_in(doc, path, false)
}

/// As [`span_of_path`]; with `key`, the span of the last key rather than of its value.
fn span_in(doc: &DeTable, path: &str, key_span: bool) -> Option<Range<usize>> {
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
                if parts.peek().is_none()
                    && !key_span
                    && !matches!(value.get_ref(), DeValue::Table(_))
                {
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

    fn with(text: &str, args: &[&str]) -> Result<JobSpec, SpecErrors> {
        let set = args.iter().map(|a| Override::parse(a).unwrap()).collect();
        parse_with(text, "job.toml", &Overrides { set, preview: false })
    }

    const SIM: &str = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[material]\n\
                       model = \"elastic\"\n[simulation]\ngrid_resolution = 32\n";

    #[test]
    fn an_override_is_checked_as_the_same_key_in_the_file() {
        for (key, line) in [
            ("simulation.substep_dtt", "substep_dtt = 1e-4"),
            ("simulation.substep_dt", "substep_dt = \"fast\""),
            ("simulation.walls", "walls = 100"),
            ("simulation.grid_resolution", "grid_resolution = -1"),
            ("simulation.grid_resolution", "grid_resolution = \"fine\""),
        ] {
            let value = line.split_once(" = ").unwrap().1;
            let in_file = parse(
                &format!("{SIM}{line}\n").replace("grid_resolution = 32\ngrid", "grid"),
                "job.toml",
            )
            .unwrap_err()
            .0
            .remove(0);
            let arg = format!("{key}={value}");
            let by_set = with(SIM, &[&arg]).unwrap_err().0.remove(0);
            assert_eq!(
                (by_set.kind, &by_set.message, &by_set.hint),
                (in_file.kind, &in_file.message, &in_file.hint),
                "{arg}"
            );
            assert_eq!(by_set.file, format!("--set {arg}"));
            assert_eq!(by_set.location, None);
            assert!(in_file.location.is_some());
        }
        let e = with(SIM, &["simulation.substep_dtt=1e-4"]).unwrap_err().to_string();
        assert_eq!(
            e,
            "unknown key `substep_dtt` in [simulation] at --set simulation.substep_dtt=1e-4; did you \
             mean `substep_dt`?"
        );
    }

    #[test]
    fn other_mistakes_keep_the_file_line_and_column() {
        // The override adds a line above the mistake; the error still points at the file's line.
        let text = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\nfram = 3\n";
        let plain = parse(text, "job.toml").unwrap_err().0.remove(0);
        let e = with(text, &["scene.count=10", "job.output_dir=\"o\""]).unwrap_err().0.remove(0);
        assert_eq!(e, plain);
        assert_eq!(e.location.map(|l| (l.line, l.column)), Some((6, 1)));
        // A range check of a key the file sets.
        let text = format!("{SIM}walls = 9\n");
        let plain = parse(&text, "job.toml").unwrap_err().0.remove(0);
        let e = with(&text, &["scene.count=10"]).unwrap_err().0.remove(0);
        assert_eq!(e, plain);
        // A syntax error is the file's whatever the overrides.
        let e = with("[job\n", &["job.name=a"]).unwrap_err().0.remove(0);
        assert_eq!((e.kind, e.file.as_str()), (SpecErrorKind::Syntax, "job.toml"));
        // An override can also fix the file.
        assert!(parse("[job]\nname = \"a\"\n", "j").is_err());
        assert!(with("[job]\nname = \"a\"\n", &["scene.builtin=torus"]).is_ok());
    }

    #[test]
    fn overrides_set_values_and_the_last_one_wins() {
        let spec = with(
            SIM,
            &[
                "simulation.grid_resolution=48",
                "output.frames=7",
                "output.frames=9",
                "scene.path=scenes/a.ply",
                "scene.builtin=ball",
            ],
        );
        let e = spec.unwrap_err().to_string();
        assert!(
            e.contains("together with `scene.path`") && e.contains("at --set scene.builtin=ball"),
            "{e}"
        );
        let spec = with(
            SIM.replace("builtin = \"ball\"", "").as_str(),
            &[
                "simulation.n_grid=48",
                "output.frames=7",
                "output.frames=9",
                "scene.path=scenes/a.ply",
            ],
        )
        .unwrap();
        assert_eq!(spec.simulation.unwrap().grid_resolution, 48);
        assert_eq!(spec.output.frames, 9);
        assert_eq!(spec.scene.path, Some("scenes/a.ply".into()));
        // A path error names the argument too.
        let e = with(SIM, &["job.name.x=1"]).unwrap_err().to_string();
        assert!(
            e.starts_with("`job.name` is a string, not a table")
                && e.contains("at --set job.name.x=1"),
            "{e}"
        );
        // A new array-of-tables entry without its `kind`.
        let e = with(SIM, &["boundary.0.radius=0.2"]).unwrap_err().to_string();
        assert!(e.contains("missing key `boundary[0].kind` at --set boundary.0.radius=0.2"), "{e}");
    }

    #[test]
    fn preview_reparses_the_file_with_its_values() {
        let text =
            format!("{SIM}[output]\nframes = 100\n[render.ground]\n").replace("= 32", "= 64");
        let full = parse(&text, "job.toml").unwrap();
        let preview = Overrides { set: vec![], preview: true };
        let p = parse_with(&text, "job.toml", &preview).unwrap();
        assert_eq!(p.job.name, "a-preview");
        assert_eq!(p.output.frames, overrides::PREVIEW_MAX_FRAMES);
        assert_eq!((p.camera.width, p.camera.height), (Some(320), Some(240)));
        assert_eq!(p.simulation.as_ref().unwrap().grid_resolution, 32);
        // Defaults that follow from other keys follow from the preview's: the ground lies on the
        // coarser grid's floor wall.
        let coarse = parse(&text.replace("= 64", "= 32"), "job.toml").unwrap();
        let height = |s: &JobSpec| s.render.ground.as_ref().unwrap().height;
        assert_eq!(height(&p), height(&coarse));
        assert_ne!(height(&p), height(&full));
        let hash = super::super::hash::content_hash;
        assert_ne!(hash(&full), hash(&p));
        // --set comes first, and the preview reduces the job it makes.
        let set = vec![Override::parse("simulation.grid_resolution=128").unwrap()];
        let p = parse_with(&text, "job.toml", &Overrides { set, preview: true }).unwrap();
        assert_eq!(p.simulation.unwrap().grid_resolution, 64);
    }
}
