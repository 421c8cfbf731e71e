//! The lattice benchmark: the lattice map against Blender's own deformation (the shipped datasets'
//! meshes and the fixtures of `tests/fixtures/lattice_blender/make.py`), and a CI-sized run of
//! `physsplat bench lattice` that writes every report file and reuses its trained scene.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use glam::DVec3;
use physsplat::bench::lattice::{self, Interpolation};
use physsplat::scene::ply::parse_points;

/// The shared lattice datasets, or where they are absent the small subset of them committed as a
/// fixture (`tests/fixtures/lattice_small/make.py`: every 7th mesh vertex, 16 training views and 4
/// of each test split of `suzanne`), so the tests run everywhere.
fn data_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/lattice");
    if dir.is_dir() {
        return Some(dir);
    }
    let small = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lattice_small");
    eprintln!("{} is absent: using {}", dir.display(), small.display());
    Some(small)
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lattice_blender").join(name)
}

fn vertices(path: &Path) -> Vec<DVec3> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let cloud = parse_points(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    cloud.positions.iter().map(|p| p.as_dvec3()).collect()
}

/// Largest distance between Blender's deformed points and ours, and the largest displacement.
fn compare(lat: &lattice::Lattice, rest: &[DVec3], deformed: &[DVec3]) -> (f64, f64) {
    assert_eq!(rest.len(), deformed.len());
    let mut err = 0.0f64;
    let mut moved = 0.0f64;
    for (x, y) in rest.iter().zip(deformed) {
        err = err.max((lat.map_f64(*x) - *y).abs().max_element());
        moved = moved.max((*y - *x).abs().max_element());
    }
    (err, moved)
}

/// Blender computes in f32: agreement to a few float ulps of the object's size.
const FLOAT_TOLERANCE: f64 = 2e-6;

#[test]
fn lattice_map_equals_blenders_meshes_for_both_ops_and_two_objects() {
    let Some(dir) = data_dir() else { return };
    for object in ["suzanne", "knot"] {
        let root = dir.join(object);
        let rest = vertices(&root.join("mesh_rest.ply"));
        assert!(rest.len() > 1000, "{object}: {} vertices", rest.len());
        for op in ["bend", "twist"] {
            let lat = lattice::load(&root.join(format!("lattice_{op}.json"))).unwrap();
            assert_eq!(lat.interpolation, [Interpolation::Linear; 3]);
            let deformed = vertices(&root.join(format!("mesh_{op}.ply")));
            let (err, moved) = compare(&lat, &rest, &deformed);
            eprintln!("{object} {op}: max |ours − Blender| {err:.2e}, max displacement {moved:.3}");
            assert!(moved > 0.1, "{object} {op}: the mesh hardly moves ({moved})");
            assert!(err < FLOAT_TOLERANCE, "{object} {op}: {err:.3e} from Blender's mesh");
        }
        // The rest lattice leaves the mesh where it is.
        let lat = lattice::load(&root.join("lattice_rest.json")).unwrap();
        assert!(lat.is_identity(), "{object}: lattice_rest moves nodes");
        let (err, _) = compare(&lat, &rest, &rest);
        assert_eq!(err, 0.0);
    }
}

#[test]
fn gradient_equals_central_differences_on_the_shipped_lattices() {
    let Some(dir) = data_dir() else { return };
    let root = dir.join("suzanne");
    let rest = vertices(&root.join("mesh_rest.ply"));
    for op in ["bend", "twist"] {
        let lat = lattice::load(&root.join(format!("lattice_{op}.json"))).unwrap();
        let h = 1e-6;
        let mut checked = 0;
        // About 500 points, whether the mesh is the full one or the fixture's subset.
        for x in rest.iter().step_by((rest.len() / 500).max(1)) {
            let f = lat.gradient_f64(*x);
            let mut worst = 0.0f64;
            for axis in 0..3 {
                let mut e = DVec3::ZERO;
                e[axis] = h;
                let column = (lat.map_f64(*x + e) - lat.map_f64(*x - e)) / (2.0 * h);
                worst = worst.max((column - f.col(axis)).abs().max_element());
            }
            // F jumps across cell faces; a difference straddling one is not a derivative. Inside a
            // cell F changes by O(h) over the stencil, across a face by O(1).
            let straddles = (0..3).any(|axis| {
                let mut e = DVec3::ZERO;
                e[axis] = h;
                let jump = lat.gradient_f64(*x + e) - lat.gradient_f64(*x - e);
                jump.to_cols_array().iter().any(|v| v.abs() > 1e-4)
            });
            if straddles {
                continue;
            }
            assert!(worst < 1e-6, "{op} at {x:?}: F differs from central differences by {worst}");
            checked += 1;
        }
        assert!(checked > 300, "{op}: only {checked} points checked");
    }
}

