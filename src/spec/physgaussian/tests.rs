//! Tests of the PhysGaussian config conversion, on configs modelled on the official ones and, when
//! `../shared/data` is present, on the official ones themselves.

use super::*;
use crate::spec::{self, resolve};

/// Modelled on the official configs, with both misspelt keys and every boundary type.
const CONFIG: &str = r#"{
    "opacity_threshold": 0.02,
    "rotation_degree": [90.0, -30.0],
    "rotation_axis": [0, 2],
    "sim_area": [-0.65, 0.65, -0.6, 0.6, -1, 1],
    "scale": 0.8,
    "substep_dt": 2e-5,
    "frame_dt": 4e-2,
    "frame_num": 125,
    "E": 2e6,
    "nu": 0.3,
    "material": "metal",
    "yield_stress": 1.5e4,
    "hardening": 1,
    "xi": 0.1,
    "friction_angle": 35,
    "density": 200,
    "g": [0.0, 0.0, -9.8],
    "n_grid": 120,
    "grid_lim": 2.0,
    "grid_v_damping_scale": 0.9999,
    "rpic_damping": -1.0,
    "show_hint": false,
    "particle_filling": {
        "n_grid": 128,
        "density_threshold": 40.0,
        "search_threshold": 0.5,
        "search_exclude_direction": -1,
        "ray_cast_direction": 0,
        "max_particles_num": 2000000,
        "max_partciels_per_cell": 4,
        "boundary": [0.6, 1.4, 0.6, 1.4, 0.92, 1.72],
        "smooth": true,
        "visualize": true
    },
    "additional_material_params": [
        {"point": [1.0, 1.0, 1.5], "size": [1.0, 1.0, 0.5], "nu": 0.4, "E": 2e5, "density": 70},
        {"point": [0.5, 0.5, 0.5], "size": [0.1, 0.1, 0.1], "nu": 0.2, "E": 1e4}
    ],
    "boundary_conditions": [
        {"type": "bounding_box"},
        {"type": "cuboid", "point": [1, 1, 0.5], "size": [0.5, 0.5, 0.28],
         "velocity": [0, 0, 0], "start_time": 0, "end_time": 1e3, "reset": 1},
        {"type": "particle_impulse", "force": [-0.18, 0.0, 0.0], "num_dt": 2, "start_time": 0},
        {"type": "enforce_particle_translation", "point": [1.0, 1.25, 1.0],
         "size": [1.0, 0.05, 1.0], "velocity": [0.0, 0.2, 0.0], "start_time": 0.0, "end_time": 2.2},
        {"type": "enforce_particle_velocity_rotation", "point": [1.025, 0.7, 0.975],
         "normal": [0, 1, 0], "half_height_and_radius": [0.2, 0.1], "rotation_scale": 1.9,
         "translation_scale": 0.0, "start_time": 0.0, "end_time": 0.3},
        {"type": "surface_collider", "point": [1, 1, 0.48], "normal": [0.0, 0.0, 1.0],
         "surface": "friction", "friction": 0.3, "start_time": 0, "end_time": 1e3},
        {"type": "release_particles_sequentially", "normal": [1, 0, 0], "start_position": 1.5,
         "end_position": 0.5, "num_layers": 40, "start_time": 0.0, "end_time": 1.5}
    ],
    "mpm_space_vertical_upward_axis": [0, 0, 1],
    "mpm_space_viewpoint_center": [0.95, 1.07, 1],
    "default_camera_index": -1,
    "init_azimuthm": -36.7,
    "init_elevation": 8.96,
    "init_radius": 4.11,
    "move_camera": true,
    "delta_a": 0.4,
    "delta_e": 0.0,
    "delta_r": 0.01
}"#;

const CAMERAS: &str = r#"[{"id": 0, "img_name": "r_0", "width": 800, "height": 600,
    "position": [0, 0, 4], "rotation": [[1,0,0],[0,1,0],[0,0,1]], "fx": 1111.0, "fy": 1111.0},
    {"id": 1, "img_name": "r_1", "width": 800, "height": 600,
    "position": [0, 4, 0], "rotation": [[1,0,0],[0,1,0],[0,0,1]], "fx": 1111.0, "fy": 1111.0}]"#;

