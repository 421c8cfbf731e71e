//! A hardware GPU's rounding on a software adapter, for tests: lavapipe's `log` and `sqrt` are
//! about as exact as the CPU's and its divisions are exact, so kernels whose results hang on
//! the last bits pass there and may fail on a GPU. Tests run kernels rewritten with the error
//! Vulkan allows instead.
//!
//! lavapipe (Mesa 22.3) also rounds `fma(a, b, c)` twice, as a multiplication and an addition,
//! which Vulkan allows, and fuses no `a * b + c`: for a = 1 + 2⁻¹², `fma(a, a, −round(a²))` is 0
//! there, where one rounding gives 2⁻²⁴. A GPU that fuses (NVIDIA's does) rounds those once, so
//! the rewrite fuses them in f64, exact where the device itself fuses nothing. Its compiler
//! also folds (a + b) − a to b, so code that recovers a sum's rounding error in f32 (Knuth's
//! exact sum) gets 0 there; the kernels recover none that way.

use std::cmp::Reverse;
use std::ops::Range;

use naga::{BinaryOperator, Expression, Handle, MathFunction, Scalar, TypeInner};

/// A kernel's source rewritten by [`with_hardware_rounding`], and how many of each operation it
/// changed.
pub(crate) struct Rounded {
    pub source: String,
    /// Calls of exp, exp2, log, log2, pow, sqrt, inverseSqrt, length and distance.
    pub calls: usize,
    /// Floating-point divisions.
    pub divisions: usize,
    /// Floating-point `a * b ± c`, now fused (the source's own `fma`s are fused too, uncounted).
    pub contractions: usize,
}

/// `source` (a whole WGSL module) with the error Vulkan allows a hardware GPU:
/// - exp and exp2 3 + 2|x| ulp; log and log2 3 ulp, or 2⁻²¹ absolute within [0.5, 2]; pow as
///   exp2(y log2 x); sqrt as 1 / inversesqrt, which is 2 ulp, and length and distance as the
///   sqrt of a dot product. Each call is off by 3 ulp up (a log by 3 ulp and 2⁻²¹).
/// - A floating-point division 2.5 ulp: each is off by 2 ulp up, after its own rounding.
/// - Any `a * b + c` may be fused into one rounding (SPIR-V contracts unless told not to, and
///   NVIDIA's compiler does): every one whose operands have one type is, and so is every `fma`
///   of the source, by [`FUSED`]'s functions (`fused_f32`, `fused_vec3`, …).
///
/// The same way every time: a bias, which drifts further than errors of either sign.
///
/// # Panics
/// When `source` is not a valid module.
pub(crate) fn with_hardware_rounding(source: &str) -> Rounded {
    const PRELUDE: &str = "const ROUNDED_UP: f32 = 1.0000003576;\n\
                           const DIVIDED_UP: f32 = 1.0000002384;\n\
                           const LOG_ABSOLUTE: f32 = 4.7683716e-7;\n";
    let (fused, divisions, contractions) = with_divisions_and_contractions(source);
    let (text, calls) = with_rounded_calls(&fused);
    let fused_functions: String = ["f32", "vec2<f32>", "vec3<f32>", "vec4<f32>"]
        .iter()
        .map(|ty| {
            let wide = ty.replace("f32", "f64");
            FUSED.replace("NAME", &fused_name(ty)).replace("DTYPE", &wide).replace("TYPE", ty)
        })
        .collect();
    let source = format!("enable wgpu_f64;\n{fused_functions}{PRELUDE}{text}");
    Rounded { source, calls, divisions, contractions }
}

/// a·b + c rounded once, as a fused multiply-add, where a device's own `fma` rounds twice
/// (lavapipe's): in f64, where a·b is exact and the sum rounds at 2⁻⁵³, then to f32, which is
/// a·b + c correctly rounded but where the f64 sum lands on a midpoint of f32s. Not by Dekker's
/// product and Knuth's sum in f32: lavapipe's compiler folds (p + c) − p to c, so the sum's
/// error came out 0 and 3041 of 20 001 random a·b + c were rounded twice anyway. The device
/// must have f64 in shaders (`wgpu::Features::SHADER_F64`; lavapipe and NVIDIA's have).
const FUSED: &str = "fn NAME(a: TYPE, b: TYPE, c: TYPE) -> TYPE {
    return TYPE(DTYPE(a) * DTYPE(b) + DTYPE(c));
}
";