#[test]
fn b_spline_dataset_of_the_tool_equals_blenders_meshes() {
    // Made by tools/lattice_dataset.py with Blender 4.5 (the issue's §6 tool): `suzanne
    // --subdivide 0 --interp KEY_BSPLINE --lattice 3,4,5 --bend-deg 60 --twist-deg 120
    // --no-render`, Blender's default interpolation on a lattice of unequal node counts.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lattice_tool_bspline");
    let rest = vertices(&dir.join("mesh_rest.ply"));
    assert_eq!(rest.len(), 507, "Blender's monkey");
    for op in ["bend", "twist"] {
        let lat = lattice::load(&dir.join(format!("lattice_{op}.json"))).unwrap();
        assert_eq!(lat.interpolation, [Interpolation::BSpline; 3], "{op}");
        let deformed = vertices(&dir.join(format!("mesh_{op}.ply")));
        let (err, moved) = compare(&lat, &rest, &deformed);
        eprintln!("tool {op}: max |ours − Blender| {err:.2e}, max displacement {moved:.3}");
        assert!(moved > 0.1, "{op}: the mesh hardly moves ({moved})");
        assert!(err < FLOAT_TOLERANCE, "{op}: {err:.3e} from Blender's mesh");
    }
    let lat = lattice::load(&dir.join("lattice_rest.json")).unwrap();
    assert!(lat.is_identity());
    assert_eq!(compare(&lat, &rest, &vertices(&dir.join("mesh_rest.ply"))).0, 0.0);
}

#[test]
fn b_spline_and_other_interpolations_equal_blenders_modifier() {
    // Made by tests/fixtures/lattice_blender/make.py with Blender 4.5: a rotated, non-uniformly
    // scaled 4×3×6 lattice, an object with its own transform, and points outside the lattice.
    for (name, want) in [
        ("bspline", [Interpolation::BSpline; 3]),
        ("mixed", [Interpolation::Cardinal, Interpolation::CatmullRom, Interpolation::BSpline]),
        ("linear", [Interpolation::Linear; 3]),
    ] {
        let lat = lattice::load(&fixture(&format!("lattice_{name}.json"))).unwrap();
        assert_eq!(lat.interpolation, want, "{name}");
        let text = std::fs::read_to_string(fixture(&format!("mesh_{name}.json"))).unwrap();
        let mesh: serde_json::Value = serde_json::from_str(&text).unwrap();
        let points = |key: &str| -> Vec<DVec3> {
            mesh[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    let p = p.as_array().unwrap();
                    DVec3::new(
                        p[0].as_f64().unwrap(),
                        p[1].as_f64().unwrap(),
                        p[2].as_f64().unwrap(),
                    )
                })
                .collect()
        };
        let (err, moved) = compare(&lat, &points("rest_world"), &points("deformed_world"));
        eprintln!("{name}: max |ours − Blender| {err:.2e}, max displacement {moved:.3}");
        assert!(moved > 0.3, "{name}: {moved}");
        assert!(err < FLOAT_TOLERANCE, "{name}: {err:.3e} from Blender");
    }
}

fn physsplat(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "physsplat=info")
        .env_remove("PHYSSPLAT_BUILD_ID")
        .output()
        .expect("the physsplat binary runs")
}

/// The view names of Ours on `op` in a `per_view.csv`, in order.
fn per_view_names(csv: &str, op: &str) -> Vec<String> {
    csv.lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            (f.get(1) == Some(&op) && f.get(2) == Some(&"ours")).then(|| f[3].to_string())
        })
        .collect()
}

