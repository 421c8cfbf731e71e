//! Errors about a job spec, each pointing at the file, line and column it is about.

use std::fmt;

/// What kind of mistake a [`SpecError`] reports (tests and tools match on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpecErrorKind {
    /// The spec file could not be read.
    Io,
    /// The text is not valid TOML.
    Syntax,
    /// A key that the spec does not have.
    UnknownKey,
    /// A string that is not one of the allowed choices.
    UnknownVariant,
    /// A required key is absent.
    MissingKey,
    /// A value of the wrong type.
    WrongType,
    /// A number outside its allowed range.
    OutOfRange,
    /// A value that is well-typed and in range but cannot be used (conflicts, bad names).
    Invalid,
}

/// A 1-based line and column (in characters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    pub line: usize,
    pub column: usize,
}

/// One mistake in a job spec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SpecError {
    pub kind: SpecErrorKind,
    /// The spec file as the user named it.
    pub file: String,
    pub location: Option<Location>,
    /// What is wrong, as a sentence fragment ("unknown key `fram_dt`").
    pub message: String,
    /// How to fix it ("did you mean `frame_dt`?").
    pub hint: Option<String>,
    /// The offending source line with a caret under the span.
    pub snippet: Option<String>,
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at {}", self.message, self.file)?;
        if let Some(loc) = self.location {
            write!(f, ":{}:{}", loc.line, loc.column)?;
        }
        if let Some(hint) = &self.hint {
            write!(f, "; {hint}")?;
        }
        if let Some(snippet) = &self.snippet {
            write!(f, "\n{snippet}")?;
        }
        Ok(())
    }
}

/// Every mistake found in one spec (serde stops at the first; validation reports them all).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SpecErrors(pub Vec<SpecError>);

impl SpecErrors {
    pub fn single(error: SpecError) -> Self {
        Self(vec![error])
    }

    /// The kind of the first error.
    pub fn first_kind(&self) -> Option<SpecErrorKind> {
        self.0.first().map(|e| e.kind)
    }
}

impl fmt::Display for SpecErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for SpecErrors {}

/// Most characters of a source line a snippet shows; a longer line is cut to a window around the
/// span, so a huge value does not flood the terminal.
pub const SNIPPET_WIDTH: usize = 200;

/// Turns a byte span of `text` into a location and a caret snippet.
pub(crate) fn locate(text: &str, span: std::ops::Range<usize>) -> (Location, String) {
    let start = floor_char_boundary(text, span.start.min(text.len()));
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let line = text[..start].matches('\n').count() + 1;
    let column = text[line_start..start].chars().count() + 1;
    let source_line: Vec<char> =
        text[line_start..line_end].trim_end_matches('\r').chars().collect();
    let end = floor_char_boundary(text, span.end.clamp(start, line_end));
    let width = text[start..end].chars().count().max(1);
    // The window of the line that is shown: all of it when it is short enough, else up to
    // SNIPPET_WIDTH characters that begin a little before the span.
    let (from, to) = if source_line.len() <= SNIPPET_WIDTH {
        (0, source_line.len())
    } else {
        let from = (column - 1).saturating_sub(SNIPPET_WIDTH / 4).min(source_line.len());
        (from, (from + SNIPPET_WIDTH).min(source_line.len()))
    };
    let mut shown: String = source_line[from..to].iter().collect();
    let mut caret_column = column - 1 - from;
    if from > 0 {
        shown.insert(0, '…');
        caret_column += 1;
    }
    if to < source_line.len() {
        shown.push('…');
    }
    let width = width.min(to.saturating_sub(column - 1).max(1));
    let gutter = line.to_string();
    let pad = " ".repeat(gutter.len());
    let snippet = format!(
        "{pad} |\n{gutter} | {shown}\n{pad} | {}{}",
        " ".repeat(caret_column),
        "^".repeat(width)
    );
    (Location { line, column }, snippet)
}

/// The largest char boundary of `text` at or below `i`.
fn floor_char_boundary(text: &str, mut i: usize) -> usize {
    while i > 0 && !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// Most characters of a message that echoes a value from the spec.
pub const MESSAGE_WIDTH: usize = 300;

/// `text` cut to `max` characters, with `…` where it was cut.
pub(crate) fn clip(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        Some((i, _)) => format!("{}…", &text[..i]),
        None => text.to_string(),
    }
}

/// The candidate closest to `word` by edit distance, if it is close enough to be a likely typo.
pub(crate) fn nearest<'a>(
    word: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<&'a str> {
    // A word far longer than any key is no typo of one, and comparing it would cost its length
    // times every candidate's.
    if word.chars().count() > 64 {
        return None;
    }
    let limit = (word.chars().count() / 3).max(2);
    candidates
        .into_iter()
        .map(|c| (strsim::damerau_levenshtein(word, c), c))
        .filter(|&(d, _)| d <= limit)
        .min_by_key(|&(d, _)| d)
        .map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locate_gives_line_column_and_caret() {
        let text = "[a]\nx = 1\n  fram_dt = 2\n";
        let start = text.find("fram_dt").unwrap();
        let (loc, snippet) = locate(text, start..start + 7);
        assert_eq!(loc, Location { line: 3, column: 3 });
        assert_eq!(snippet, "  |\n3 |   fram_dt = 2\n  |   ^^^^^^^");
    }

    #[test]
    fn a_long_line_is_cut_to_a_window_around_the_span() {
        let value = "x".repeat(10_000_000);
        let text = format!("[job]\nname = \"{value}\" # end\n");
        let start = text.find('"').unwrap();
        let (loc, snippet) = locate(&text, start..start + value.len() + 2);
        assert_eq!(loc, Location { line: 2, column: 8 });
        assert!(snippet.chars().count() < 3 * SNIPPET_WIDTH, "{} characters", snippet.len());
        let lines: Vec<&str> = snippet.lines().collect();
        assert!(lines[1].starts_with("2 | name = \"xxx") && lines[1].ends_with('…'), "{snippet}");
        // The caret still starts under the value.
        assert_eq!(lines[2].find('^'), lines[1].find('"'));
        // Far into a line, the window starts shortly before the span.
        let text = format!("a = \"{value}\", b = 1\n");
        let start = text.find(", b").unwrap() + 2;
        let (_, snippet) = locate(&text, start..start + 1);
        let lines: Vec<&str> = snippet.lines().collect();
        assert!(lines[1].starts_with("1 | …xxx") && lines[1].ends_with(", b = 1"), "{snippet}");
        // In characters: the window's `…` is one character but three bytes.
        let b_at = lines[1].find("b = 1").map(|i| lines[1][..i].chars().count());
        assert_eq!(lines[2].find('^'), b_at);
        assert_eq!(clip("abcdef", 3), "abc…");
        assert_eq!(clip("abc", 3), "abc");
    }

    #[test]
    fn nearest_finds_typos_only() {
        let keys = ["frame_dt", "frames", "fps"];
        assert_eq!(nearest("fram_dt", keys), Some("frame_dt"));
        assert_eq!(nearest("fsp", keys), Some("fps"));
        assert_eq!(nearest("background", keys), None);
    }
}
