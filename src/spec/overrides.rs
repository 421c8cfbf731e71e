//! Overrides of a spec's keys from the command line: `--set key.path=value`, the `--preview` set
//! and the combinations of `submit --sweep`.
//!
//! An override is an edit of the spec's TOML text made before the text is parsed ([`apply`]), so
//! it is checked exactly as the same key written in the file: an unknown key gets the same "did
//! you mean" hint, a value of the wrong type the same message, and defaults that depend on other
//! keys are resolved from the edited text. [`super::load::parse_with`] does that and names the
//! argument, not a line of the edited text, in its errors. Relative paths in values are relative
//! to the spec's folder, as in the file. Pure: no I/O.
//!
//! A key path is dotted, `simulation.substep_dt`; a number indexes an array or array of tables
//! (`boundary.0.kind`), and the index one past the last entry appends one. The value is TOML (a
//! number, `true`, `"text"`, `[1, 0, 0]`, `{ kind = "walls" }`); text that is not a TOML value is
//! taken as a string, so `scene.path=scenes/a.ply` needs no quotes.

use std::fmt;

use toml_edit::{Array, ArrayOfTables, DocumentMut, InlineTable, Item, Table, Value};

use super::{DEFAULT_IMAGE_SIZE, JobSpec, KEY_ALIASES};

/// One step of a key path.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Segment {
    Key(String),
    Index(usize),
}

/// Where an override came from, for error messages.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Origin {
    Set,
    Preview,
    Sweep,
}

/// One key set to one value.
#[derive(Debug, Clone)]
pub struct Override {
    /// `key.path=value`, as `--set` takes it back.
    arg: String,
    origin: Origin,
    path: Vec<Segment>,
    value: Value,
}

impl PartialEq for Override {
    fn eq(&self, other: &Self) -> bool {
        self.arg == other.arg && self.origin == other.origin
    }
}

impl Override {
    /// Parses a `--set` argument, `key.path=value`.
    pub fn parse(arg: &str) -> Result<Self, String> {
        let Some((key, value)) = arg.split_once('=') else {
            return Err(format!(
                "`{}` has no `=`: give KEY.PATH=VALUE, e.g. simulation.substep_dt=1e-4",
                super::errors::clip(arg, 200)
            ));
        };
        let path = parse_path(key)?;
        let value = parse_value(value)?;
        Ok(Self { arg: arg.trim().to_string(), origin: Origin::Set, path, value })
    }

    fn made(origin: Origin, path: &str, value: Value) -> Self {
        let path = parse_path(path).unwrap_or_default();
        let arg = format!("{}={}", path_text(&path), value.to_string().trim());
        Self { arg, origin, path, value }
    }

    /// `key.path=value`: what `--set` takes to give this override again (stage commands of a
    /// queued or exported job get it so).
    pub fn arg(&self) -> &str {
        &self.arg
    }

    /// The key path, its steps.
    pub fn path(&self) -> &[Segment] {
        &self.path
    }

    /// The value as TOML text.
    pub fn value_text(&self) -> String {
        self.value.to_string().trim().to_string()
    }

    /// How error messages name the override: the argument that gave it.
    pub fn label(&self) -> String {
        let arg = super::errors::clip(&self.arg, 200);
        match self.origin {
            Origin::Set => format!("--set {arg}"),
            Origin::Preview => format!("--preview ({arg})"),
            Origin::Sweep => format!("--sweep {arg}"),
        }
    }
}

impl fmt::Display for Override {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.arg)
    }
}

/// What the command line changes in a spec: `--set` overrides in order (a later one wins), then
/// the `--preview` set when asked for.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    pub set: Vec<Override>,
    pub preview: bool,
}

impl Overrides {
    pub fn none() -> Self {
        Self::default()
    }

    pub fn is_empty(&self) -> bool {
        self.set.is_empty() && !self.preview
    }

    /// The flags that give these overrides to a stage command: `--set ARG` each, `--preview`.
    pub fn stage_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        for o in &self.set {
            args.push("--set".to_string());
            args.push(o.arg.clone());
        }
        if self.preview {
            args.push("--preview".to_string());
        }
        args
    }
}