/// The name of the fused multiply-add of `ty` (as WGSL writes the type) in the rewritten source.
fn fused_name(ty: &str) -> String {
    format!("fused_{}", ty.trim_end_matches("<f32>"))
}

/// One rewrite: the source in `range` becomes `parts`.
struct Edit {
    range: Range<usize>,
    parts: Vec<Part>,
}

enum Part {
    Text(String),
    /// The source in this range, with the edits inside it.
    Source(Range<usize>),
}

fn text(s: &str) -> Part {
    Part::Text(s.to_owned())
}

/// `source` with its divisions and contractable multiply-adds rewritten, and how many of each.
/// naga finds them and their types; their operands are taken from the source's text, since
/// naga's spans of an operand can be where a `let` defined it, or missing for a `var`'s value.
fn with_divisions_and_contractions(source: &str) -> (String, usize, usize) {
    let module = naga::front::wgsl::parse_str(source)
        .unwrap_or_else(|e| panic!("not a WGSL module: {}", e.emit_to_string(source)));
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("not a valid module: {}", e.emit_to_string(source)));
    let functions = module.functions.iter().map(|(h, f)| (f, &info[h])).chain(
        module
            .entry_points
            .iter()
            .enumerate()
            .map(|(i, ep)| (&ep.function, info.get_entry_point(i))),
    );
    let (mut edits, mut divisions, mut contractions) = (Vec::new(), 0, 0);
    for (function, function_info) in functions {
        let exprs = &function.expressions;
        let ty = |h: Handle<Expression>| function_info[h].ty.inner_with(&module.types);
        // `h`, written in `range`, as an argument of a builtin of type `result`: a scalar
        // where a vector is wanted (in the source, or splatted by naga) is made that vector.
        let operand = |h: Handle<Expression>, range: Range<usize>, result: &TypeInner| {
            let scalar = match exprs[h] {
                Expression::Splat { .. } => true,
                _ if ty(h) == result => false,
                _ if *ty(h) == TypeInner::Scalar(Scalar::F32) => true,
                _ => return None,
            };
            Some(match (scalar, result) {
                (false, _) => vec![text("("), Part::Source(range), text(")")],
                (true, TypeInner::Vector { size, .. }) => {
                    vec![text(&format!("vec{}<f32>(", *size as u8)), Part::Source(range), text(")")]
                }
                (true, _) => return None,
            })
        };
        // The factors of `h`, written in `range`, when it is a product `fma` can take.
        let factors = |h: Handle<Expression>, range: Range<usize>, result: &TypeInner| {
            let Expression::Binary { op: BinaryOperator::Multiply, left, right } = exprs[h] else {
                return None;
            };
            if ty(h) != result {
                return None;
            }
            let (a, op, b) = split_binary(source, unbracketed(source, range), &["*", "/", "%"])?;
            if op != "*" {
                return None; // a `let` of a product, written as its name here
            }
            Some((operand(left, a, result)?, operand(right, b, result)?))
        };
        for (h, expression) in exprs.iter() {
            if let Expression::Math { fun: MathFunction::Fma, .. } = *expression {
                // The source's own fma: fused here as the contractions are.
                let Some(whole) = exprs.get_span(h).to_range() else { continue };
                if source[whole.clone()].starts_with("fma") {
                    let name = fused_name(&type_name(ty(h)));
                    edits.push(Edit {
                        range: whole.start..whole.start + 3,
                        parts: vec![text(&name)],
                    });
                }
                continue;
            }
            let Expression::Binary { op, left, right } = *expression else { continue };
            let result = ty(h);
            if !is_f32(result) {
                continue;
            }
            let Some(whole) = exprs.get_span(h).to_range() else { continue };
            let edit = match op {
                BinaryOperator::Divide => {
                    let Some((l, "/", r)) = split_binary(source, whole.clone(), &["/", "*", "%"])
                    else {
                        continue;
                    };
                    divisions += 1;
                    let parts = vec![
                        text("(("),
                        Part::Source(l),
                        text(") / ("),
                        Part::Source(r),
                        text(") * DIVIDED_UP)"),
                    ];
                    Edit { range: whole, parts }
                }
                BinaryOperator::Add | BinaryOperator::Subtract => {
                    let ops = ["+", "-", "+=", "-="];
                    let Some((l, written, r)) = split_binary(source, whole.clone(), &ops) else {
                        continue;
                    };
                    let minus = written.starts_with('-');
                    if minus != (op == BinaryOperator::Subtract) {
                        continue;
                    }
                    // `x ±= y` is a binary expression whose span is the statement's; x is its left.
                    let compound = written.ends_with('=');
                    // a*b ± c, or c ± a*b.
                    let (product, addend, product_first) = match factors(left, l.clone(), result) {
                        Some(f) if !compound => (f, operand(right, r.clone(), result), true),
                        _ => match factors(right, r.clone(), result) {
                            Some(f) => (f, operand(left, l.clone(), result), false),
                            None => continue,
                        },
                    };
                    let Some(mut c) = addend else { continue };
                    let (mut a, b) = product;
                    if minus && product_first {
                        c.insert(0, text("-"));
                    } else if minus {
                        a.insert(0, text("-"));
                    }
                    contractions += 1;
                    let mut parts = Vec::new();
                    if compound {
                        parts.extend([Part::Source(l), text(" = ")]);
                    }
                    parts.push(text(&format!("{}(", fused_name(&type_name(result)))));
                    parts.extend(a);
                    parts.push(text(", "));
                    parts.extend(b);
                    parts.push(text(", "));
                    parts.extend(c);
                    parts.push(text(")"));
                    Edit { range: whole, parts }
                }
                _ => continue,
            };
            edits.push(edit);
        }
    }
    edits.sort_by_key(|e| (e.range.start, Reverse(e.range.end)));
    let mut out = String::new();
    render(source, &edits, 0..source.len(), &mut out);
    (out, divisions, contractions)
}