#[test]
fn a_small_run_writes_every_report_file_and_a_rerun_reuses_the_scene() {
    let Some(dir) = data_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dataset = dir.join("suzanne");
    let dataset = dataset.to_str().unwrap();
    let report = tmp.path().join("report");
    let report_arg = report.to_str().unwrap();
    let args = [
        "--progress",
        "plain",
        "bench",
        "lattice",
        dataset,
        "--out",
        report_arg,
        "--iterations",
        "10",
        "--init-count",
        "2000",
        "--ops",
        "bend",
        "--views",
        "3",
    ];
    let first = physsplat(tmp.path(), &args);
    let stderr = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{stderr}");
    assert!(stderr.contains("suzanne: trained"), "{stderr}");
    for file in [
        "table.md",
        "results.json",
        "results.csv",
        "per_view.csv",
        "strips/suzanne_rest.png",
        "strips/suzanne_bend.png",
        "plots/suzanne_bend.svg",
        "scenes/suzanne/scene.ply",
        "scenes/suzanne/inputs.json",
        "cells/suzanne/rest.json",
        "cells/suzanne/bend.json",
    ] {
        assert!(report.join(file).is_file(), "{file} is missing");
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    let suzanne = &results["objects"]["suzanne"];
    assert_eq!(suzanne.as_object().unwrap().len(), 2, "{suzanne}");
    assert_eq!(suzanne["rest"].as_object().unwrap().len(), 1);
    for row in
        ["fixed_covariance", "rigid_covariance", "fixed_harmonics", "ours", "ours_incremental"]
    {
        let psnr = suzanne["bend"][row]["psnr"].as_f64().unwrap();
        let ssim = suzanne["bend"][row]["ssim"].as_f64().unwrap();
        assert!(psnr > 5.0 && psnr < 60.0 && ssim > 0.0 && ssim <= 1.0, "{row}: {psnr} {ssim}");
    }
    let csv = std::fs::read_to_string(report.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 1 + 5, "{csv}");
    let views = std::fs::read_to_string(report.join("per_view.csv")).unwrap();
    assert_eq!(views.lines().count(), 1 + 6 * 3, "{views}");
    let strip = image::open(report.join("strips/suzanne_bend.png")).unwrap();
    // Ground truth, five rows and the error map, 200 pixels wide with 4-pixel gaps.
    assert_eq!((strip.width(), strip.height()), (7 * 200 + 6 * 4, 200));
    let table = std::fs::read_to_string(report.join("table.md")).unwrap();
    assert!(table.contains("suzanne · Bend") && table.contains("(paper)"), "{table}");
    let scene_before = std::fs::read(report.join("scenes/suzanne/scene.ply")).unwrap();

    // The same inputs again: the scene is reused, and the scores are the same.
    let second = physsplat(tmp.path(), &args);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{stderr}");
    assert!(stderr.contains("reusing") && !stderr.contains("suzanne: trained"), "{stderr}");
    assert!(stderr.contains("suzanne bend: reusing the scores"), "{stderr}");
    assert_eq!(std::fs::read(report.join("scenes/suzanne/scene.ply")).unwrap(), scene_before);
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    assert_eq!(again["objects"], results["objects"]);

    // --save-images scores the reused scene again and writes every row's render of every view;
    // Ours's render of the strip's view is the strip's Ours panel, pixel for pixel.
    let images = tmp.path().join("renders");
    let mut saving: Vec<&str> = args.to_vec();
    saving.extend(["--save-images", images.to_str().unwrap()]);
    let saved = physsplat(tmp.path(), &saving);
    let stderr = String::from_utf8_lossy(&saved.stderr);
    assert!(saved.status.success(), "{stderr}");
    assert!(!stderr.contains("reusing the scores") && !stderr.contains("trained"), "{stderr}");
    let names: Vec<String> = per_view_names(&views, "bend");
    assert_eq!(names.len(), 3, "{views}");
    let count = |dir: &Path| std::fs::read_dir(dir).map_or(0, |d| d.count());
    assert_eq!(count(&images.join("suzanne/rest/ours")), 3);
    for row in
        ["fixed_covariance", "rigid_covariance", "fixed_harmonics", "ours", "ours_incremental"]
    {
        assert_eq!(count(&images.join("suzanne/bend").join(row)), 3, "{row}");
    }
    let ours =
        image::open(images.join(format!("suzanne/bend/ours/{}.png", names[0]))).unwrap().to_rgb8();
    let strip = image::open(report.join("strips/suzanne_bend.png")).unwrap().to_rgb8();
    let x0 = 4 * (200 + 4);
    for (x, y, p) in ours.enumerate_pixels() {
        assert_eq!(p, strip.get_pixel(x0 + x, y), "pixel ({x}, {y})");
    }
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    assert_eq!(again["objects"], results["objects"]);

    // A baseline with the same numbers passes; one with a higher number fails with exit 5 and
    // names the cell.
    let baseline = tmp.path().join("baseline.json");
    std::fs::copy(report.join("results.json"), &baseline).unwrap();
    let mut with_baseline: Vec<&str> = args.to_vec();
    with_baseline.extend(["--baseline", baseline.to_str().unwrap()]);
    let ok = physsplat(tmp.path(), &with_baseline);
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let mut planted = results.clone();
    let ours = planted["objects"]["suzanne"]["bend"]["ours"]["psnr"].as_f64().unwrap();
    planted["objects"]["suzanne"]["bend"]["ours"]["psnr"] = serde_json::json!(ours + 1.0);
    std::fs::write(&baseline, planted.to_string()).unwrap();
    let regressed = physsplat(tmp.path(), &with_baseline);
    assert_eq!(regressed.status.code(), Some(5), "{}", String::from_utf8_lossy(&regressed.stderr));
    let stdout = String::from_utf8_lossy(&regressed.stdout);
    assert!(stdout.contains("REGRESSION suzanne/bend/ours"), "{stdout}");

    // Another training option means other inputs: trained again.
    let mut other: Vec<&str> = args.to_vec();
    let iterations = other.iter().position(|a| *a == "--iterations").unwrap() + 1;
    other[iterations] = "11";
    let third = physsplat(tmp.path(), &other);
    let stderr = String::from_utf8_lossy(&third.stderr);
    assert!(third.status.success(), "{stderr}");
    assert!(stderr.contains("suzanne: trained"), "{stderr}");
    // A new scene is scored anew.
    assert!(!stderr.contains("reusing the scores"), "{stderr}");

    // The same setting through `--for`, selected by the shading meta.json records: the same
    // training inputs, so the scene is reused, and the report says how it was trained.
    let mut by_shading: Vec<&str> = args.to_vec();
    by_shading.extend(["--for", "emission:iterations=11", "--for", "lit:iterations=12"]);
    let fourth = physsplat(tmp.path(), &by_shading);
    let stderr = String::from_utf8_lossy(&fourth.stderr);
    assert!(fourth.status.success(), "{stderr}");
    assert!(!stderr.contains("suzanne: trained"), "{stderr}");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    let scene = &run["run"]["scenes"][0];
    assert_eq!(scene["shading"], "emission", "{scene}");
    assert_eq!(scene["training_differs"], serde_json::json!(["iterations=11"]), "{scene}");
    let table = std::fs::read_to_string(report.join("table.md")).unwrap();
    assert!(table.contains("suzanne trained with iterations=11"), "{table}");
    // By name, after the shading: trained again, at the name's setting.
    by_shading.extend(["--for", "suzanne:iterations=12"]);
    let fifth = physsplat(tmp.path(), &by_shading);
    let stderr = String::from_utf8_lossy(&fifth.stderr);
    assert!(fifth.status.success() && stderr.contains("suzanne: trained"), "{stderr}");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("results.json")).unwrap())
            .unwrap();
    let differs = &run["run"]["scenes"][0]["training_differs"];
    assert_eq!(differs, &serde_json::json!(["iterations=12"]), "{differs}");
    // A name that is no dataset of the run: refused before anything starts, with the nearest.
    let mut typo: Vec<&str> = args.to_vec();
    typo.extend(["--for", "suzane:iterations=12"]);
    let refused = physsplat(tmp.path(), &typo);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("did you mean `suzanne`?"), "{stderr}");
}