/// Parses a dotted key path; numbers are indices.
fn parse_path(key: &str) -> Result<Vec<Segment>, String> {
    let key = key.trim();
    if key.is_empty() {
        return Err("the key path before `=` is empty: give e.g. output.frames=24".into());
    }
    let mut path = Vec::new();
    for part in key.split('.') {
        let part = part.trim();
        if part.is_empty() {
            return Err(format!(
                "`{}` has an empty key between dots: write the path as section.key, e.g. \
                 simulation.substep_dt",
                super::errors::clip(key, 200)
            ));
        }
        match part.parse::<usize>() {
            Ok(i) if part.bytes().all(|b| b.is_ascii_digit()) => {
                if path.is_empty() {
                    return Err(format!(
                        "`{}` starts with an index: the top level of a spec is a table of \
                         sections, e.g. boundary.0.kind",
                        super::errors::clip(key, 200)
                    ));
                }
                path.push(Segment::Index(i));
            }
            _ => path.push(Segment::Key(part.to_string())),
        }
    }
    Ok(path)
}

/// `a.b.0.c` for a path.
fn path_text(path: &[Segment]) -> String {
    path.iter()
        .map(|s| match s {
            Segment::Key(k) => k.clone(),
            Segment::Index(i) => i.to_string(),
        })
        .collect::<Vec<_>>()
        .join(".")
}

/// A value as TOML, or the text as a string when it is not TOML (`scenes/a.ply`, `ball`).
fn parse_value(text: &str) -> Result<Value, String> {
    let t = text.trim();
    match t.parse::<Value>() {
        Ok(mut v) => {
            v.decor_mut().clear();
            Ok(v)
        }
        Err(e) => {
            let shown = super::errors::clip(t, 200);
            if t.starts_with(['[', '{', '"', '\'']) {
                let why: Vec<&str> =
                    e.message().lines().map(str::trim).filter(|l| !l.is_empty()).collect();
                return Err(format!(
                    "`{shown}` is not a TOML value ({}); write arrays as [1, 0, 0], tables as \
                     {{ key = 1 }} and strings as \"text\"",
                    why.join(", ")
                ));
            }
            if t.parse::<f64>().is_ok() {
                return Err(format!(
                    "`{shown}` is not a TOML number: write it as TOML does, e.g. 0.5, 1e-4, 2.0"
                ));
            }
            Ok(Value::from(t))
        }
    }
}

/// Why an override cannot be applied: which one, and what is wrong with its path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApplyError {
    /// Index into the overrides given to [`apply`].
    pub index: usize,
    pub message: String,
    pub hint: Option<String>,
}

/// The spellings of a key (its name and its aliases), the canonical one first.
pub(crate) fn spellings(key: &str) -> Vec<&str> {
    match KEY_ALIASES.iter().find(|(k, a)| *k == key || a.contains(&key)) {
        Some((k, a)) => std::iter::once(*k).chain(a.iter().copied()).collect(),
        None => vec![key],
    }
}

/// The canonical spelling of a key.
pub(crate) fn canonical(key: &str) -> &str {
    KEY_ALIASES.iter().find(|(_, a)| a.contains(&key)).map_or(key, |(k, _)| k)
}

/// The spec text with the overrides applied in order. The text must be valid TOML (the caller
/// reports it in the file's words when it is not).
pub fn apply(text: &str, overrides: &[Override]) -> Result<String, ApplyError> {
    let mut doc: DocumentMut = text.parse().map_err(|e: toml_edit::TomlError| ApplyError {
        index: 0,
        message: format!("the spec is not valid TOML: {}", e.message()),
        hint: None,
    })?;
    for (index, o) in overrides.iter().enumerate() {
        let mut done = Vec::new();
        set_item(doc.as_item_mut(), &o.path, &o.value, &mut done)
            .map_err(|(message, hint)| ApplyError { index, message, hint })?;
    }
    Ok(doc.to_string())
}

type StepError = (String, Option<String>);

fn kind_of(item: &Item) -> &'static str {
    match item {
        Item::Value(v) => match v {
            Value::String(_) => "a string",
            Value::Integer(_) => "an integer",
            Value::Float(_) => "a number",
            Value::Boolean(_) => "a boolean",
            Value::Datetime(_) => "a date",
            Value::Array(_) => "an array",
            Value::InlineTable(_) => "a table",
        },
        Item::Table(_) => "a table",
        Item::ArrayOfTables(_) => "an array of tables",
        Item::None => "nothing",
    }
}

