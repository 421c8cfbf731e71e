//! `ci/gpu-check.sh`, the one script a machine with a GPU runs, at lavapipe sizes: it must keep
//! reading what the benchmarks and stages print, since a row it cannot fill is only found out
//! on a rare machine with a GPU. The GPU tests themselves are not run again (CI has run them
//! already): the script sums up a sample of their output instead (`GPU_TESTS_LOG`), in the
//! formats the parity tests print.

use std::process::Command;

/// The rows the script makes (a name ending in `*`: any row it begins), each with what its
/// value must hold, `#` standing for a number.
const ROWS: [(&str, &[&str]); 18] = [
    ("GPU tests (llvmpipe)", &["ok. 65 passed; 0 failed"]),
    (
        "  MPM parity, largest gaps",
        &["x 3.0e-06 dx, F 5.0e-06, C 2.0e-05, v 1.0e-06, plastic 7.0e-05 (bounds"],
    ),
    (
        "    with a GPU's rounding added",
        &["x 9.0e-06 dx, F 8.0e-06, C 6.0e-05, v 2.0e-05, plastic 3.0e-04"],
    ),
    (
        "  render parity",
        &["lowest PSNR 52.0 dB, largest difference 2.0e-03, 7 channels over their bounds in 2"],
    ),
    ("sim 4096 particles (16:32)", &["GPU # particle-substeps/s , CPU #"]),
    ("  kernels", &["keys #%", "sort #%", "grid #%", "g2p #%", "of # ms a substep"]),
    (
        "  sort, 8 pairs a thread (16:32)",
        &["GPU # particle-substeps/s, sort # ms a substep against sort # ms"],
    ),
    ("render 20000 @ 320x180", &["GPU # fps (# in 8 bits), CPU # fps, PSNR # dB"]),
    ("render 20000 moving", &["GPU # fps, # MB a frame copied to the device"]),
    (
        "  sort, 8 pairs a thread",
        &["GPU # fps, depth sort # ms, tile sort # ms against depth sort # ms"],
    ),
    (
        "segment, f32, *",
        &["write # s a frame (one thread alone #), # B a Gaussian, read # s a frame"],
    ),
    (
        "segment, f16, *",
        &["write # s a frame (one thread alone #), # B a Gaussian, read # s a frame"],
    ),
    ("  simulate", &["# s on gpu"]),
    ("  render", &["# s on gpu"]),
    ("  encode", &["# s"]),
    ("end to end, whole", &["# s"]),
    (
        "  simulate split",
        &["frames for # s (on the device: computing # s, copying the frames out # s)"],
    ),
    (
        "  render split",
        &["rendering # s (on the device: computing # s, copying the images out # s)"],
    ),
];

/// Whether `text` holds `pattern` somewhere, each `#` of it matching a number.
fn holds(text: &str, pattern: &str) -> bool {
    (0..=text.len()).any(|start| text.is_char_boundary(start) && holds_at(&text[start..], pattern))
}

fn holds_at(text: &str, pattern: &str) -> bool {
    match pattern.split_once('#') {
        None => text.starts_with(pattern),
        Some((literal, rest)) => {
            let Some(after) = text.strip_prefix(literal) else { return false };
            let number = after.find(|c: char| !"0123456789.e+-".contains(c)).unwrap_or(after.len());
            after[..number].chars().any(|c| c.is_ascii_digit()) && holds_at(&after[number..], rest)
        }
    }
}

/// GPU test output as the parity tests print it (`gpu/mpm/tests.rs`' `assert_close`,
/// `gpu/render/tests.rs`' `assert_near_cpu`), with the gaps the rows above sum up.
const TESTS_LOG: &str = "\
test gpu::mpm::tests::every_material_agrees_with_the_cpu ... ok
fluid: Gap { x: 1.1920929e-6, f: 5.9604645e-7, c: 2.3341022e-6, v: 8.063896e-7, plastic: 0.0 }
von Mises: Gap { x: 3e-6, f: 5e-6, c: 4e-6, v: 1e-6, plastic: 7e-5 }
rpic -1: Gap { x: 1e-6, f: 1e-7, c: 2e-5, v: 1e-7, plastic: 0.0 }
von Mises, rounded as a GPU may: Gap { x: 9e-6, f: 8e-6, c: 6e-5, v: 2e-5, plastic: 0.0003 }
PSNR 139.4 dB, largest difference 5.364418e-7, 0 channels over 1e-3
PSNR 52.0 dB, largest difference 2e-3, 7 channels over 1e-3
PSNR inf dB, largest difference 0e0, 0 channels over 0e0
test result: ok. 65 passed; 0 failed; 0 ignored; 0 measured; 443 filtered out; finished in 38.35s
";

#[test]
fn the_gpu_check_script_fills_every_row_at_lavapipe_sizes() {
    let root = env!("CARGO_MANIFEST_DIR");
    let tmp = tempfile::tempdir().unwrap();
    let summary = tmp.path().join("summary.txt");
    let tests_log = tmp.path().join("tests.log");
    std::fs::write(&tests_log, TESTS_LOG).unwrap();
    let out = Command::new("bash")
        .arg(format!("{root}/ci/gpu-check.sh"))
        .env("SIZES", "small")
        .env("GPU_TESTS_LOG", &tests_log)
        .env("PHYSSPLAT_BIN", env!("CARGO_BIN_EXE_physsplat"))
        .env("PHYSSPLAT_ADAPTER", "llvmpipe")
        .env("SUMMARY", &summary)
        .env("TMPDIR", tmp.path())
        .output()
        .expect("bash runs");
    let log =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let tail: String = log.chars().rev().take(4000).collect::<Vec<_>>().into_iter().rev().collect();
    assert!(out.status.success(), "{tail}");
    let rows = std::fs::read_to_string(&summary).expect("the summary");
    assert!(!rows.contains("FAILED"), "{rows}");
    // A row is its name padded to 44 characters, a space and its value.
    let table: Vec<(&str, &str)> = rows
        .lines()
        .filter_map(|l| l.split_at_checked(44).map(|(name, value)| (name.trim_end(), value)))
        .collect();
    for (name, patterns) in ROWS {
        let value = table
            .iter()
            .find_map(|&(n, v)| {
                let named = match name.strip_suffix('*') {
                    Some(start) => n.starts_with(start),
                    None => n == name,
                };
                named.then_some(v)
            })
            .unwrap_or_else(|| panic!("no row `{name}` in\n{rows}"));
        for pattern in patterns {
            assert!(holds(value, pattern), "`{name}` does not hold `{pattern}`: {value}");
        }
    }
}