fn listing() -> ModelListing {
    ModelListing {
        root: PathBuf::from("/data/ficus"),
        point_cloud_entries: vec![
            "iteration_7000".into(),
            "iteration_30000".into(),
            "iteration_900".into(),
            "notes".into(),
        ],
        cameras_json: Some(CAMERAS.into()),
    }
}

/// The TOML text of a config that converts, checked to read back as the spec it was made from.
fn text_of(config: &str, source: &str, model: &ModelListing) -> String {
    let imported = convert(config, source, model).unwrap();
    let text = imported.to_toml().unwrap();
    let mut want = imported.spec;
    resolve::resolve(&mut want);
    let parsed = spec::parse(&text, source).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(parsed, want, "{text}");
    text
}

fn parse(text: &str) -> toml::Table {
    text.parse::<toml::Table>().unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn f(v: &toml::Value) -> f64 {
    v.as_float().unwrap_or_else(|| panic!("not a float: {v}"))
}

fn fs(v: &toml::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(f).collect()
}

#[test]
fn sample_config_converts_every_key() {
    let text = text_of(CONFIG, "ficus_config.json", &listing());
    assert!(text.starts_with("# Converted from the PhysGaussian config `ficus_config.json`"));
    let t = parse(&text);

    assert_eq!(t["job"]["name"].as_str(), Some("ficus_config"));
    assert_eq!(t["job"]["output_dir"].as_str(), Some("out"));

    let s = &t["scene"];
    assert_eq!(s["path"].as_str(), Some("/data/ficus/point_cloud/iteration_30000/point_cloud.ply"));
    assert_eq!(f(&s["opacity_threshold"]), 0.02);
    let rot = s["rotations"].as_array().unwrap();
    assert_eq!(rot.len(), 2);
    assert_eq!(rot[0]["axis"].as_integer(), Some(0));
    assert_eq!(f(&rot[0]["degrees"]), 90.0);
    assert_eq!(rot[1]["axis"].as_integer(), Some(2));
    assert_eq!(f(&rot[1]["degrees"]), -30.0);
    assert_eq!(fs(&s["sim_region"]), vec![-0.65, 0.65, -0.6, 0.6, -1.0, 1.0]);
    assert_eq!(f(&s["scale"]), 0.8);

    let fill = &s["fill"];
    assert_eq!(fill["enabled"].as_bool(), Some(true));
    assert_eq!(fill["grid_resolution"].as_integer(), Some(128));
    assert_eq!(f(&fill["density_threshold"]), 40.0);
    assert_eq!(f(&fill["search_threshold"]), 0.5);
    assert_eq!(fill["search_exclude_direction"].as_integer(), Some(-1));
    assert_eq!(fill["ray_cast_direction"].as_integer(), Some(0));
    assert_eq!(fill["max_particles"].as_integer(), Some(2_000_000));
    assert_eq!(fill["particles_per_cell"].as_integer(), Some(4));
    assert_eq!(fs(&fill["boundary"]), vec![0.6, 1.4, 0.6, 1.4, 0.92, 1.72]);
    assert_eq!(fill["visible"].as_bool(), Some(true));
    assert!(text.contains("`smooth: true`"));

    let m = &t["material"];
    assert_eq!(m["model"].as_str(), Some("metal"));
    assert_eq!(f(&m["youngs_modulus"]), 2e6);
    assert_eq!(f(&m["poisson_ratio"]), 0.3);
    assert_eq!(f(&m["density"]), 200.0);
    assert_eq!(f(&m["yield_stress"]), 1.5e4);
    assert_eq!(f(&m["hardening"]), 0.1);
    // Metal does not read the friction angle: kept as a comment only.
    assert!(m.get("friction_angle_deg").is_none());
    assert!(text.contains("not read by `metal`: friction_angle = 35"));
    let regions = m["region"].as_array().unwrap();
    assert_eq!(regions.len(), 2);
    assert_eq!(fs(&regions[0]["center"]), vec![1.0, 1.0, 1.5]);
    assert_eq!(fs(&regions[0]["half_size"]), vec![1.0, 1.0, 0.5]);
    assert_eq!(f(&regions[0]["youngs_modulus"]), 2e5);
    assert_eq!(f(&regions[0]["poisson_ratio"]), 0.4);
    assert_eq!(f(&regions[0]["density"]), 70.0);
    // A region without a density takes the material's, as decode_param.py does.
    assert_eq!(f(&regions[1]["density"]), 200.0);

    let sim = &t["simulation"];
    assert_eq!(sim["grid_resolution"].as_integer(), Some(120));
    assert_eq!(f(&sim["domain_size"]), 2.0);
    assert_eq!(f(&sim["substep_dt"]), 2e-5);
    assert_eq!(f(&sim["frame_dt"]), 0.04);
    assert_eq!(fs(&sim["gravity"]), vec![0.0, 0.0, -9.8]);
    assert_eq!(f(&sim["grid_velocity_damping"]), 0.9999);
    assert_eq!(f(&sim["rpic_damping"]), -1.0);
    assert_eq!(sim["walls"].as_integer(), Some(3));

    let b = t["boundary"].as_array().unwrap();
    let kinds: Vec<&str> = b.iter().map(|x| x["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["walls", "cuboid", "impulse", "translate", "rotate", "surface", "release"]);
    assert!(b.iter().all(|x| x["frame"].as_str() == Some("sim")));
    assert_eq!(b[0]["thickness"].as_integer(), Some(3));
    assert_eq!(fs(&b[1]["center"]), vec![1.0, 1.0, 0.5]);
    assert_eq!(fs(&b[1]["half_size"]), vec![0.5, 0.5, 0.28]);
    assert_eq!(f(&b[1]["end_time"]), 1e3);
    assert_eq!(b[1]["reset"].as_bool(), Some(true));
    assert_eq!(fs(&b[2]["force"]), vec![-0.18, 0.0, 0.0]);
    assert_eq!(b[2]["substeps"].as_integer(), Some(2));
    assert_eq!(fs(&b[2]["center"]), vec![1.0; 3]);
    assert_eq!(fs(&b[3]["velocity"]), vec![0.0, 0.2, 0.0]);
    assert_eq!(f(&b[3]["end_time"]), 2.2);
    assert_eq!(f(&b[4]["half_height"]), 0.2);
    assert_eq!(f(&b[4]["radius"]), 0.1);
    assert_eq!(f(&b[4]["angular_speed"]), -1.9);
    assert_eq!(f(&b[4]["translation_speed"]), 0.0);
    assert_eq!(b[5]["surface"].as_str(), Some("friction"));
    assert_eq!(f(&b[5]["friction"]), 0.3);
    // The official `point` is the spec's `center` (which also takes `point` as an alias).
    assert_eq!(fs(&b[5]["center"]), vec![1.0, 1.0, 0.48]);
    assert_eq!(b[6]["layers"].as_integer(), Some(40));
    // Released from x = 1.5 towards x = 0.5: along −x, from −1.5 to −0.5.
    assert_eq!(fs(&b[6]["normal"]), vec![-1.0, 0.0, 0.0]);
    assert_eq!(f(&b[6]["start_position"]), -1.5);
    assert_eq!(f(&b[6]["end_position"]), -0.5);

    let cam = &t["camera"];
    assert_eq!(cam["width"].as_integer(), Some(800));
    assert_eq!(cam["height"].as_integer(), Some(600));
    let fov = 2.0 * (300.0f64 / 1111.0).atan().to_degrees();
    // The spec holds it as an f32.
    assert_eq!(f(&cam["fov_y_deg"]) as f32, fov as f32);
    let o = &cam["orbit"];
    assert_eq!(fs(&o["center"]), vec![0.95, 1.07, 1.0]);
    assert_eq!(o["center_frame"].as_str(), Some("sim"));
    assert_eq!(fs(&o["up"]), vec![0.0, 0.0, 1.0]);
    assert_eq!(f(&o["radius"]), 4.11);
    assert_eq!(f(&o["azimuth_deg"]), -36.7);
    assert_eq!(f(&o["elevation_deg"]), 8.96);
    assert_eq!(f(&o["delta_azimuth_deg"]), 0.4);
    assert_eq!(f(&o["delta_elevation_deg"]), 0.0);
    assert_eq!(f(&o["delta_radius"]), 0.01);
    assert_eq!(o["convention"].as_str(), Some("physgaussian"));

    assert_eq!(t["output"]["frames"].as_integer(), Some(125));
    assert!((f(&t["output"]["fps"]) - 25.0).abs() < 1e-9);
}

#[test]
fn defaults_camera_file_and_other_models() {
    // A minimal jelly config with a fixed camera: official defaults are written out.
    let cfg = r#"{"g": [0, 0, -5], "default_camera_index": 1, "particle_filling": {},
                  "boundary_conditions": [{"type": "surface_collider", "point": [1, 1, 0.4],
                  "normal": [0, 0, 1], "surface": "sticky", "friction": 0.0,
                  "start_time": 0, "end_time": 100}], "unknown_key": 3}"#;
    let text = text_of(cfg, "dir/my cfg.json", &listing());
    let t = parse(&text);
    assert_eq!(t["job"]["name"].as_str(), Some("my_cfg"));
    assert!(text.contains("not converted: unknown_key"));
    assert_eq!(t["material"]["model"].as_str(), Some("elastic"));
    assert_eq!(f(&t["material"]["youngs_modulus"]), 1e5);
    assert_eq!(f(&t["material"]["poisson_ratio"]), 0.4);
    assert_eq!(f(&t["material"]["density"]), 200.0);
    assert_eq!(t["simulation"]["grid_resolution"].as_integer(), Some(50));
    assert_eq!(f(&t["simulation"]["substep_dt"]), 1e-4);
    assert_eq!(f(&t["simulation"]["grid_velocity_damping"]), 1.0);
    assert_eq!(t["simulation"]["walls"].as_integer(), Some(0));
    let fill = &t["scene"]["fill"];
    assert_eq!(fill["grid_resolution"].as_integer(), Some(200));
    assert_eq!(f(&fill["density_threshold"]), 5.0);
    assert_eq!(f(&fill["search_threshold"]), 3.0);
    assert_eq!(fill["search_exclude_direction"].as_integer(), Some(5));
    assert_eq!(fill["ray_cast_direction"].as_integer(), Some(4));
    assert_eq!(fill["particles_per_cell"].as_integer(), Some(1));
    assert_eq!(fs(&fill["boundary"]), vec![0.0, 2.0, 0.0, 2.0, 0.0, 2.0]);
    assert_eq!(fill["visible"].as_bool(), Some(false));
    assert_eq!(f(&t["scene"]["scale"]), 1.0);
    assert!(t["scene"].get("rotations").is_none());
    assert!(t["scene"].get("sim_region").is_none());
    assert_eq!(t["boundary"][0]["surface"].as_str(), Some("sticky"));
    let cj = &t["camera"]["cameras_json"];
    assert_eq!(cj["path"].as_str(), Some("/data/ficus/cameras.json"));
    assert_eq!(cj["index"].as_integer(), Some(1));
    assert!(t["camera"].get("orbit").is_none());
    assert_eq!(t["output"]["frames"].as_integer(), Some(100));
    assert!((f(&t["output"]["fps"]) - 100.0).abs() < 1e-9);

    // Sand and plasticine get their official defaults.
    let sand = parse(&text_of(r#"{"g": [0,0,-9.8], "material": "sand"}"#, "s.json", &listing()));
    assert_eq!(f(&sand["material"]["friction_angle_deg"]), 25.0);
    let pl = parse(&text_of(
        r#"{"g": [0,0,-9.8], "material": "plasticine", "yield_stress": 100}"#,
        "p.json",
        &listing(),
    ));
    assert_eq!(f(&pl["material"]["softening"]), 0.1);
    assert_eq!(f(&pl["material"]["yield_stress"]), 100.0);
    // Without filling, the fill parameters are left out; with a camera from cameras.json, so is
    // the field of view (and with it the `[camera]` header).
    let no_fill = parse(&text_of(r#"{"g": [0,0,-9.8]}"#, "n.json", &listing()));
    let fill = no_fill["scene"]["fill"].as_table().unwrap();
    assert_eq!(fill.keys().collect::<Vec<_>>(), ["enabled"]);
    assert_eq!(fill["enabled"].as_bool(), Some(false));
    assert!(no_fill["camera"].get("fov_y_deg").is_none());
    assert!(!text.contains("\n[camera]\n"), "{text}");
    // An orbit without cameras.json says where its resolution comes from.
    let orbit = r#"{"g": [0,0,-9.8], "default_camera_index": -1, "init_azimuthm": 10,
                    "init_elevation": 20, "init_radius": 3}"#;
    let no_cams = ModelListing { cameras_json: None, ..listing() };
    let text = text_of(orbit, "o.json", &no_cams);
    assert!(
        text.contains(
            "# No cameras.json: resolution and field of view take physsplat's defaults.\n\
                       [camera.orbit]\n"
        ),
        "{text}"
    );
    let o = parse(&text);
    assert!(o["camera"].get("width").is_none() && o["camera"].get("fov_y_deg").is_none());
    assert_eq!(f(&o["camera"]["orbit"]["delta_azimuth_deg"]), 0.0);
}

#[test]
fn scalar_or_missing_gravity_and_bad_inputs_are_errors() {
    let err = |config: &str| convert(config, "c.json", &listing()).unwrap_err();
    let e = err(r#"{"g": 9.8}"#);
    assert_eq!(e, ImportError::ScalarGravity(9.8));
    assert!(e.to_string().contains("crashes"), "{e}");
    assert_eq!(err("{}"), ImportError::MissingGravity);
    assert!(matches!(err("{"), ImportError::Json(_)));
    assert_eq!(err("[1]"), ImportError::NotObject);
    let e = err(r#"{"g": [0,0], "default_camera_index": 0}"#);
    let want = ImportError::WrongType {
        key: "g".into(),
        expected: Expected::Numbers(3),
        found: Found::List { len: 2, numbers: true },
    };
    assert_eq!(e, want);
    assert_eq!(
        e.to_string(),
        "`g` should be a list of 3 numbers, but the config gives a list of 2 numbers"
    );
    assert_eq!(
        err(r#"{"g": [0,0,-1], "material": "rubber"}"#),
        ImportError::Material("rubber".into())
    );
    assert_eq!(
        err(r#"{"g": [0,0,-1], "rotation_degree": [90], "rotation_axis": []}"#),
        ImportError::RotationCounts { degrees: 1, axes: 0 }
    );
    assert_eq!(
        err(r#"{"g": [0,0,-1], "rotation_degree": [90], "rotation_axis": [3]}"#),
        ImportError::RotationAxis { index: 0 }
    );
    assert_eq!(err(r#"{"g": [0,0,-1], "nu": 0.7}"#), ImportError::PoissonRatio(0.7));
    assert_eq!(
        err(r#"{"g": [0,0,-1], "frame_num": -3}"#),
        ImportError::OutOfRange {
            key: "frame_num".into(),
            value: -3,
            min: 0,
            max: u32::MAX.into()
        }
    );
    assert_eq!(
        err(r#"{"g": [0,0,-1], "n_grid": 2.5}"#),
        ImportError::NotWhole { key: "n_grid".into(), value: 2.5 }
    );
    assert_eq!(
        err(r#"{"g": [0,0,-1], "additional_material_params": [{"point": [1,1,1]}]}"#),
        ImportError::RegionMissing { index: 0, key: "size" }
    );
    let e =
        err(r#"{"g": [0,0,-1], "boundary_conditions": [{"type": "cuboid", "point": [1,1,1]}]}"#);
    let missing = BoundaryProblem::Missing { kind: "cuboid".into(), key: "size" };
    assert_eq!(e, ImportError::Boundary { index: 0, problem: missing });
    assert_eq!(
        e.to_string(),
        "`boundary_conditions[0]`: cuboid needs `size`; add it to the condition"
    );
    let e = err(r#"{"g": [0,0,-1], "boundary_conditions": [{"type": "bounding_box"},
        {"type": "cuboid", "point": [1,1,"x"]}]}"#);
    assert!(
        matches!(&e, ImportError::WrongType { key, .. } if key == "boundary_conditions[1].point"),
        "{e}"
    );
    let e = err(r#"{"g": [0,0,-1], "boundary_conditions": [{"type": "spring"}]}"#);
    let unknown = BoundaryProblem::UnknownType("spring".into());
    assert_eq!(e, ImportError::Boundary { index: 0, problem: unknown });
    let e = err(r#"{"g": [0,0,-1], "particle_filling": {"n_grid": "big"}}"#);
    assert!(
        matches!(&e, ImportError::WrongType { key, found: Found::Text, .. } if key == "particle_filling.n_grid"),
        "{e}"
    );
    assert_eq!(
        err(
            r#"{"g": [0,0,-1], "default_camera_index": -1, "init_elevation": 1, "init_radius": 2}"#
        ),
        ImportError::OrbitMissing("init_azimuthm")
    );
    let empty = ModelListing { point_cloud_entries: vec!["other".into()], ..listing() };
    assert_eq!(
        convert(r#"{"g": [0,0,-1]}"#, "c.json", &empty),
        Err(ImportError::NoPointCloud { root: PathBuf::from("/data/ficus") })
    );
    let no_cams = ModelListing { cameras_json: None, ..listing() };
    assert!(matches!(
        convert(r#"{"g": [0,0,-1]}"#, "c.json", &no_cams),
        Err(ImportError::Cameras(CamerasProblem::Missing { index: 0, .. }))
    ));
    assert_eq!(
        err(r#"{"g": [0,0,-1], "default_camera_index": 5}"#),
        ImportError::Cameras(CamerasProblem::IndexTooLarge { index: 5, count: 2 })
    );
    let no_width =
        ModelListing { cameras_json: Some(r#"[{"height": 2, "fy": 1}]"#.into()), ..listing() };
    assert_eq!(
        convert(r#"{"g": [0,0,-1], "default_camera_index": -1}"#, "c.json", &no_width),
        Err(ImportError::Cameras(CamerasProblem::NoField("width")))
    );
    // Every one of them is bad input.
    assert_eq!(err("{}").exit(), Exit::BadInput);
}

#[test]
fn the_text_reads_back_as_the_spec_with_its_comments_in_place() {
    let imported = convert(CONFIG, "ficus_config.json", &listing()).unwrap();
    let text = imported.to_toml().unwrap();
    let mut want = imported.spec.clone();
    resolve::resolve(&mut want);
    assert_eq!(spec::parse(&text, "imported.toml").unwrap(), want, "{text}");

    // Notes after values, on their lines; comments above keys and tables, on the line before.
    let lines: Vec<&str> = text.lines().collect();
    let line = |start: &str| {
        let i = lines.iter().position(|l| l.starts_with(start));
        i.unwrap_or_else(|| panic!("no line starting with `{start}` in\n{text}"))
    };
    assert_eq!(lines[line("fps = ")], "fps = 25.0  # 1 / frame_dt: real time");
    assert_eq!(
        lines[line("up_axis = ")],
        r#"up_axis = "z"  # PhysGaussian turns the scene by `rotations` only"#
    );
    assert!(lines[line("rpic_damping = ")].ends_with("  # source -1: PIC"), "{text}");
    assert_eq!(
        lines[line("[scene.fill]") - 1],
        "# `smooth: true` in the source: physsplat has no constrained smoothing of the field."
    );
    assert_eq!(
        lines[line("[material]") - 1],
        "# In the source but not read by `metal`: friction_angle = 35."
    );
    assert_eq!(
        lines[line("normal = [-1.0") - 1],
        "# Axis flipped so that end_position lies beyond start_position."
    );
    assert_eq!(
        lines[line("rotations = ")],
        "rotations = [{ axis = 0, degrees = 90.0 }, { axis = 2, degrees = -30.0 }]"
    );
    // Keys the config has no counterpart for are left to physsplat's defaults.
    for key in ["builtin", "count", "seed", "margin", "cfl", "kinematics", "crf", "[render]"] {
        assert!(!lines.iter().any(|l| l.starts_with(key)), "`{key}` in\n{text}");
    }
    assert!(lines[0].starts_with("# Converted from the PhysGaussian config"));
    assert_eq!(lines[3], "");
    // Every comment is in the text once.
    for c in &imported.comments {
        for l in c.text.lines() {
            assert!(text.contains(&format!("# {l}")), "`{l}` is missing from\n{text}");
        }
    }
}

#[test]
fn the_official_configs_import_and_validate() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/physgaussian-configs");
    let entries = std::fs::read_dir(dir).unwrap();
    let mut names: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 6, "{names:?}");
    for path in names {
        let config = std::fs::read_to_string(&path).unwrap();
        let source = path.file_name().unwrap().to_string_lossy().into_owned();
        let imported = convert(&config, &source, &listing()).unwrap();
        let text = imported.to_toml().unwrap();
        let parsed =
            spec::parse(&text, &source).unwrap_or_else(|e| panic!("{source}: {e}\n{text}"));
        let mut want = imported.spec.clone();
        resolve::resolve(&mut want);
        assert_eq!(parsed, want, "{source}");
    }
}