fn set_item(
    item: &mut Item,
    rest: &[Segment],
    value: &Value,
    done: &mut Vec<Segment>,
) -> Result<(), StepError> {
    let Some((first, tail)) = rest.split_first() else {
        return Err(("the key path is empty".into(), None));
    };
    match first {
        Segment::Key(key) => {
            let inline = matches!(item, Item::Value(_));
            let kind = kind_of(item);
            let Some(table) = item.as_table_like_mut() else {
                let at = path_text(done);
                let hint = match kind {
                    "an array of tables" | "an array" => {
                        Some(format!("index it first, e.g. `{at}.0.{key}`"))
                    }
                    _ => None,
                };
                return Err((
                    format!("`{at}` is {kind}, not a table, so it has no key `{key}`"),
                    hint,
                ));
            };
            let names = spellings(key);
            if tail.is_empty() {
                // Another spelling of the same key would be a duplicate.
                for other in names.iter().filter(|n| **n != key.as_str()) {
                    table.remove(other);
                }
                table.insert(key, Item::Value(value.clone()));
                return Ok(());
            }
            let name = names
                .iter()
                .copied()
                .find(|n| table.contains_key(n))
                .unwrap_or(key.as_str())
                .to_string();
            if !table.contains_key(&name) {
                let new = match (&tail[0], inline) {
                    (Segment::Index(_), false) => Item::ArrayOfTables(ArrayOfTables::new()),
                    (Segment::Index(_), true) => Item::Value(Value::Array(Array::new())),
                    (Segment::Key(_), false) => {
                        let mut t = Table::new();
                        t.set_implicit(true);
                        Item::Table(t)
                    }
                    (Segment::Key(_), true) => Item::Value(Value::InlineTable(InlineTable::new())),
                };
                table.insert(&name, new);
            }
            done.push(Segment::Key(name.clone()));
            match table.get_mut(&name) {
                Some(child) => set_item(child, tail, value, done),
                None => Err((format!("cannot set `{}`", path_text(done)), None)),
            }
        }
        Segment::Index(i) => {
            let i = *i;
            let at = path_text(done);
            let kind = kind_of(item);
            let out_of_range = |len: usize| {
                if len == 0 {
                    return (
                        format!(
                            "`{at}` has no entries in the spec (a default is not one), so there \
                             is no index {i}"
                        ),
                        Some(format!(
                            "set it whole, e.g. `{at}=[...]`, or add entries from `{at}.0` on"
                        )),
                    );
                }
                let entries = if len == 1 { "entry" } else { "entries" };
                (
                    format!("`{at}` has {len} {entries}, so there is no index {i}"),
                    Some(format!(
                        "give an index up to {len} (`{at}.{len}` appends an entry after the last)"
                    )),
                )
            };
            done.push(Segment::Index(i));
            match item {
                Item::ArrayOfTables(tables) => {
                    let len = tables.len();
                    if i > len {
                        return Err(out_of_range(len));
                    }
                    if i == len {
                        tables.push(Table::new());
                    }
                    let Some(slot) = tables.get_mut(i) else { return Err(out_of_range(len)) };
                    if tail.is_empty() {
                        return match value {
                            Value::InlineTable(t) => {
                                *slot = t.clone().into_table();
                                Ok(())
                            }
                            _ => Err((
                                format!("`{at}` is an array of tables, so `{at}.{i}` is a table"),
                                Some(format!(
                                    "give a table, e.g. `{at}.{i}={{ kind = \"walls\" }}`, or set \
                                     its keys one by one, e.g. `{at}.{i}.kind=walls`"
                                )),
                            )),
                        };
                    }
                    let mut child = Item::Table(std::mem::take(slot));
                    let result = set_item(&mut child, tail, value, done);
                    if let Item::Table(t) = child {
                        *slot = t;
                    }
                    result
                }
                Item::Value(Value::Array(array)) => {
                    let len = array.len();
                    if i > len {
                        return Err(out_of_range(len));
                    }
                    if tail.is_empty() {
                        if i == len {
                            array.push(value.clone());
                        } else {
                            array.replace(i, value.clone());
                        }
                        return Ok(());
                    }
                    if i == len {
                        array.push(InlineTable::new());
                    }
                    let Some(slot) = array.get_mut(i) else { return Err(out_of_range(len)) };
                    let mut child = Item::Value(std::mem::replace(slot, Value::from(false)));
                    let result = set_item(&mut child, tail, value, done);
                    if let Item::Value(v) = child {
                        *slot = v;
                    }
                    result
                }
                _ => Err((format!("`{at}` is {kind}, not an array, so it has no index {i}"), None)),
            }
        }
    }
}

/// Whether an error about the key at `error_path` (as [`super::load`] writes paths:
/// `boundary[0].kind`) is about this override's key, and how closely: the length of the matched
/// path, longer being closer. `exists` says whether a path is in the spec file without overrides.
pub(crate) fn match_len(
    o: &Override,
    error_path: &str,
    exists: impl Fn(&str) -> bool,
) -> Option<usize> {
    let error = error_segments(error_path);
    let own: Vec<Segment> = o.path.iter().map(canonical_segment).collect();
    let common = error.iter().zip(&own).take_while(|(a, b)| a == b).count();
    if common == own.len() {
        // The key itself or something inside its value.
        return Some(own.len());
    }
    if common == error.len() && !exists(error_path) {
        // A table the override made (a new `[[boundary]]` entry missing its `kind`).
        return Some(common);
    }
    None
}