#[test]
fn mistakes_in_the_command_name_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let out = physsplat(tmp.path(), &["bench", "lattice", "nowhere", "--out", "r"]);
    assert_eq!(out.status.code(), Some(3), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
    let out = physsplat(tmp.path(), &["bench", "lattice", "x", "--out", "r", "--scene", "y"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("DATASET=PLY"));
    let Some(dir) = data_dir() else { return };
    let dataset = dir.join("suzanne");
    let out = physsplat(
        tmp.path(),
        &["bench", "lattice", dataset.to_str().unwrap(), "--out", "r", "--ops", "squash"],
    );
    assert_eq!(out.status.code(), Some(3));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("`squash`") && stderr.contains("bend, twist"), "{stderr}");
}

/// The nightly's own settings (the script's `flags=(…)`, which a test run replaces) are flags
/// the benchmark takes: a mistake there would only show at night.
#[test]
fn the_nightly_settings_are_flags_the_benchmark_takes() {
    let script =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("ci/nightly.sh"))
            .unwrap();
    let line = script.lines().find_map(|l| l.strip_prefix("flags=(")).expect("a flags=( line");
    let flags: Vec<&str> = line.trim_end_matches(')').split_whitespace().collect();
    assert!(flags.contains(&"--for"), "{flags:?}");
    let Some(dir) = data_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dataset = dir.join("suzanne");
    let mut args = vec!["bench", "lattice", dataset.to_str().unwrap(), "--out", "r"];
    args.extend(&flags);
    // An operator the dataset lacks stops the run once every flag is parsed and resolved.
    args.extend(["--ops", "nosuch"]);
    let out = physsplat(tmp.path(), &args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("`nosuch`"), "{stderr}");
}

