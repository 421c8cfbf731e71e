//! A hardware GPU's rounding on a software adapter, for tests: lavapipe's `exp`, `log` and
//! `sqrt` are about as exact as the CPU's, so kernels whose results hang on those functions'
//! last bits pass there and may fail on a GPU. Tests run kernels rewritten with the error
//! Vulkan allows instead.

/// `source` with every call of exp, log, pow, sqrt and inverseSqrt given an error a Vulkan
/// hardware GPU is allowed, and how many calls that changed. Vulkan's bounds: exp 3 + 2|x| ulp;
/// log 3 ulp, or 2⁻²¹ absolute within [0.5, 2]; pow as exp2(y log2 x); sqrt as 1 / inversesqrt,
/// which is 2 ulp. Each call is off by 3 ulp up (log by 3 ulp and 2⁻²¹), the same way every
/// time: a bias, which drifts further than errors of either sign. Division (2.5 ulp) and fused
/// multiply-adds are left as lavapipe does them.
pub(crate) fn with_hardware_rounding(source: &str) -> (String, usize) {
    const PRELUDE: &str = "const ROUNDED_UP: f32 = 1.0000003576;\n\
                           const LOG_ABSOLUTE: f32 = 4.7683716e-7;\n";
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
            let known = matches!(name, "exp" | "log" | "pow" | "sqrt" | "inverseSqrt");
            if !known || !after.starts_with('(') {
                out.push_str(name);
                rest = after;
                continue;
            }
            let close = closing(after);
            let args = rewrite(&after[1..close], calls);
            *calls += 1;
            out.push_str(&match name {
                "log" => format!("(LOG_ABSOLUTE + ROUNDED_UP * log({args}))"),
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
    (format!("{PRELUDE}{rewritten}"), calls)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calls_are_rewritten_and_nothing_else() {
        let (text, calls) = with_hardware_rounding(
            "let a = exp(x * log(y)); // exp(z) stays\nlet b = pow(u, f(v, 2.0)) + sqrt(w) + \
             my_exp(q) + exp2(t) + m.sqrt;",
        );
        assert_eq!(calls, 4);
        let body = text.split_once("4.7683716e-7;\n").unwrap().1;
        assert_eq!(
            body,
            "let a = (ROUNDED_UP * exp(x * (LOG_ABSOLUTE + ROUNDED_UP * log(y)))); // exp(z) \
             stays\nlet b = (ROUNDED_UP * exp2(( f(v, 2.0)) * (LOG_ABSOLUTE + ROUNDED_UP * \
             log2(u)))) + (ROUNDED_UP * sqrt(w)) + my_exp(q) + exp2(t) + m.sqrt;"
        );
    }
}