fn canonical_segment(s: &Segment) -> Segment {
    match s {
        Segment::Key(k) => Segment::Key(canonical(k).to_string()),
        Segment::Index(i) => Segment::Index(*i),
    }
}

/// `camera.keyframes[1].time` as segments, keys in their canonical spelling.
fn error_segments(path: &str) -> Vec<Segment> {
    let mut out = Vec::new();
    if path.is_empty() {
        return out;
    }
    for part in path.split('.') {
        let mut pieces = part.split('[');
        if let Some(name) = pieces.next()
            && !name.is_empty()
        {
            out.push(Segment::Key(canonical(name).to_string()));
        }
        for index in pieces {
            if let Ok(i) = index.trim_end_matches(']').parse() {
                out.push(Segment::Index(i));
            }
        }
    }
    out
}

/// Frames of a preview: `output.frames` is capped at this.
pub const PREVIEW_MAX_FRAMES: u32 = 24;
/// Width of a preview's frames: the size is halved, and cut further to at most this width.
pub const PREVIEW_MAX_WIDTH: u32 = 480;
/// `simulation.grid_resolution` of a preview is halved, but not below this (a grid already at
/// or below it is kept).
pub const PREVIEW_GRID_FLOOR: u32 = 32;
/// `scene.fill.grid_resolution` of a preview is halved, but not below this.
pub const PREVIEW_FILL_GRID_FLOOR: u32 = 16;
/// A preview's `job.name` is the job's with this suffix, so it has its own output folder.
pub const PREVIEW_SUFFIX: &str = "-preview";
/// The longest `job.name` (validation refuses longer names).
pub const MAX_NAME_LEN: usize = 100;

/// The overrides `--preview` adds to a parsed spec (its `--set` overrides already applied): its
/// own name and output folder (`job.name` + `-preview`), at most [`PREVIEW_MAX_FRAMES`] frames,
/// the image size halved and at most [`PREVIEW_MAX_WIDTH`] wide (aspect kept; a size that comes
/// from a camera file is kept unless the spec sets both `camera.width` and `camera.height`), and
/// with a `[material]` the simulation grid halved down to [`PREVIEW_GRID_FLOOR`] nodes (walls
/// made thinner where the smaller grid needs it) and an enabled fill's grid halved down to
/// [`PREVIEW_FILL_GRID_FLOOR`].
pub fn preview(spec: &JobSpec) -> Vec<Override> {
    let mut out = Vec::new();
    let mut push =
        |path: &str, value: Value| out.push(Override::made(Origin::Preview, path, value));
    let name = cut(&spec.job.name, MAX_NAME_LEN - PREVIEW_SUFFIX.len());
    push("job.name", Value::from(format!("{name}{PREVIEW_SUFFIX}")));
    if spec.output.frames > PREVIEW_MAX_FRAMES {
        push("output.frames", Value::from(i64::from(PREVIEW_MAX_FRAMES)));
    }
    let c = &spec.camera;
    let from_file =
        c.cameras_json.is_some() || c.transforms_json.is_some() || c.nerfstudio.is_some();
    let size = match (c.width, c.height) {
        (Some(w), Some(h)) => Some((w, h)),
        _ if !from_file => Some((
            c.width.unwrap_or(DEFAULT_IMAGE_SIZE.0),
            c.height.unwrap_or(DEFAULT_IMAGE_SIZE.1),
        )),
        _ => None,
    };
    if let Some((w, h)) = size {
        let (pw, ph) = preview_size(w, h);
        push("camera.width", Value::from(i64::from(pw)));
        push("camera.height", Value::from(i64::from(ph)));
    }
    if spec.material.is_some() {
        let sim = spec.simulation.clone().unwrap_or_default();
        let g = halved(sim.grid_resolution, PREVIEW_GRID_FLOOR);
        if g != sim.grid_resolution {
            push("simulation.grid_resolution", Value::from(i64::from(g)));
            if sim.walls > g / 4 {
                push("simulation.walls", Value::from(i64::from(g / 4)));
            }
        }
    }
    let fill = &spec.scene.fill;
    if fill.enabled {
        let g = halved(fill.grid_resolution, PREVIEW_FILL_GRID_FLOOR);
        if g != fill.grid_resolution {
            push("scene.fill.grid_resolution", Value::from(i64::from(g)));
        }
    }
    out
}