/// `ci/nightly.sh` on a folder holding one dataset: a dated history, the previous night as the
/// baseline (exit 5 naming the cell on a planted drop), what a first night finished reused by the
/// next, and a second night refused while one holds the lock.
#[test]
fn the_nightly_script_keeps_a_history_compares_with_the_previous_night_and_resumes() {
    let Some(dir) = data_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    std::fs::create_dir(&data).unwrap();
    std::os::unix::fs::symlink(dir.join("suzanne"), data.join("suzanne")).unwrap();
    // Not a dataset: skipped.
    std::fs::create_dir(data.join("notes")).unwrap();
    let nightly = tmp.path().join("nightly");
    let night = || {
        Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("ci/nightly.sh"))
            .arg(&data)
            .args(["--", "--iterations", "10", "--init-count", "2000", "--ops", "bend"])
            .args(["--views", "2"])
            .env("PHYSSPLAT", env!("CARGO_BIN_EXE_physsplat"))
            .env("NIGHTLY_DIR", &nightly)
            .env("RUST_LOG", "physsplat=info")
            .env_remove("PHYSSPLAT_BUILD_ID")
            .output()
            .expect("ci/nightly.sh runs")
    };
    let text = |o: &Output| {
        format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
    };
    let today = Command::new("date").arg("+%F").output().unwrap();
    let today = String::from_utf8_lossy(&today.stdout).trim().to_string();

    let first = night();
    assert!(first.status.success(), "{}", text(&first));
    assert!(text(&first).contains("suzanne: trained"), "{}", text(&first));
    assert!(!text(&first).contains("compared with"), "{}", text(&first));
    let history = nightly.join("history").join(&today);
    for file in ["results.json", "table.md"] {
        assert!(history.join(file).is_file(), "history/{today}/{file} is missing");
    }
    assert!(nightly.join("work/scenes/suzanne/scene.ply").is_file());
    // The build id is the hash of the code that trains and scores (or the executable's, without
    // git).
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(history.join("results.json")).unwrap())
            .unwrap();
    let version = results["run"]["version"].as_str().unwrap();
    let in_git = Command::new("git")
        .args(["-C", env!("CARGO_MANIFEST_DIR"), "rev-parse", "HEAD"])
        .output()
        .is_ok_and(|o| o.status.success());
    let id = if in_git { "+code-" } else { "+exe-sha256:" };
    assert!(version.contains(id), "{version}");

    // An earlier night with a better Ours: the baseline, and this night is a regression (5) that
    // still lands in the history. What the first night finished is reused.
    let mut better = results.clone();
    let ours = better["objects"]["suzanne"]["bend"]["ours"]["psnr"].as_f64().unwrap();
    better["objects"]["suzanne"]["bend"]["ours"]["psnr"] = serde_json::json!(ours + 1.0);
    let earlier = nightly.join("history/2000-01-01");
    std::fs::create_dir_all(&earlier).unwrap();
    std::fs::write(earlier.join("results.json"), better.to_string()).unwrap();
    std::fs::remove_file(history.join("table.md")).unwrap();
    let second = night();
    let out = text(&second);
    assert_eq!(second.status.code(), Some(5), "{out}");
    assert!(out.contains("REGRESSION suzanne/bend/ours"), "{out}");
    assert!(out.contains("2000-01-01/results.json"), "{out}");
    assert!(out.contains("reusing") && !out.contains("suzanne: trained"), "{out}");
    assert!(out.contains("suzanne bend: reusing the scores"), "{out}");
    assert!(history.join("table.md").is_file(), "a regression's night is kept");

    // A night still running holds the lock: another exits 1 at once and says why.
    let lock = nightly.join("lock");
    // The holder is the process that keeps the lock's descriptor: killing it frees the lock.
    let mut holder = Command::new("bash")
        .args(["-c", "exec 9> \"$0\" && flock 9 && exec sleep 60"])
        .arg(&lock)
        .spawn()
        .expect("bash runs");
    let held = (0..100).any(|_| {
        std::thread::sleep(std::time::Duration::from_millis(50));
        !Command::new("flock").arg("-n").arg(&lock).arg("true").status().unwrap().success()
    });
    let third = held.then(night);
    holder.kill().unwrap();
    holder.wait().unwrap();
    assert!(held, "flock did not take the lock");
    let third = third.unwrap();
    assert_eq!(third.status.code(), Some(1), "{}", text(&third));
    assert!(text(&third).contains("another night is still running"), "{}", text(&third));
}