/// The tokens of WGSL source in `range`: names, numbers (with their exponents), and operators,
/// each as its range.
fn tokens(source: &str, range: Range<usize>) -> Vec<Range<usize>> {
    const PAIRS: [&str; 12] =
        ["+=", "-=", "*=", "/=", "->", "==", "!=", "<=", ">=", "&&", "||", "<<"];
    let bytes = source.as_bytes();
    let word = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    let mut out = Vec::new();
    let mut i = range.start;
    while i < range.end {
        let start = i;
        let b = bytes[i];
        if b.is_ascii_whitespace() {
            i += 1;
            continue;
        } else if b.is_ascii_digit()
            || (b == b'.' && bytes.get(i + 1).is_some_and(u8::is_ascii_digit))
        {
            while i < range.end && (word(bytes[i]) || bytes[i] == b'.') {
                let exponent =
                    matches!(bytes[i], b'e' | b'E') && !source[start..i].starts_with("0x");
                i += 1;
                if exponent && i < range.end && matches!(bytes[i], b'+' | b'-') {
                    i += 1;
                }
            }
        } else if word(b) {
            while i < range.end && word(bytes[i]) {
                i += 1;
            }
        } else if i + 1 < range.end && PAIRS.contains(&&source[i..i + 2]) {
            i += 2;
        } else {
            i += source[i..].chars().next().map_or(1, char::len_utf8);
        }
        out.push(start..i);
    }
    out
}