/// A preview's image size: half of `w`×`h`, and at most [`PREVIEW_MAX_WIDTH`] wide.
pub fn preview_size(w: u32, h: u32) -> (u32, u32) {
    let scale = 0.5f64.min(f64::from(PREVIEW_MAX_WIDTH) / f64::from(w.max(1)));
    let side = |v: u32| ((f64::from(v) * scale).round() as u32).max(1);
    (side(w), side(h))
}

/// Half of `n`, but not below `floor` (and never above `n`).
fn halved(n: u32, floor: u32) -> u32 {
    (n / 2).max(n.min(floor))
}

/// The first `max` bytes of an ASCII name (job names are ASCII).
fn cut(name: &str, max: usize) -> &str {
    match name.char_indices().nth(max) {
        Some((i, _)) => &name[..i],
        None => name,
    }
}

/// Most jobs one `submit --sweep` queues.
pub const MAX_SWEEP_JOBS: usize = 1000;

/// `--sweep key.path=v1,v2,...`: the values one key takes, one job each.
#[derive(Debug, Clone)]
pub struct Sweep {
    arg: String,
    path: Vec<Segment>,
    /// Each value as given, and as TOML.
    values: Vec<(String, Value)>,
}

impl Sweep {
    /// Parses `key.path=v1,v2,...`. Commas inside brackets, braces or quotes belong to the value:
    /// `render.background=[1, 0, 0],[0, 0, 1]` is two values.
    pub fn parse(arg: &str) -> Result<Self, String> {
        let Some((key, list)) = arg.split_once('=') else {
            return Err(format!(
                "`{}` has no `=`: give KEY.PATH=V1,V2,..., e.g. simulation.substep_dt=1e-4,5e-5",
                super::errors::clip(arg, 200)
            ));
        };
        let path = parse_path(key)?;
        let mut values = Vec::new();
        for raw in split_values(list)? {
            let raw = raw.trim();
            if raw.is_empty() {
                return Err(format!(
                    "`{}` has an empty value: separate values with single commas, e.g. \
                     output.frames=24,48",
                    super::errors::clip(arg, 200)
                ));
            }
            values.push((raw.to_string(), parse_value(raw)?));
        }
        let mut seen = std::collections::HashSet::new();
        if let Some((raw, _)) = values.iter().find(|(raw, _)| !seen.insert(raw.clone())) {
            return Err(format!("`{raw}` is given twice in `{}`", super::errors::clip(arg, 200)));
        }
        Ok(Self { arg: arg.trim().to_string(), path, values })
    }

    /// The argument as given.
    pub fn arg(&self) -> &str {
        &self.arg
    }

    /// The key path as written, dotted.
    pub fn key(&self) -> String {
        path_text(&self.path)
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    fn value_override(&self, i: usize) -> Override {
        let (raw, value) = &self.values[i];
        let arg = format!("{}={raw}", path_text(&self.path));
        Override { arg, origin: Origin::Sweep, path: self.path.clone(), value: value.clone() }
    }

    /// The last key of the path, which names the value in job names.
    fn leaf(&self) -> String {
        self.path
            .iter()
            .rev()
            .find_map(|s| match s {
                Segment::Key(k) => Some(k.clone()),
                Segment::Index(_) => None,
            })
            .unwrap_or_default()
    }
}

/// Splits `a,b,[1, 2],{ x = 1 },"c,d"` at the commas outside brackets, braces and quotes.
fn split_values(list: &str) -> Result<Vec<&str>, String> {
    let mut parts = Vec::new();
    let (mut depth, mut quote, mut start) = (0i32, None::<char>, 0);
    let mut chars = list.char_indices();
    while let Some((i, c)) = chars.next() {
        match quote {
            Some(q) => {
                if c == '\\' && q == '"' {
                    chars.next();
                } else if c == q {
                    quote = None;
                }
            }
            None => match c {
                '"' | '\'' => quote = Some(c),
                '[' | '{' => depth += 1,
                ']' | '}' => depth -= 1,
                ',' if depth == 0 => {
                    parts.push(&list[start..i]);
                    start = i + 1;
                }
                _ => {}
            },
        }
    }
    if depth != 0 || quote.is_some() {
        return Err(format!(
            "`{}` has an unclosed bracket, brace or quote",
            super::errors::clip(list, 200)
        ));
    }
    parts.push(&list[start..]);
    Ok(parts)
}

/// One job of a sweep: its name and the overrides that make it (the sweep's values and
/// `job.name`), to apply after the `--set` ones.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepJob {
    pub name: String,
    pub overrides: Vec<Override>,
}

