//! The benchmark's report: `results.json`, `results.csv`, `per_view.csv`, `table.md` laid out like
//! the paper's Table 1 with the paper's own numbers beside ours, a per-view PSNR plot (SVG), and
//! the comparison of a run with a baseline `results.json`.
//!
//! Text in, text out: the command writes the files.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::{Map, Value, json};

use super::rows::Row;
use crate::train::metrics::ImageScore;

/// The operator scored on the undeformed object (`test_rest`), with the single row `ours`.
pub const REST: &str = "rest";

/// One row on one operator: the means over the test views and the per-view scores.
#[derive(Debug, Clone, PartialEq)]
pub struct RowResult {
    /// A [`Row::key`].
    pub row: String,
    pub psnr: f32,
    pub ssim: f32,
    pub views: Vec<ImageScore>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct OpResult {
    pub op: String,
    pub rows: Vec<RowResult>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ObjectResult {
    pub name: String,
    /// `rest` first, then the deformations in the dataset's order.
    pub ops: Vec<OpResult>,
    /// Gaussians of the scored scene.
    pub gaussians: usize,
    /// Where the scene came from: `trained`, `reused` or `given:<path>`.
    pub scene: String,
}

impl ObjectResult {
    pub fn op(&self, op: &str) -> Option<&OpResult> {
        self.ops.iter().find(|o| o.op == op)
    }

    pub fn cell(&self, op: &str, row: &str) -> Option<&RowResult> {
        self.op(op)?.rows.iter().find(|r| r.row == row)
    }

    /// The deformation operators (everything but `rest`), in order.
    pub fn deformations(&self) -> impl Iterator<Item = &OpResult> {
        self.ops.iter().filter(|o| o.op != REST)
    }
}

/// A whole run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Results {
    pub objects: Vec<ObjectResult>,
}

/// PSNR as JSON: a number, or null for an infinite one (a perfect match).
fn number(v: f32) -> Value {
    if v.is_finite() { json!((v as f64 * 1e4).round() / 1e4) } else { Value::Null }
}

/// `{"objects": {OBJECT: {OP: {ROW: {"psnr": …, "ssim": …}}}}, "run": run}`.
pub fn results_json(results: &Results, run: Value) -> String {
    let mut objects = Map::new();
    for object in &results.objects {
        let mut ops = Map::new();
        for op in &object.ops {
            let mut rows = Map::new();
            for r in &op.rows {
                rows.insert(r.row.clone(), json!({"psnr": number(r.psnr), "ssim": number(r.ssim)}));
            }
            ops.insert(op.op.clone(), Value::Object(rows));
        }
        objects.insert(object.name.clone(), Value::Object(ops));
    }
    let mut top = Map::new();
    top.insert("objects".into(), Value::Object(objects));
    top.insert("run".into(), run);
    let mut text = serde_json::to_string_pretty(&Value::Object(top)).unwrap_or_default();
    text.push('\n');
    text
}

fn csv_number(v: f32) -> String {
    if v.is_finite() { format!("{v:.4}") } else { "inf".into() }
}

/// `object,op,row,psnr,ssim`, one line per cell.
pub fn results_csv(results: &Results) -> String {
    let mut out = String::from("object,op,row,psnr,ssim\n");
    for object in &results.objects {
        for op in &object.ops {
            for r in &op.rows {
                let _ = writeln!(
                    out,
                    "{},{},{},{},{}",
                    object.name,
                    op.op,
                    r.row,
                    csv_number(r.psnr),
                    csv_number(r.ssim)
                );
            }
        }
    }
    out
}

/// `object,op,row,view,psnr,ssim`, one line per test view.
pub fn per_view_csv(results: &Results) -> String {
    let mut out = String::from("object,op,row,view,psnr,ssim\n");
    for object in &results.objects {
        for op in &object.ops {
            for r in &op.rows {
                for v in &r.views {
                    let _ = writeln!(
                        out,
                        "{},{},{},{},{},{}",
                        object.name,
                        op.op,
                        r.row,
                        v.name,
                        csv_number(v.psnr),
                        csv_number(v.ssim)
                    );
                }
            }
        }
    }
    out
}

/// The paper's Table 1 (PSNR, dB) on its own objects, which are not public.
pub const PAPER_OBJECTS: [&str; 3] = ["Wolf", "Stool", "Plant"];

/// Rows of the paper's Table 1: name, and bend/twist PSNR for wolf, stool, plant.
pub const PAPER_ROWS: [(&str, [f32; 6]); 7] = [
    ("NeRF-Editing [51]", [26.74, 24.37, 25.00, 21.10, 19.85, 19.08]),
    ("Deforming-NeRF [47]", [21.65, 21.72, 22.32, 21.16, 17.90, 18.63]),
    ("PAC-NeRF [18]", [26.91, 25.27, 21.83, 21.26, 18.50, 17.78]),
    ("Fixed Covariance", [26.77, 26.02, 29.94, 25.31, 23.95, 23.09]),
    ("Rigid Covariance", [26.84, 26.16, 30.28, 25.70, 24.09, 23.53]),
    ("Fixed Harmonics", [26.83, 26.02, 30.87, 25.75, 25.09, 23.69]),
    ("Ours", [26.96, 26.46, 31.15, 26.15, 25.81, 23.87]),
];

fn title(op: &str) -> String {
    let mut c = op.chars();
    match c.next() {
        Some(first) => first.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}

fn cell_text(v: Option<f32>, digits: usize, bold: bool) -> String {
    match v {
        Some(v) if v.is_finite() => {
            if bold {
                format!("**{v:.digits$}**")
            } else {
                format!("{v:.digits$}")
            }
        }
        Some(_) => "∞".into(),
        None => "–".into(),
    }
}

/// The table of one metric: our objects' operators as columns, then (for PSNR) the paper's.
fn metric_table(results: &Results, psnr: bool) -> String {
    let metric = |r: &RowResult| if psnr { r.psnr } else { r.ssim };
    let digits = if psnr { 2 } else { 4 };
    let columns: Vec<(&ObjectResult, &str)> = results
        .objects
        .iter()
        .flat_map(|o| o.deformations().map(move |op| (o, op.op.as_str())))
        .collect();
    let mut out = String::new();
    let mut header = String::from("| Method |");
    let mut rule = String::from("|---|");
    for (o, op) in &columns {
        let _ = write!(header, " {} · {} |", o.name, title(op));
        rule.push_str("---:|");
    }
    if psnr {
        for name in PAPER_OBJECTS {
            for op in ["Bend", "Twist"] {
                let _ = write!(header, " {name} · {op} (paper) |");
                rule.push_str("---:|");
            }
        }
    }
    let _ = writeln!(out, "{header}\n{rule}");
    let paper_cells = |name: &str| PAPER_ROWS.iter().find(|(n, _)| *n == name).map(|(_, v)| *v);

    if psnr {
        for (name, values) in &PAPER_ROWS[..3] {
            let mut line = format!("| {name} (paper) |");
            line.push_str(&" – |".repeat(columns.len()));
            for v in values {
                let _ = write!(line, " {v:.2} |");
            }
            let _ = writeln!(out, "{line}");
        }
    }
    // The best measured row of each column is bold.
    let best: Vec<Option<f32>> = columns
        .iter()
        .map(|(o, op)| {
            Row::ALL
                .iter()
                .filter_map(|row| o.cell(op, row.key()).map(metric))
                .filter(|v| !v.is_nan())
                .fold(None, |m: Option<f32>, v| Some(m.map_or(v, |m| m.max(v))))
        })
        .collect();
    for row in Row::ALL {
        let mut line = format!("| {} |", row.label());
        for ((o, op), best) in columns.iter().zip(&best) {
            let v = o.cell(op, row.key()).map(metric);
            let bold = v.is_some() && v == *best;
            let _ = write!(line, " {} |", cell_text(v, digits, bold));
        }
        if psnr {
            match paper_cells(row.label()) {
                Some(values) => values.iter().for_each(|v| {
                    let _ = write!(line, " {v:.2} |");
                }),
                None => line.push_str(&" – |".repeat(6)),
            }
        }
        let _ = writeln!(out, "{line}");
    }
    let mut line = String::from("| Undeformed (`test_rest`, the reconstruction ceiling) |");
    for (o, _) in &columns {
        let v = o.cell(REST, Row::Ours.key()).map(metric);
        let _ = write!(line, " {} |", cell_text(v, digits, false));
    }
    if psnr {
        line.push_str(&" – |".repeat(6));
    }
    let _ = writeln!(out, "{line}");
    out
}

/// `table.md`: PSNR laid out like the paper's Table 1 (objects × operators as columns, methods as
/// rows) with the paper's own numbers beside ours, then SSIM, then `notes` (how the run was made).
pub fn table_md(results: &Results, notes: &str) -> String {
    let mut out = String::from("# Lattice deformation benchmark (PhysGaussian, Table 1)\n\n");
    out.push_str("## PSNR (dB, higher is better)\n\n");
    out.push_str(&metric_table(results, true));
    out.push_str(
        "\nColumns marked *(paper)* and rows marked *(paper)* are quoted from the paper's Table 1: \
         they were measured on the paper's own objects (wolf, stool, plant), which are not \
         public, not on the objects of this run, and are not measured here. Our columns are the \
         mean PSNR over each operator's test views, images composited on black. Bold: the best \
         row measured here in each column.\n\n",
    );
    out.push_str("## SSIM (higher is better)\n\n");
    out.push_str(&metric_table(results, false));
    out.push_str("\n## Scenes\n\n| Object | Gaussians | Scene |\n|---|---:|---|\n");
    for o in &results.objects {
        let _ = writeln!(out, "| {} | {} | {} |", o.name, o.gaussians, o.scene);
    }
    if !notes.is_empty() {
        let _ = write!(out, "\n## Run\n\n{notes}\n");
    }
    out
}

/// Colours of the rows in the plot (rest first).
const PLOT_COLOURS: [&str; 6] = ["#000000", "#d62728", "#ff7f0e", "#2ca02c", "#1f77b4", "#9467bd"];

/// An SVG plot of PSNR per test view, one polyline per row, for one object and operator.
pub fn per_view_plot(object: &str, op: &OpResult, rest: Option<&RowResult>) -> String {
    let (w, h, left, right, top, bottom) = (720.0f64, 360.0f64, 56.0, 190.0, 30.0, 40.0);
    let mut series: Vec<(&str, &[ImageScore])> = Vec::new();
    if let Some(r) = rest {
        series.push(("test_rest (ceiling)", &r.views));
    }
    for r in &op.rows {
        let label = match Row::from_key(&r.row) {
            Some(row) => row.label(),
            None => r.row.as_str(),
        };
        series.push((label, &r.views));
    }
    let finite =
        series.iter().flat_map(|(_, v)| v.iter().map(|s| s.psnr as f64)).filter(|p| p.is_finite());
    let (lo, hi) =
        finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p), b.max(p)));
    let (lo, hi) =
        if lo.is_finite() { ((lo - 0.5).floor(), (hi + 0.5).ceil()) } else { (0.0, 1.0) };
    let n = series.iter().map(|(_, v)| v.len()).max().unwrap_or(0).max(2);
    let x = |i: usize| left + (w - left - right) * i as f64 / (n - 1) as f64;
    let y = |p: f64| top + (h - top - bottom) * (1.0 - (p.clamp(lo, hi) - lo) / (hi - lo));
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" \
         fill=\"white\"/>\n<text x=\"{left}\" y=\"18\">{object} · {}: PSNR per test view (dB)</text>\n",
        op.op
    );
    let _ = writeln!(
        svg,
        "<rect x=\"{left}\" y=\"{top}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#888\"/>",
        w - left - right,
        h - top - bottom
    );
    let steps = ((hi - lo) as usize).clamp(1, 10);
    for k in 0..=steps {
        let p = lo + (hi - lo) * k as f64 / steps as f64;
        let _ = writeln!(
            svg,
            "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{p:.1}</text>",
            left - 6.0,
            y(p) + 4.0
        );
    }
    let _ = writeln!(
        svg,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">test view (order of transforms_test_{}.json)</text>",
        (left + w - right) / 2.0,
        h - 12.0,
        op.op
    );
    for (k, (label, views)) in series.iter().enumerate() {
        let colour = PLOT_COLOURS[k % PLOT_COLOURS.len()];
        let points: Vec<String> = views
            .iter()
            .enumerate()
            .filter(|(_, s)| s.psnr.is_finite())
            .map(|(i, s)| format!("{:.1},{:.1}", x(i), y(s.psnr as f64)))
            .collect();
        let _ = writeln!(
            svg,
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.2\" points=\"{}\"/>",
            points.join(" ")
        );
        let ly = top + 16.0 * k as f64 + 8.0;
        let _ = writeln!(
            svg,
            "<line x1=\"{0}\" y1=\"{ly}\" x2=\"{1}\" y2=\"{ly}\" stroke=\"{colour}\" stroke-width=\"2\"/>\
             <text x=\"{2}\" y=\"{3}\">{label}</text>",
            w - right + 10.0,
            w - right + 30.0,
            w - right + 36.0,
            ly + 4.0
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// One operator's scores as a cell file: the rows with their per-view scores, under `key` (the
/// hash of everything they depend on), so a run killed later keeps them.
pub fn op_result_json(op: &OpResult, key: &str) -> String {
    let rows: Vec<Value> = op
        .rows
        .iter()
        .map(|r| {
            let views: Vec<Value> = r
                .views
                .iter()
                .map(|v| json!({"name": v.name, "psnr": number(v.psnr), "ssim": number(v.ssim)}))
                .collect();
            json!({"row": r.row, "psnr": number(r.psnr), "ssim": number(r.ssim), "views": views})
        })
        .collect();
    json!({"key": key, "op": op.op, "rows": rows}).to_string()
}

/// The operator of a cell file written by [`op_result_json`] under the same `key`; `None` when
/// the key differs or the file is not one.
pub fn parse_op_result(text: &str, key: &str) -> Option<OpResult> {
    let v: Value = serde_json::from_str(text).ok()?;
    if v.get("key")?.as_str()? != key {
        return None;
    }
    // Written as null: an infinite PSNR.
    let value = |v: &Value, k: &str| -> Option<f32> {
        match v.get(k)? {
            Value::Null => Some(f32::INFINITY),
            n => n.as_f64().map(|x| x as f32),
        }
    };
    let rows = v
        .get("rows")?
        .as_array()?
        .iter()
        .map(|r| {
            let views = r
                .get("views")?
                .as_array()?
                .iter()
                .map(|s| {
                    Some(ImageScore {
                        name: s.get("name")?.as_str()?.to_string(),
                        psnr: value(s, "psnr")?,
                        ssim: value(s, "ssim")?,
                    })
                })
                .collect::<Option<Vec<_>>>()?;
            Some(RowResult {
                row: r.get("row")?.as_str()?.to_string(),
                psnr: value(r, "psnr")?,
                ssim: value(r, "ssim")?,
                views,
            })
        })
        .collect::<Option<Vec<_>>>()?;
    Some(OpResult { op: v.get("op")?.as_str()?.to_string(), rows })
}

/// A cell of `results.json`: (object, op, row).
pub type CellKey = (String, String, String);

/// PSNR and SSIM per cell; `None` for an infinite PSNR (`null` in the file) or a missing SSIM.
pub type Cells = BTreeMap<CellKey, (Option<f64>, Option<f64>)>;

/// What is wrong with a `results.json` text, naming the key.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ResultsError {
    #[error("it is not valid JSON: {0}")]
    Json(String),
    #[error("it has no `objects` map (is it a results.json of `bench lattice`?)")]
    NoObjects,
    #[error("`{key}` is not {expected}")]
    Shape { key: String, expected: &'static str },
}

/// The PSNR and SSIM of every cell of a `results.json` text.
pub fn parse_results(text: &str) -> Result<Cells, ResultsError> {
    let root: Value = serde_json::from_str(text).map_err(|e| ResultsError::Json(e.to_string()))?;
    let objects = root.get("objects").and_then(Value::as_object).ok_or(ResultsError::NoObjects)?;
    let shape = |key: String, expected| ResultsError::Shape { key, expected };
    let mut cells = BTreeMap::new();
    for (object, ops) in objects {
        let key = format!("objects.{object}");
        let ops = ops.as_object().ok_or_else(|| shape(key, "a map of operators"))?;
        for (op, rows) in ops {
            let key = format!("objects.{object}.{op}");
            let rows = rows.as_object().ok_or_else(|| shape(key, "a map of rows"))?;
            for (row, cell) in rows {
                let key = format!("objects.{object}.{op}.{row}");
                // `null` is an infinite PSNR (a perfect match); anything else but a number is a
                // mistake, never a cell that can pass every comparison.
                let psnr = match cell.get("psnr") {
                    Some(Value::Null) => None,
                    Some(Value::Number(n)) => n.as_f64(),
                    _ => return Err(shape(format!("{key}.psnr"), "a number or null")),
                };
                let ssim = match cell.get("ssim") {
                    None | Some(Value::Null) => None,
                    Some(Value::Number(n)) => n.as_f64(),
                    Some(_) => return Err(shape(format!("{key}.ssim"), "a number or null")),
                };
                cells.insert((object.clone(), op.clone(), row.clone()), (psnr, ssim));
            }
        }
    }
    Ok(cells)
}

/// What changed between a baseline and this run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Comparison {
    /// Cells whose PSNR dropped by more than the tolerance: key, baseline, now.
    pub regressions: Vec<(CellKey, f64, f64)>,
    /// Cells in this run that the baseline lacks.
    pub new: Vec<CellKey>,
    /// Cells of the baseline that this run lacks.
    pub missing: Vec<CellKey>,
    /// Cells compared.
    pub compared: usize,
}

/// Compares PSNR cell by cell: a drop of more than `tolerance_db` is a regression. An infinite
/// PSNR (`null`) counts as higher than any number.
pub fn compare(baseline: &Cells, now: &Cells, tolerance_db: f64) -> Comparison {
    let mut c = Comparison::default();
    for (key, (psnr_now, _)) in now {
        match baseline.get(key) {
            None => c.new.push(key.clone()),
            Some((psnr_then, _)) => {
                c.compared += 1;
                let then = psnr_then.unwrap_or(f64::INFINITY);
                let now = psnr_now.unwrap_or(f64::INFINITY);
                // An infinite baseline can only be kept, not approached within a tolerance.
                let dropped =
                    if then.is_infinite() { now.is_finite() } else { now < then - tolerance_db };
                if dropped {
                    c.regressions.push((key.clone(), then, now));
                }
            }
        }
    }
    c.missing = baseline.keys().filter(|k| !now.contains_key(*k)).cloned().collect();
    c
}

/// Cells of a run as [`parse_results`] gives them.
pub fn cells(results: &Results) -> Cells {
    let value = |v: f32| v.is_finite().then_some(v as f64);
    let mut out = BTreeMap::new();
    for o in &results.objects {
        for op in &o.ops {
            for r in &op.rows {
                out.insert(
                    (o.name.clone(), op.op.clone(), r.row.clone()),
                    (value(r.psnr), value(r.ssim)),
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::metrics::psnr;

    fn row(key: &str, psnr: f32, ssim: f32) -> RowResult {
        let views = vec![
            ImageScore { name: "r_0".into(), psnr: psnr - 1.0, ssim },
            ImageScore { name: "r_1".into(), psnr: psnr + 1.0, ssim },
        ];
        RowResult { row: key.into(), psnr, ssim, views }
    }

    fn results() -> Results {
        let deformed = |op: &str, base: f32| OpResult {
            op: op.into(),
            rows: Row::ALL
                .iter()
                .enumerate()
                .map(|(i, r)| row(r.key(), base + i as f32 * 0.1, 0.9))
                .collect(),
        };
        Results {
            objects: vec![ObjectResult {
                name: "suzanne".into(),
                ops: vec![
                    OpResult { op: REST.into(), rows: vec![row("ours", 40.0, 0.99)] },
                    deformed("bend", 30.0),
                    deformed("twist", 28.0),
                ],
                gaussians: 1234,
                scene: "trained".into(),
            }],
        }
    }

    #[test]
    fn results_json_has_the_issue_shape_and_reads_back() {
        let text = results_json(&results(), json!({"iterations": 10}));
        let v: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["objects"]["suzanne"]["rest"]["ours"]["psnr"], json!(40.0));
        assert_eq!(v["objects"]["suzanne"]["bend"]["ours"]["psnr"].as_f64().unwrap(), 30.3);
        assert_eq!(v["objects"]["suzanne"]["twist"]["fixed_covariance"]["ssim"], json!(0.9));
        assert_eq!(v["objects"]["suzanne"]["rest"].as_object().unwrap().len(), 1);
        let cells = parse_results(&text).unwrap();
        assert_eq!(cells.len(), 11);
        assert_eq!(
            cells,
            super::cells(&results())
                .into_iter()
                .map(|(k, (p, s))| {
                    (k, (p.map(|p| (p * 1e4).round() / 1e4), s.map(|s| (s * 1e4).round() / 1e4)))
                })
                .collect()
        );
        assert_eq!(parse_results("{}").unwrap_err(), ResultsError::NoObjects);
        let bad = |cell: &str| {
            parse_results(&format!(r#"{{"objects": {{"a": {{"bend": {{"ours": {cell}}}}}}}}}"#))
                .unwrap_err()
                .to_string()
        };
        assert_eq!(bad(r#"{"ssim": 0.9}"#), "`objects.a.bend.ours.psnr` is not a number or null");
        assert_eq!(bad(r#"{"psnr": "40"}"#), "`objects.a.bend.ours.psnr` is not a number or null");
        assert_eq!(
            bad(r#"{"psnr": 40, "ssim": "x"}"#),
            "`objects.a.bend.ours.ssim` is not a number or null"
        );
        assert!(parse_results("[").unwrap_err().to_string().starts_with("it is not valid JSON"));
    }

    #[test]
    fn table_has_our_columns_the_papers_beside_them_and_labels_them() {
        let t = table_md(&results(), "made by a test");
        let header = t.lines().find(|l| l.starts_with("| Method |")).unwrap();
        assert!(
            header.contains("suzanne · Bend") && header.contains("suzanne · Twist"),
            "{header}"
        );
        assert!(header.contains("Wolf · Bend (paper)") && header.contains("Plant · Twist (paper)"));
        let ours = t.lines().find(|l| l.starts_with("| Ours |")).unwrap();
        // Ours is the fourth row: 30.3 on bend, bold unless the incremental row is higher.
        assert!(
            ours.contains("30.30") && ours.contains("26.96") && ours.contains("23.87"),
            "{ours}"
        );
        assert!(t.contains("| **30.40** |"), "{t}");
        let nerf = t.lines().find(|l| l.starts_with("| NeRF-Editing")).unwrap();
        assert!(nerf.contains("(paper)") && nerf.contains("26.74"), "{nerf}");
        let rest = t.lines().find(|l| l.starts_with("| Undeformed")).unwrap();
        assert!(rest.contains("40.00"), "{rest}");
        assert!(t.contains("quoted from the paper") && t.contains("made by a test"));
    }

    #[test]
    fn a_cell_file_reads_back_under_its_key_only() {
        let mut op = results().objects[0].ops[1].clone();
        op.rows[0].views[0].psnr = f32::INFINITY;
        let text = op_result_json(&op, "k1");
        let back = parse_op_result(&text, "k1").unwrap();
        assert_eq!(back.op, "bend");
        assert_eq!(back.rows.len(), op.rows.len());
        assert_eq!(back.rows[0].views[0].psnr, f32::INFINITY);
        assert!((back.rows[3].psnr - op.rows[3].psnr).abs() < 1e-4);
        assert_eq!(parse_op_result(&text, "k2"), None);
        assert_eq!(parse_op_result("{", "k1"), None);
    }

    #[test]
    fn csv_lists_every_cell_and_view() {
        let csv = results_csv(&results());
        assert_eq!(csv.lines().count(), 1 + 11);
        assert!(csv.contains("suzanne,bend,ours,30.3000,0.9000"), "{csv}");
        let views = per_view_csv(&results());
        assert_eq!(views.lines().count(), 1 + 22);
        assert!(views.contains("suzanne,rest,ours,r_1,41.0000,0.9900"), "{views}");
        let plot = per_view_plot("suzanne", results().objects[0].op("bend").unwrap(), None);
        assert_eq!(plot.matches("<polyline").count(), 5);
    }

    #[test]
    fn the_regression_check_fails_on_a_planted_drop_and_passes_on_noise() {
        let base = cells(&results());
        let mut now = base.clone();
        // Noise below the tolerance everywhere, one planted 1 dB drop.
        for (i, (_, (p, _))) in now.iter_mut().enumerate() {
            *p = p.map(|p| p + if i % 2 == 0 { 0.2 } else { -0.2 });
        }
        let c = compare(&base, &now, 0.3);
        assert!(c.regressions.is_empty() && c.new.is_empty() && c.missing.is_empty(), "{c:?}");
        assert_eq!(c.compared, 11);
        let key = ("suzanne".to_string(), "twist".to_string(), "ours".to_string());
        now.get_mut(&key).unwrap().0 = Some(base[&key].0.unwrap() - 1.0);
        let c = compare(&base, &now, 0.3);
        assert_eq!(c.regressions.len(), 1, "{c:?}");
        assert_eq!(c.regressions[0].0, key);
        // New and missing cells are reported, not regressions.
        let extra = ("knot".to_string(), "bend".to_string(), "ours".to_string());
        now.insert(extra.clone(), (Some(20.0), None));
        now.remove(&("suzanne".to_string(), "rest".to_string(), "ours".to_string()));
        let c = compare(&base, &now, 0.3);
        assert_eq!(c.new, vec![extra]);
        assert_eq!(c.missing.len(), 1);
        assert_eq!(c.regressions.len(), 1);
    }

    #[test]
    fn psnr_of_identical_images_and_at_a_known_noise_level() {
        let a: Vec<f32> = (0..300).map(|i| (i % 7) as f32 / 7.0).collect();
        assert_eq!(psnr(&a, &a), f32::INFINITY);
        // ±0.1 noise: MSE 0.01, PSNR 10 log10(1 / 0.01) = 20 dB.
        let b: Vec<f32> =
            a.iter().enumerate().map(|(i, v)| v + if i % 2 == 0 { 0.1 } else { -0.1 }).collect();
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-3, "{}", psnr(&a, &b));
        // An infinite PSNR is written as null and reads back as the best possible value.
        let mut r = results();
        r.objects[0].ops[0].rows[0].psnr = f32::INFINITY;
        let text = results_json(&r, Value::Null);
        assert!(text.contains("\"psnr\": null"), "{text}");
        let cells = parse_results(&text).unwrap();
        let c = compare(&cells, &cells, 0.3);
        assert!(c.regressions.is_empty());
    }
}