/// A binary expression written in `range`, split at its operator: the last of `ops` outside
/// brackets that follows an operand (so not a unary minus). Operators of the same precedence
/// associate to the left, and those of a lower one cannot stand outside brackets in it.
fn split_binary<'s>(
    source: &'s str,
    range: Range<usize>,
    ops: &[&str],
) -> Option<(Range<usize>, &'s str, Range<usize>)> {
    let tokens = tokens(source, range.clone());
    let mut depth = 0i32;
    let mut found = None;
    for (i, t) in tokens.iter().enumerate() {
        let s = &source[t.clone()];
        match s {
            "(" | "[" => depth += 1,
            ")" | "]" => depth -= 1,
            _ if depth == 0 && ops.contains(&s) && i > 0 => {
                let before = &source[tokens[i - 1].clone()];
                let ends_operand = before == ")"
                    || before == "]"
                    || before
                        .bytes()
                        .last()
                        .is_some_and(|b| b.is_ascii_alphanumeric() || b == b'_');
                if ends_operand {
                    found = Some(i);
                }
            }
            _ => {}
        }
    }
    let i = found?;
    let (left, right) = (tokens[0].start..tokens[i - 1].end, tokens.get(i + 1)?.start..range.end);
    Some((left, &source[tokens[i].clone()], trimmed(source, right)))
}

/// `range` without the whitespace at its ends.
fn trimmed(source: &str, range: Range<usize>) -> Range<usize> {
    let text = &source[range.clone()];
    let start = range.start + (text.len() - text.trim_start().len());
    start..start + text.trim().len()
}

/// `range` without the brackets that enclose all of it, as in `(a * b)`.
fn unbracketed(source: &str, range: Range<usize>) -> Range<usize> {
    let mut range = trimmed(source, range);
    loop {
        let tokens = tokens(source, range.clone());
        let (Some(first), Some(last)) = (tokens.first(), tokens.last()) else { return range };
        if &source[first.clone()] != "(" || &source[last.clone()] != ")" {
            return range;
        }
        // The first bracket must close at the last token, not before: `(a) * (b)`.
        let mut depth = 0;
        for (i, t) in tokens.iter().enumerate() {
            match &source[t.clone()] {
                "(" | "[" => depth += 1,
                ")" | "]" => depth -= 1,
                _ => {}
            }
            if depth == 0 && i + 1 < tokens.len() {
                return range;
            }
        }
        range = trimmed(source, first.end..last.start);
    }
}

/// `ty` as WGSL writes it, for a float scalar or vector.
fn type_name(ty: &TypeInner) -> String {
    match *ty {
        TypeInner::Vector { size, .. } => format!("vec{}<f32>", size as u8),
        _ => "f32".to_owned(),
    }
}

fn is_f32(ty: &TypeInner) -> bool {
    matches!(*ty, TypeInner::Scalar(s) | TypeInner::Vector { scalar: s, .. } if s == Scalar::F32)
}

/// Writes `source[range]` with the edits inside it (sorted by start, outermost first).
fn render(source: &str, edits: &[Edit], range: Range<usize>, out: &mut String) {
    let mut at = range.start;
    for edit in edits.iter().filter(|e| range.start <= e.range.start && e.range.end <= range.end) {
        if edit.range.start < at {
            continue; // inside an edit written already
        }
        out.push_str(&source[at..edit.range.start]);
        for part in &edit.parts {
            match part {
                Part::Text(t) => out.push_str(t),
                Part::Source(inner) => {
                    assert!(*inner != edit.range, "an edit of {inner:?} holds itself");
                    render(source, edits, inner.clone(), out);
                }
            }
        }
        at = edit.range.end;
    }
    out.push_str(&source[at..range.end]);
}