/// The jobs of a grid of sweeps: every combination of their values (the first sweep varies
/// slowest), each named `BASE-KEY_VALUE-KEY_VALUE...` with the last key of each path and the value
/// with characters a name cannot hold replaced by `_` (e.g. `jelly-substep_dt_1e-4`). Names that
/// would not be distinct or would be longer than `max_name` are `BASE-N` (1-based) instead.
pub fn sweep_jobs(base: &str, sweeps: &[Sweep], max_name: usize) -> Result<Vec<SweepJob>, String> {
    let mut seen = std::collections::HashSet::new();
    if let Some(s) = sweeps
        .iter()
        .find(|s| !seen.insert(s.path.iter().map(canonical_segment).collect::<Vec<_>>()))
    {
        return Err(format!("`{}` is swept twice: give all its values in one --sweep", s.key()));
    }
    let count = sweeps.iter().try_fold(1usize, |n, s| n.checked_mul(s.len())).unwrap_or(usize::MAX);
    if count > MAX_SWEEP_JOBS {
        return Err(format!(
            "the sweep makes {} jobs, more than {MAX_SWEEP_JOBS}; sweep fewer keys or values",
            if count == usize::MAX { "too many".to_string() } else { count.to_string() }
        ));
    }
    let mut combos: Vec<Vec<usize>> = vec![vec![]];
    for s in sweeps {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                (0..s.len()).map(move |i| {
                    let mut c = c.clone();
                    c.push(i);
                    c
                })
            })
            .collect();
    }
    let described: Vec<String> = combos
        .iter()
        .map(|c| {
            let mut name = base.to_string();
            for (s, &i) in sweeps.iter().zip(c) {
                let value = sanitize(&s.values[i].0);
                let value = if value.is_empty() { format!("v{}", i + 1) } else { value };
                name.push_str(&format!("-{}_{value}", s.leaf()));
            }
            name
        })
        .collect();
    let distinct = described.iter().collect::<std::collections::HashSet<_>>().len() == combos.len();
    let names = if distinct && described.iter().all(|n| n.len() <= max_name) {
        described
    } else {
        let width = combos.len().to_string().len();
        let base = cut(base, max_name.saturating_sub(width + 1));
        (1..=combos.len()).map(|n| format!("{base}-{n:0width$}")).collect()
    };
    Ok(combos
        .iter()
        .zip(names)
        .map(|(c, name)| {
            let mut overrides: Vec<Override> =
                sweeps.iter().zip(c).map(|(s, &i)| s.value_override(i)).collect();
            overrides.push(Override::made(Origin::Sweep, "job.name", Value::from(name.clone())));
            SweepJob { name, overrides }
        })
        .collect())
}