/// `source` with every call [`Rounded::calls`] counts off as [`with_hardware_rounding`] says,
/// and how many calls that changed.
fn with_rounded_calls(source: &str) -> (String, usize) {
    /// The index of the parenthesis that closes the one `text` starts with.
    fn closing(text: &str) -> usize {
        let mut depth = 0;
        for (i, c) in text.char_indices() {
            depth += match c {
                '(' => 1,
                ')' => -1,
                _ => 0,
            };
            if depth == 0 {
                return i;
            }
        }
        panic!("unbalanced parentheses in {text:?}");
    }
    /// The first comma of `args` outside parentheses: where two arguments part.
    fn top_level_comma(args: &str) -> Option<usize> {
        let mut depth = 0;
        args.char_indices().find_map(|(i, c)| {
            match c {
                '(' => depth += 1,
                ')' => depth -= 1,
                ',' if depth == 0 => return Some(i),
                _ => {}
            }
            None
        })
    }
    fn rewrite(text: &str, calls: &mut usize) -> String {
        let mut out = String::new();
        let mut rest = text;
        while let Some(c) = rest.chars().next() {
            if rest.starts_with("//") {
                let end = rest.find('\n').unwrap_or(rest.len());
                out.push_str(&rest[..end]);
                rest = &rest[end..];
                continue;
            }
            let word =
                rest.find(|c: char| !(c.is_alphanumeric() || c == '_')).unwrap_or(rest.len());
            if word == 0 {
                out.push(c);
                rest = &rest[c.len_utf8()..];
                continue;
            }
            let (name, after) = rest.split_at(word);
            let known = matches!(
                name,
                "exp"
                    | "exp2"
                    | "log"
                    | "log2"
                    | "pow"
                    | "sqrt"
                    | "inverseSqrt"
                    | "length"
                    | "distance"
            );
            if !known || !after.starts_with('(') {
                out.push_str(name);
                rest = after;
                continue;
            }
            let close = closing(after);
            let args = rewrite(&after[1..close], calls);
            *calls += 1;
            out.push_str(&match name {
                "log" | "log2" => format!("(LOG_ABSOLUTE + ROUNDED_UP * {name}({args}))"),
                "pow" => {
                    let comma = top_level_comma(&args).expect("pow has two arguments");
                    let (x, y) = (&args[..comma], &args[comma + 1..]);
                    format!("(ROUNDED_UP * exp2(({y}) * (LOG_ABSOLUTE + ROUNDED_UP * log2({x}))))")
                }
                _ => format!("(ROUNDED_UP * {name}({args}))"),
            });
            rest = &after[close + 1..];
        }
        out
    }
    let mut calls = 0;
    let rewritten = rewrite(source, &mut calls);
    (rewritten, calls)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calls_are_rewritten_and_nothing_else() {
        let (text, calls) = with_rounded_calls(
            "let a = exp(x * log(y)); // exp(z) stays\nlet b = pow(u, f(v, 2.0)) + sqrt(w) + \
             my_exp(q) + exp2(t) + m.sqrt + length(v);",
        );
        assert_eq!(calls, 6);
        assert_eq!(
            text,
            "let a = (ROUNDED_UP * exp(x * (LOG_ABSOLUTE + ROUNDED_UP * log(y)))); // exp(z) \
             stays\nlet b = (ROUNDED_UP * exp2(( f(v, 2.0)) * (LOG_ABSOLUTE + ROUNDED_UP * \
             log2(u)))) + (ROUNDED_UP * sqrt(w)) + my_exp(q) + (ROUNDED_UP * exp2(t)) + m.sqrt + \
             (ROUNDED_UP * length(v));"
        );
    }

    #[test]
    fn float_divisions_and_multiply_adds_are_rewritten_and_nothing_else() {
        let source = "fn f(a: f32, b: f32, v: vec3<f32>, m: mat3x3<f32>, i: u32) -> vec3<f32> {
    var x = a * b + 1.0;
    x -= a * (b / 3.0);
    let w = v - a * v + m * v;
    let k = i * 2u + i / 3u;
    let s = (v / a) + v * v;
    return w + s * x + vec3<f32>(f32(k) - x * b);
}";
        let rounded = with_hardware_rounding(source);
        let body = rounded.source.split_once("e-7;\n").unwrap().1;
        assert_eq!(
            body,
            "fn f(a: f32, b: f32, v: vec3<f32>, m: mat3x3<f32>, i: u32) -> vec3<f32> {
    var x = fused_f32((a), (b), (1.0));
    x = fused_f32(-(a), ((((b) / (3.0) * DIVIDED_UP))), (x));
    let w = fused_vec3(-vec3<f32>(a), (v), (v)) + m * v;
    let k = i * 2u + i / 3u;
    let s = fused_vec3((v), (v), ((((v) / (a) * DIVIDED_UP))));
    return fused_vec3((s), vec3<f32>(x), (w)) + vec3<f32>(fused_f32(-(x), (b), (f32(k))));
}"
        );
        assert_eq!((rounded.divisions, rounded.contractions, rounded.calls), (2, 6, 0));
        // What comes out is a module still.
        with_hardware_rounding(&rounded.source);
    }

    #[test]
    fn operands_are_read_from_the_text_at_hand() {
        let source = "fn g(a: f32, b: f32) -> f32 {
    let p = a * b;
    var y = 1e-3 - a * -b;
    y += (a * b);
    y = p + y + (2.5e+1 * a);
    return a * p - y;
}";
        let body = with_hardware_rounding(source).source;
        let body = body.split_once("e-7;\n").unwrap().1;
        // A product named by a `let` is not taken apart where it is named.
        assert_eq!(
            body,
            "fn g(a: f32, b: f32) -> f32 {
    let p = a * b;
    var y = fused_f32(-(a), (-b), (1e-3));
    y = fused_f32((a), (b), (y));
    y = fused_f32((2.5e+1), (a), (p + y));
    return fused_f32((a), (p), -(y));
}"
        );
    }

    /// On lavapipe, whose own `fma` rounds twice, the rewrite's fused multiply-add rounds once:
    /// it agrees with a·b + c rounded from f64 (exact product) but in rare double roundings.
    #[test]
    fn the_fused_multiply_add_rounds_once() {
        let kernel = crate::gpu::test_kernel(
            1,
            "vec2<f32>",
            "
    let x = a[i];
    o[i] = vec2<f32>(fma(x.x, x.y, x.z), fma(vec3<f32>(x.x), vec3<f32>(x.y), vec3<f32>(x.z)).y);",
        );
        let mut lcg = crate::gpu::Lcg(0xfa);
        let mut rnd = || lcg.signed();
        // The classic case (a² one half-ulp above its rounding), then products cancelled by c
        // to a few bits, where one rounding or two differ most.
        let tie = 1.0 + 2f32.powi(-12);
        let mut input = vec![[tie, tie, -(tie * tie), 0.0]];
        input.extend((0..20_000).map(|_| {
            let (a, b) = (rnd() * 4.0, rnd() * 4.0);
            [a, b, -(a * b) * (1.0 + rnd() * 1e-5), 0.0]
        }));
        // And any a·b + c, whose sum rounds.
        input.extend((0..20_000).map(|_| [rnd() * 4.0, rnd() * 4.0, rnd() * 3.0, 0.0]));
        let n = input.len();
        let want: Vec<f32> =
            input.iter().map(|x| (x[0] as f64 * x[1] as f64 + x[2] as f64) as f32).collect();
        let gpu = crate::gpu::test_gpu();
        let run = |source: &str| {
            let out = crate::gpu::run_test_kernel(
                &gpu,
                source,
                bytemuck::cast_slice(&input),
                (n * 8) as u64,
                n,
            );
            bytemuck::cast_slice::<u8, [f32; 2]>(&out).to_vec()
        };
        let own = run(&kernel);
        let rewritten = with_hardware_rounding(&kernel);
        assert!(
            rewritten.source.contains("fused_f32(x.x") && rewritten.source.contains("fused_vec3(")
        );
        let fused = run(&rewritten.source);
        let differ = |out: &[[f32; 2]], k: usize| (0..n).filter(|&i| out[i][k] != want[i]).count();
        println!(
            "a·b + c in one rounding: the device's fma differs in {} of {n}, the rewrite's in {} \
             (scalar) and {} (vector)",
            differ(&own, 0),
            differ(&fused, 0),
            differ(&fused, 1)
        );
        assert_eq!(fused[0], [2f32.powi(-24); 2], "the tie's residual");
        assert!(differ(&fused, 0) <= n / 1000 && differ(&fused, 1) <= n / 1000);
    }
}