/// `value` with every character a job name cannot hold replaced by `_`, runs of `_` folded and
/// `_` trimmed from the ends.
fn sanitize(value: &str) -> String {
    let mut out = String::new();
    for c in value.chars() {
        let c = if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' };
        if !(c == '_' && out.ends_with('_')) {
            out.push(c);
        }
    }
    out.trim_matches('_').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(args: &[&str]) -> Vec<Override> {
        args.iter().map(|a| Override::parse(a).unwrap()).collect()
    }

    fn applied(text: &str, args: &[&str]) -> String {
        apply(text, &set(args)).unwrap()
    }

    #[test]
    fn values_are_toml_or_else_strings() {
        let o = Override::parse("simulation.substep_dt=1e-4").unwrap();
        assert_eq!(o.path, [Segment::Key("simulation".into()), Segment::Key("substep_dt".into())]);
        assert_eq!(o.value.as_float(), Some(1e-4));
        assert_eq!(
            Override::parse("scene.path=scenes/a.ply").unwrap().value.as_str(),
            Some("scenes/a.ply")
        );
        assert_eq!(Override::parse("scene.builtin = torus").unwrap().value.as_str(), Some("torus"));
        assert_eq!(Override::parse("job.name=\"123\"").unwrap().value.as_str(), Some("123"));
        assert_eq!(Override::parse("output.video=false").unwrap().value.as_bool(), Some(false));
        assert!(Override::parse("render.background=[1, 0, 0]").unwrap().value.is_array());
        assert_eq!(Override::parse("boundary.0.kind=walls").unwrap().path[1], Segment::Index(0));
        for (bad, says) in [
            ("frames", "has no `=`"),
            ("=3", "is empty"),
            ("a..b=1", "empty key between dots"),
            ("0.kind=x", "starts with an index"),
            ("render.background=[1, 0", "`[1, 0` is not a TOML value (unclosed array"),
            ("x.y=.5", "write it as TOML does, e.g. 0.5"),
        ] {
            let e = Override::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn apply_sets_replaces_and_creates_keys() {
        let text = "[job]\nname = \"a\" # the name\n[simulation]\nn_grid = 64\n";
        let t = applied(text, &["job.name=b", "simulation.grid_resolution=32", "output.frames=5"]);
        let doc: toml::Table = toml::from_str(&t).unwrap();
        assert_eq!(doc["job"]["name"].as_str(), Some("b"));
        // The other spelling of the same key goes, or the spec would hold it twice.
        assert_eq!(doc["simulation"]["grid_resolution"].as_integer(), Some(32));
        assert!(doc["simulation"].get("n_grid").is_none(), "{t}");
        assert_eq!(doc["output"]["frames"].as_integer(), Some(5));
        // The later of two overrides of one key wins.
        let t = applied(text, &["output.frames=5", "output.frames=7"]);
        assert!(t.contains("frames = 7") && !t.contains("frames = 5"), "{t}");
        // Inline tables are edited in place.
        let t = applied(
            "[job]\nname = \"a\"\n[camera]\norbit = { radius = 2.0 }\n",
            &["camera.orbit.elevation_deg=10"],
        );
        let doc: toml::Table = toml::from_str(&t).unwrap();
        assert_eq!(doc["camera"]["orbit"]["elevation_deg"].as_integer(), Some(10));
        assert_eq!(doc["camera"]["orbit"]["radius"].as_float(), Some(2.0));
    }

    #[test]
    fn arrays_of_tables_are_indexed_and_appended_to() {
        let text = "[job]\nname = \"a\"\n[[boundary]]\nkind = \"walls\"\n";
        let t = applied(
            text,
            &["boundary.0.thickness=4", "boundary.1.kind=sphere", "boundary.1.radius=0.2"],
        );
        let doc: toml::Table = toml::from_str(&t).unwrap();
        let b = doc["boundary"].as_array().unwrap();
        assert_eq!(b.len(), 2, "{t}");
        assert_eq!(b[0]["thickness"].as_integer(), Some(4));
        assert_eq!(b[1]["kind"].as_str(), Some("sphere"));
        // A new array of tables, and a whole entry as a table.
        let t =
            applied("[job]\nname = \"a\"\n", &["boundary.0={ kind = \"walls\", thickness = 2 }"]);
        let doc: toml::Table = toml::from_str(&t).unwrap();
        assert_eq!(doc["boundary"][0]["thickness"].as_integer(), Some(2), "{t}");
        // Elements of value arrays.
        let t = applied(
            "[job]\nname = \"a\"\n[render]\nbackground = [0, 0, 0]\n",
            &["render.background.1=1"],
        );
        assert!(t.contains("background = [0, 1, 0]"), "{t}");
        let e = apply(text, &set(&["output.frames=3", "boundary.3.kind=walls"])).unwrap_err();
        assert_eq!(e.index, 1);
        assert!(e.message.contains("`boundary` has 1 entry, so there is no index 3"), "{e:?}");
        assert!(e.hint.unwrap().contains("`boundary.1` appends"));
        let e = apply(text, &set(&["boundary.kind=walls"])).unwrap_err();
        assert!(e.message.contains("is an array of tables, not a table"), "{e:?}");
        assert!(e.hint.unwrap().contains("boundary.0.kind"));
        let e = apply(text, &set(&["render.background.2=1"])).unwrap_err();
        assert!(e.message.contains("has no entries in the spec"), "{e:?}");
        assert!(e.hint.unwrap().contains("`render.background=[...]`"));
        let e = apply(text, &set(&["job.name.first=x"])).unwrap_err();
        assert!(e.message.contains("`job.name` is a string, not a table"), "{e:?}");
        let e = apply(text, &set(&["boundary.0=3"])).unwrap_err();
        assert!(e.hint.unwrap().contains("set its keys one by one"));
    }

    #[test]
    fn error_paths_match_the_override_they_are_about() {
        let o = Override::parse("simulation.n_grid=3").unwrap();
        let never = |_: &str| true;
        assert_eq!(match_len(&o, "simulation.grid_resolution", never), Some(2));
        assert_eq!(match_len(&o, "simulation.walls", never), None);
        let o = Override::parse("camera.orbit={ radus = 2 }").unwrap();
        assert_eq!(match_len(&o, "camera.orbit.radus", never), Some(2));
        let o = Override::parse("boundary.1.radius=0.2").unwrap();
        // A missing `kind` in the entry the override made, not in one the file has.
        assert_eq!(match_len(&o, "boundary[1]", |_| false), Some(2));
        assert_eq!(match_len(&o, "boundary[1]", |_| true), None);
        assert_eq!(match_len(&o, "boundary[0].kind", |_| false), None);
    }

    #[test]
    fn preview_halves_the_size_caps_frames_and_coarsens_the_grids() {
        let spec = crate::spec::parse(
            "[job]\nname = \"jelly\"\n[scene]\nbuiltin = \"ball\"\n[scene.fill]\nenabled = true\n\
             [camera]\nwidth = 1920\nheight = 1080\n[output]\nframes = 120\n[material]\nmodel = \"elastic\"\n\
             [simulation]\ngrid_resolution = 128\nwalls = 20\n",
            "j",
        )
        .unwrap();
        let args: Vec<String> = preview(&spec).iter().map(|o| o.arg().to_string()).collect();
        assert_eq!(
            args,
            [
                "job.name=\"jelly-preview\"",
                "output.frames=24",
                "camera.width=480",
                "camera.height=270",
                "simulation.grid_resolution=64",
                "simulation.walls=16",
                "scene.fill.grid_resolution=32",
            ]
        );
        // Small jobs stay as they are, but for the name; the default size is halved.
        let spec = crate::spec::parse(
            "[job]\nname = \"s\"\n[scene]\nbuiltin = \"ball\"\n[output]\nframes = 10\n[material]\nmodel = \"elastic\"\n\
             [simulation]\ngrid_resolution = 32\n",
            "j",
        )
        .unwrap();
        let args: Vec<String> = preview(&spec).iter().map(|o| o.arg().to_string()).collect();
        assert_eq!(args, ["job.name=\"s-preview\"", "camera.width=320", "camera.height=240"]);
        assert_eq!(halved(64, 32), 32);
        assert_eq!(halved(48, 32), 32);
        assert_eq!(halved(16, 32), 16);
        assert_eq!(preview_size(101, 75), (51, 38));
        // A camera file's own size is kept.
        let spec = crate::spec::parse(
            "[job]\nname = \"c\"\n[scene]\nbuiltin = \"ball\"\n[camera.cameras_json]\npath = \"c.json\"\n",
            "j",
        )
        .unwrap();
        let args: Vec<String> = preview(&spec).iter().map(|o| o.arg().to_string()).collect();
        assert_eq!(args, ["job.name=\"c-preview\"", "output.frames=24"]);
        let long = "x".repeat(100);
        let spec = crate::spec::parse(
            &format!("[job]\nname = \"{long}\"\n[scene]\nbuiltin = \"ball\"\n"),
            "j",
        )
        .unwrap();
        let name = preview(&spec)[0].value.as_str().unwrap().to_string();
        assert_eq!(name.len(), MAX_NAME_LEN);
        assert!(name.ends_with(PREVIEW_SUFFIX));
    }

    #[test]
    fn sweeps_split_values_and_make_a_grid_of_named_jobs() {
        let a = Sweep::parse("simulation.substep_dt=1e-4,5e-5").unwrap();
        let b = Sweep::parse("render.background=[1, 0, 0],[0, 0, 1], \"x,y\"").unwrap();
        assert_eq!(b.len(), 3);
        assert_eq!(b.values[2].1.as_str(), Some("x,y"));
        let jobs = sweep_jobs("jelly", &[a.clone(), b], 100).unwrap();
        assert_eq!(jobs.len(), 6);
        let names: Vec<&str> = jobs.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names[0], "jelly-substep_dt_1e-4-background_1_0_0");
        assert_eq!(names[5], "jelly-substep_dt_5e-5-background_x_y");
        assert_eq!(jobs[4].overrides[0].arg(), "simulation.substep_dt=5e-5");
        assert_eq!(jobs[4].overrides[1].arg(), "render.background=[0, 0, 1]");
        assert_eq!(jobs[4].overrides[2].arg(), format!("job.name=\"{}\"", names[4]));
        assert!(jobs[4].overrides[0].label().starts_with("--sweep "));
        // Names that would clash, or be too long, are numbered.
        let c = Sweep::parse("scene.path=\"a b.ply\",a_b.ply").unwrap();
        let jobs = sweep_jobs("j", &[c], 100).unwrap();
        let names: Vec<&str> = jobs.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["j-1", "j-2"]);
        let jobs = sweep_jobs("jelly", std::slice::from_ref(&a), 12).unwrap();
        assert_eq!(jobs[1].name, "jelly-2");
        let e = sweep_jobs("j", &[a.clone(), a], 100).unwrap_err();
        assert!(e.contains("swept twice"), "{e}");
        for bad in ["x", "a.b=1,,2", "a.b=[1,2", "a.b=1,1"] {
            assert!(Sweep::parse(bad).is_err(), "{bad}");
        }
        let many: Vec<Sweep> =
            (0..4).map(|k| Sweep::parse(&format!("a.k{k}=1,2,3,4,5,6")).unwrap()).collect();
        assert!(sweep_jobs("j", &many, 100).unwrap_err().contains("1296 jobs"));
    }
}
