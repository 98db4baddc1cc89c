//! The `breadcrumb` command line's contracts, run against the built binary.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::process::Output;

use breadcrumb_test_support::Sandbox;
use serde_json::Value;

/// Runs `breadcrumb ARGS` to its end, in a sandbox of its own (namespace, run directory): a
/// command that starts a graph cannot meet another one, and leaves nothing behind.
fn breadcrumb(args: &[&str]) -> Output {
    Sandbox::new("cli", "run").output(env!("CARGO_BIN_EXE_breadcrumb"), args)
}

/// Runs a command that must succeed; returns its JSON and its raw stdout.
fn ok_json(args: &[&str]) -> (Value, String) {
    let out = breadcrumb(args);
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (serde_json::from_str(&stdout).unwrap(), stdout)
}

/// Runs a command that must fail with `code`, one line on stderr mentioning `names`, and
/// nothing on stdout.
fn fails(args: &[&str], code: i32, names: &str) {
    let out = breadcrumb(args);
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(code), "{args:?}: {stderr}");
    assert_eq!(
        stderr.lines().count(),
        1,
        "{args:?}: one line, got {stderr:?}"
    );
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(
        stderr.contains(names),
        "{args:?}: {stderr:?} should name {names}"
    );
    assert!(out.stdout.is_empty(), "{args:?}: nothing on stdout");
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn walk_reproduces_the_paper_1d_example() {
    let (json, raw) = ok_json(&[
        "walk",
        "--marker=-0.1",
        "--marker=0.1",
        "--target",
        "0.7",
        "--model",
        "quadratic",
        "--threshold",
        "0.95",
    ]);
    // Keys in the contract's order.
    assert!(
        raw.starts_with(r#"{"hops":[{"marker":0,"from":[-0.1],"to":["#),
        "{raw}"
    );
    assert!(raw.trim_end().ends_with(r#""covered_by":[1]}"#), "{raw}");
    let hops = json["hops"].as_array().unwrap();
    assert_eq!(hops.len(), 2);
    assert_eq!(hops[0]["marker"], 0);
    assert_eq!(hops[1]["marker"], 1);
    assert!((f(&hops[0]["to"][0]) - 0.324).abs() <= 1e-3);
    assert!((f(&hops[1]["to"][0]) - 0.548).abs() <= 1e-3);
    assert!((f(&hops[1]["from"][0]) - 0.1).abs() < 1e-12);
}

#[test]
fn walk_in_two_and_three_dimensions() {
    let (json, _) = ok_json(&[
        "walk",
        "--marker=0,0",
        "--marker=0.4,0",
        "--target",
        "4,3",
        "--radius",
        "1.5",
    ]);
    let hops = json["hops"].as_array().unwrap();
    assert!(!hops.is_empty());
    let last = &hops.last().unwrap()["to"];
    let d = (f(&last[0]) - 4.0).hypot(f(&last[1]) - 3.0);
    assert!(d <= 1.5 + 1e-9, "the target is covered at the end: {d}");
    assert_eq!(last.as_array().unwrap().len(), 2);

    let (json, _) = ok_json(&[
        "walk",
        "--marker=0,0,0",
        "--marker=0.4,0,0",
        "--target",
        "0,3,0.8",
        "--radius",
        "1",
    ]);
    assert_eq!(json["hops"][0]["to"].as_array().unwrap().len(), 3);
    assert!(!json["covered_by"].as_array().unwrap().is_empty());
}

#[test]
fn coverage_contract() {
    let (json, raw) = ok_json(&[
        "coverage",
        "--marker",
        "3:0,0,0",
        "--marker",
        "5:0.4,0.4,0:30",
        "--marker",
        "9:30,0,0",
        "--at",
        "0,0,1",
        "--yaw",
        "15",
    ]);
    assert!(
        raw.starts_with(r#"{"markers":[{"id":3,"relative_position":["#),
        "{raw}"
    );
    let markers = json["markers"].as_array().unwrap();
    assert_eq!(markers.len(), 3);

    // Marker 3 straight below at 1 m: the depth axis is world z, so the world covariance's
    // largest entry is (z, z) and equals λmax.
    let m = &markers[0];
    assert_eq!(m["id"], 3);
    let rel: Vec<f64> = m["relative_position"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    assert!(rel[0].abs() < 1e-12 && rel[1].abs() < 1e-12 && (rel[2] - 1.0).abs() < 1e-12);
    let sigma = &m["sigma"];
    assert_eq!(sigma.as_array().unwrap().len(), 3);
    let lambda = f(&m["lambda_max"]);
    assert!((f(&sigma[2][2]) - lambda).abs() < 1e-15);
    for r in 0..3 {
        for c in 0..3 {
            assert!(
                (f(&sigma[r][c]) - f(&sigma[c][r])).abs() < 1e-18,
                "symmetric"
            );
        }
    }
    assert!(f(&m["cstar"]) > 0.99);

    // Marker 5 is seen off axis: its world covariance is the camera-frame Σ(p) rotated by the
    // attitude, so it is not the camera-frame matrix (whose largest entry would sit on the axis
    // along p) and its largest eigenvalue is still λmax.
    let s5 = &markers[1]["sigma"];
    let trace: f64 = (0..3).map(|k| f(&s5[k][k])).sum();
    assert!(f(&markers[1]["lambda_max"]) < trace);
    let rel5: Vec<f64> = markers[1]["relative_position"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    // yaw 15°: world (0.4, 0.4) below a camera at the origin is camera x = 0.4 cos 15° + 0.4 sin 15°.
    let (c, s) = (15_f64.to_radians().cos(), 15_f64.to_radians().sin());
    assert!((rel5[0] - (0.4 * c + 0.4 * s)).abs() < 1e-12, "{rel5:?}");
    assert!((rel5[1] - (0.4 * s - 0.4 * c)).abs() < 1e-12, "{rel5:?}");
    // Marker 9 (30 m away) is not seen, and says why.
    assert!(markers[2]["unusable"].is_string());
    assert!(markers[2]["sigma"].is_null());
    assert_eq!(f(&markers[2]["cstar"]), 0.0);

    // Fusing two markers beats either alone.
    let fused = &json["fused"];
    assert!(fused["sigma"].is_array());
    assert!(f(&fused["sigma"][2][2]) < f(&sigma[2][2]));
    assert!(f(&fused["cstar"]) >= f(&m["cstar"]));
}

#[test]
fn coverage_with_nothing_usable_has_no_fused_sigma() {
    let (json, _) = ok_json(&["coverage", "--marker", "0:0,0,2", "--at", "0,0,1"]);
    assert!(
        json["markers"][0]["unusable"]
            .as_str()
            .unwrap()
            .contains("behind the camera")
    );
    assert!(json["fused"]["sigma"].is_null());
    assert_eq!(f(&json["fused"]["cstar"]), 0.0);
}

const LAND_CAMERA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../services/camera-model/cameras/flir_senko_land.yaml"
);

#[test]
fn coverage_accepts_a_camera_file_with_the_first_principles_model() {
    let (json, _) = ok_json(&[
        "coverage",
        "--marker",
        "0:0,0,0",
        "--at",
        "0,0,1",
        "--first-principles",
        "--camera",
        LAND_CAMERA,
    ]);
    assert!(json["fused"]["cstar"].as_f64().unwrap() > 0.9);
    // A calibration is made for one camera, marker and σ: anything else is refused by name.
    let base = ["coverage", "--marker", "0:0,0,0", "--at", "0,0,1"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        base.iter().chain(extra.iter()).copied().collect()
    };
    fails(&with(&["--camera", LAND_CAMERA]), 2, "--camera");
    fails(
        &with(&["--pixel-noise", "0.3"]),
        2,
        "calibrated for 0.15 px",
    );
    fails(&with(&["--marker-size", "0.2"]), 2, "--marker-size");
    // The calibration's own values are accepted.
    ok_json(&with(&["--pixel-noise", "0.15", "--marker-size", "0.1143"]));
}

#[test]
fn coverage_uses_the_shipped_calibration_by_default() {
    let lambda = |extra: &[&str]| {
        let mut args = vec!["coverage", "--marker", "0:0,0,0", "--at", "0,0,1"];
        args.extend(extra);
        f(&ok_json(&args).0["markers"][0]["lambda_max"])
    };
    let calibrated = lambda(&[]);
    let shipped = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../services/noise/calibrations/flir_senko_tank.json"
    );
    assert_eq!(calibrated, lambda(&["--calibration", shipped]));
    // 1 m below, the simulated readings scatter by 6.1e-6 m² and are biased 2.5 mm short: their
    // second moment about the truth, which the calibration bounds, is 1.26e-5 m². The
    // first-principles model says 8.8e-6.
    assert!(calibrated > 1.26e-5 && calibrated < 2.5e-5, "{calibrated}");
    let analytic = lambda(&["--first-principles"]);
    assert!((analytic - 8.8e-6).abs() < 0.1e-6, "{analytic}");
}

#[test]
fn bad_calibration_files_are_refused_in_one_line() {
    let dir = std::env::temp_dir().join(format!("breadcrumb-cal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_owned()
    };
    let old = write(
        "old.json",
        r#"{"schema":"breadcrumb.noise-calibration.v0"}"#,
    );
    let broken = write("broken.json", "{\"schema\": ");
    let base = [
        "coverage",
        "--marker",
        "0:0,0,0",
        "--at",
        "0,0,1",
        "--calibration",
    ];
    fails(
        &[&base[..], &[old.as_str()]].concat(),
        2,
        "schema `breadcrumb.noise-calibration.v0`",
    );
    fails(&[&base[..], &[broken.as_str()]].concat(), 2, "broken.json");
    fails(
        &[&base[..], &["/nonexistent/c.json"]].concat(),
        2,
        "/nonexistent/c.json",
    );
    fails(&["calibration", "show", &old], 2, "schema");
    // A calibration whose domain reaches past its training grid would extrapolate: refused.
    let mut wide: Value =
        serde_json::from_str(breadcrumb_noise::calibration::SHIPPED_JSON).unwrap();
    wide["domain"]["depth_m"] = serde_json::json!([0.25, 50.0]);
    let wide = write("wide.json", &wide.to_string());
    fails(&[&base[..], &[wide.as_str()]].concat(), 2, "extrapolated");
    // Segments whose coefficient count wraps to 0, with no coefficients: refused by name, by
    // `calibration show` and by the noise service before it is ready.
    let mut wrap: Value =
        serde_json::from_str(breadcrumb_noise::calibration::SHIPPED_JSON).unwrap();
    wrap["lambda_max"]["spline"]["segments"] = serde_json::json!([4_194_301, 4_194_301, 1_048_573]);
    wrap["lambda_max"]["spline"]["coefficients"] = serde_json::json!([]);
    let wrap = write("wrap.json", &wrap.to_string());
    fails(
        &["calibration", "show", wrap.as_str()],
        2,
        "lambda_max.spline.segments",
    );
    let noise = std::process::Command::new(
        std::path::Path::new(env!("CARGO_BIN_EXE_breadcrumb")).with_file_name("breadcrumb-noise"),
    )
    .args(["--calibration", wrap.as_str()])
    .env(
        breadcrumb_interfaces::process::NAMESPACE_ENV,
        format!("test-cli-{}-wrap", std::process::id()),
    )
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&noise.stderr);
    assert_eq!(noise.status.code(), Some(1), "{stderr}");
    assert!(noise.stdout.is_empty(), "never ready");
    assert!(stderr.contains("lambda_max.spline.segments"), "{stderr}");
    // calibrate refuses unwritable destinations before it starts.
    let file = write("file.txt", "x");
    let dir_s = dir.to_str().unwrap();
    fails(
        &["calibrate", "--pixel-noise", "0.15", "--out", dir_s],
        2,
        "is a directory",
    );
    fails(
        &[
            "calibrate",
            "--pixel-noise",
            "0.15",
            "--out",
            "/nonexistent/c.json",
        ],
        2,
        "--out",
    );
    let out = dir.join("never.json");
    fails(
        &[
            "calibrate",
            "--pixel-noise",
            "0.15",
            "--out",
            out.to_str().unwrap(),
            "--report-dir",
            &file,
        ],
        2,
        "--report-dir",
    );
    assert!(!out.exists());
    fails(
        &[
            "coverage-radius",
            "--calibration",
            "x.json",
            "--first-principles",
        ],
        2,
        "--first-principles",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn calibration_show_prints_the_shipped_summary() {
    let (json, raw) = ok_json(&["calibration", "show"]);
    assert!(raw.starts_with(r#"{"conservative_fraction":"#), "{raw}");
    let keys: Vec<&String> = json.as_object().unwrap().keys().collect();
    assert_eq!(
        keys,
        [
            "conservative_fraction",
            "worst_shortfall",
            "direction_error_deg",
            "tightness_median",
            "seconds"
        ]
    );
    // The issue's targets, on the shipped calibration, and on the BlueROV2 camera's.
    let bluerov = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../services/noise/calibrations/bluerov2_1080p.json"
    );
    let (bluerov, _) = ok_json(&["calibration", "show", bluerov]);
    for json in [json, bluerov] {
        assert!(f(&json["conservative_fraction"]) >= 0.99, "{json}");
        assert!(f(&json["worst_shortfall"]) <= 0.034, "{json}");
        assert!(f(&json["direction_error_deg"]["p95"]) <= 4.0, "{json}");
        assert!(f(&json["tightness_median"]) <= 1.5, "{json}");
        assert!(f(&json["tightness_median"]) >= 1.0, "{json}");
    }
}

#[test]
fn simulate_noise_contract() {
    let args = [
        "simulate-noise",
        "--pixel-noise",
        "0.15",
        "--at",
        "0.3,-0.2,1",
        "--samples",
        "1000",
        "--seed",
        "4",
    ];
    let (json, raw) = ok_json(&args);
    assert!(
        raw.starts_with(r#"{"position":[0.3,-0.2,1.0],"mean":["#),
        "{raw}"
    );
    let keys: Vec<&String> = json.as_object().unwrap().keys().collect();
    assert_eq!(
        keys,
        [
            "position",
            "mean",
            "covariance",
            "eigenvalues",
            "largest_eigenvector",
            "angle_deg"
        ]
    );
    let e: Vec<f64> = json["eigenvalues"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    assert!(e[0] <= e[1] && e[1] <= e[2], "ascending: {e:?}");
    // Nearly rank one, along the line of sight, and of the size NOTES §7 gives at about 1 m.
    assert!(e[1] < e[2] / 10.0, "{e:?}");
    assert!(e[2] > 4e-6 && e[2] < 1.2e-5, "{e:?}");
    assert!(f(&json["angle_deg"]) < 4.0);
    let v: Vec<f64> = json["largest_eigenvector"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    let p = [0.3, -0.2, 1.0];
    let cos =
        (v[0] * p[0] + v[1] * p[1] + v[2] * p[2]) / (p.iter().map(|x| x * x).sum::<f64>()).sqrt();
    assert!((cos.acos().to_degrees() - f(&json["angle_deg"])).abs() < 1e-6);
    // Seeded: the same command gives the same numbers, another seed others.
    assert_eq!(ok_json(&args).1, raw);
    let mut other = args;
    other[8] = "5";
    assert_ne!(ok_json(&other).1, raw);
    // The covariance's trace is the eigenvalues' sum.
    let c = &json["covariance"];
    let trace = f(&c[0][0]) + f(&c[1][1]) + f(&c[2][2]);
    assert!((trace - e.iter().sum::<f64>()).abs() < 1e-12);
}

#[test]
fn bad_simulate_noise_input_names_the_problem() {
    let base = ["simulate-noise", "--samples", "100"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        base.iter().chain(extra.iter()).copied().collect()
    };
    fails(
        &with(&["--pixel-noise", "0", "--at", "0,0,1"]),
        2,
        "--pixel-noise",
    );
    fails(
        &with(&["--pixel-noise", "-1", "--at", "0,0,1"]),
        2,
        "--pixel-noise",
    );
    fails(&with(&["--at", "0,0,1"]), 2, "--pixel-noise");
    fails(
        &with(&["--pixel-noise", "0.15", "--at", "0,0,-1"]),
        2,
        "behind the camera",
    );
    fails(
        &with(&["--pixel-noise", "0.15", "--at", "0,0,0"]),
        2,
        "--at",
    );
    fails(
        &with(&["--pixel-noise", "0.15", "--at", "0,1.5,0.25"]),
        1,
        "outside the 1440 x 1080 image",
    );
    fails(
        &[
            "simulate-noise",
            "--pixel-noise",
            "0.15",
            "--at",
            "0,0,1",
            "--samples",
            "1",
        ],
        2,
        "--samples",
    );
    let dir = std::env::temp_dir().join(format!("breadcrumb-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("inconsistent.yaml");
    // A principal point outside the image: an inconsistent calibration.
    std::fs::write(
        &bad,
        "image_width: 100\nimage_height: 100\nintrinsic_coeffs:\n- [50,0,500,0,50,50,0,0,1]\ndistortion_coeffs:\n- [0,0,0,0]\n",
    )
    .unwrap();
    let bad = bad.to_str().unwrap().to_owned();
    fails(
        &[
            "simulate-noise",
            "--pixel-noise",
            "0.15",
            "--at",
            "0,0,1",
            "--samples",
            "10",
            "--camera",
            &bad,
        ],
        2,
        "principal point",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn coverage_radius_reports_the_radius() {
    // With the shipped calibration one marker still gives 0.92 at the edge of the calibrated
    // domain (1.5 m sideways), so the domain is what limits the radius.
    let (json, _) = ok_json(&["coverage-radius", "--standoff", "1", "--certainty", "0.92"]);
    let r = f(&json["radius"]);
    assert!((r - 1.5).abs() < 1e-6, "{r}");
    assert_eq!(json["limited_by"], "domain");
    let (json, _) = ok_json(&["coverage-radius", "--standoff", "1.5"]);
    assert!(f(&json["radius"]) < 1.2);
    assert_eq!(json["limited_by"], "certainty");
    let (json, _) = ok_json(&["coverage-radius", "--standoff", "0.3"]);
    assert_eq!(json["limited_by"], "view");
    let (json, _) = ok_json(&["coverage-radius", "--first-principles"]);
    assert!((f(&json["radius"]) - 1.43607).abs() < 1e-4);
    fails(
        &["coverage-radius", "--standoff", "2"],
        1,
        "below the required",
    );
}

#[test]
fn bad_walk_input_names_the_argument() {
    let base = ["walk", "--marker=0", "--marker=0.1"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        base.iter().chain(extra.iter()).copied().collect()
    };
    fails(&with(&["--target", "abc", "--radius", "1"]), 2, "--target");
    fails(&with(&["--target", "nan", "--radius", "1"]), 2, "--target");
    fails(
        &with(&["--target", "1,2,3,4", "--radius", "1"]),
        2,
        "--target",
    );
    fails(&with(&["--target", "1,2", "--radius", "1"]), 2, "--marker");
    fails(&with(&["--target", "1"]), 2, "--radius");
    fails(&with(&["--target", "1", "--radius", "-1"]), 2, "--radius");
    fails(&with(&["--target", "1", "--radius", "0"]), 2, "--radius");
    fails(
        &with(&[
            "--target",
            "1",
            "--radius",
            "1",
            "--model",
            "quadratic",
            "--threshold",
            "0.9",
        ]),
        2,
        "--radius",
    );
    fails(
        &with(&["--target", "1", "--model", "quadratic"]),
        2,
        "--threshold",
    );
    fails(
        &with(&["--target", "1", "--model", "cubic", "--threshold", "0.9"]),
        2,
        "--model",
    );
    fails(
        &with(&[
            "--target",
            "1",
            "--model",
            "quadratic",
            "--threshold",
            "1.5",
        ]),
        2,
        "--threshold",
    );
    fails(
        &with(&["--target", "1", "--threshold", "0.9"]),
        2,
        "--model",
    );
    fails(&["walk", "--target", "1", "--radius", "1"], 2, "--marker");
    // Durations are checked before anything starts (`inf` panicked after the graph started).
    for bad in ["inf", "NaN", "0", "-5", "1e9"] {
        fails(&["demo", "--timeout", bad], 2, "--timeout");
        fails(&["localize", "--seconds", bad], 2, "--seconds");
    }
    fails(
        &["walk", "--marker=x", "--target", "1", "--radius", "1"],
        2,
        "--marker",
    );
    fails(&["walk", "--marker=0", "--radius", "1"], 2, "--target");
    fails(
        &with(&["--target", "1", "--radius", "1", "--max-hops", "-3"]),
        2,
        "--max-hops",
    );
    // Near u64::MAX it allocated until the allocator aborted: bounded.
    fails(
        &with(&[
            "--target",
            "1",
            "--radius",
            "1",
            "--max-hops",
            "18446744073709551615",
        ]),
        2,
        "--max-hops",
    );
    fails(
        &with(&["--target", "1e300", "--radius", "1"]),
        2,
        "--target",
    );
    // Well-formed but impossible: the work fails, status 1.
    fails(
        &["walk", "--marker=0", "--target", "5", "--radius", "1"],
        1,
        "stranded",
    );
    fails(
        &[
            "walk",
            "--marker=0",
            "--marker=3",
            "--target",
            "5",
            "--radius",
            "1",
        ],
        1,
        "stranded",
    );
}

#[test]
fn bad_coverage_input_names_the_argument() {
    let ok_marker = ["coverage", "--marker", "0:0,0,0"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        ok_marker.iter().chain(extra.iter()).copied().collect()
    };
    fails(
        &["coverage", "--marker", "0:0,0", "--at", "0,0,1"],
        2,
        "--marker",
    );
    fails(
        &["coverage", "--marker", "a:0,0,0", "--at", "0,0,1"],
        2,
        "--marker",
    );
    fails(
        &["coverage", "--marker", "0:0,0,0:x", "--at", "0,0,1"],
        2,
        "--marker",
    );
    fails(&["coverage", "--at", "0,0,1"], 2, "--marker");
    fails(
        &with(&["--marker", "0:1,0,0", "--at", "0,0,1"]),
        2,
        "--marker",
    );
    fails(&with(&[]), 2, "--at");
    fails(&with(&["--at", "0,0"]), 2, "--at");
    fails(&with(&["--at", "0,0,1", "--yaw", "north"]), 2, "--yaw");
    fails(
        &with(&["--at", "0,0,1", "--camera", "/nonexistent/cam.yaml"]),
        2,
        "--camera",
    );
    fails(
        &with(&["--at", "0,0,1", "--pixel-noise", "0"]),
        2,
        "--pixel-noise",
    );
    fails(
        &with(&["--at", "0,0,1", "--pixel-noise", "-0.1"]),
        2,
        "--pixel-noise",
    );
    fails(
        &with(&["--at", "0,0,1", "--marker-size", "nan"]),
        2,
        "--marker-size",
    );
    fails(&with(&["--at", "0,0,1", "--alpha", "0"]), 2, "--alpha");
    fails(&with(&["--at", "0,nan,1"]), 2, "--at");
    fails(&with(&["--at", "0,0,1", "--yaw", "inf"]), 2, "--yaw");
    fails(&with(&["--at", "1e308,0,1"]), 2, "--at");
    fails(
        &with(&["--at", "0,0,1", "--marker-size", "1e308"]),
        2,
        "--marker-size",
    );
    fails(
        &with(&["--marker", "1:0,0,0", "--at", "0,0,1"]),
        2,
        "same position",
    );
    fails(&["coverage-radius", "--standoff", "-1"], 2, "--standoff");
    fails(&["coverage-radius", "--certainty", "1"], 2, "--certainty");
    fails(&["coverage-radius", "--alpha", "x"], 2, "--alpha");

    let dir = std::env::temp_dir().join(format!("breadcrumb-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.yaml");
    std::fs::write(&bad, "image_width: 1440\nimage_height: 1080\n").unwrap();
    let bad = bad.to_str().unwrap().to_owned();
    let out = breadcrumb(&[
        "coverage", "--marker", "0:0,0,0", "--at", "0,0,1", "--camera", &bad,
    ]);
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr.contains("--camera") && stderr.contains("intrinsic_coeffs"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unknown_subcommands_are_refused_in_one_line() {
    fails(&["fly"], 2, "fly");
    fails(&[], 2, "subcommand");
    fails(&["calibration"], 2, "calibration");
}

#[test]
fn pretty_output_is_the_same_json() {
    let args = [
        "coverage",
        "--marker",
        "0:0,0,0",
        "--marker",
        "1:0.4,0,0",
        "--at",
        "0.2,0,1",
    ];
    let (plain, _) = ok_json(&args);
    let mut pretty_args = vec!["--pretty"];
    pretty_args.extend(args);
    let (pretty, raw) = ok_json(&pretty_args);
    assert_eq!(plain, pretty);
    assert!(raw.lines().count() > 10, "indented");
}

/// Regenerates the calibration with few samples and checks the shipped one against it: same
/// camera, marker, σ and grids, and the same fitted λ*(p) and λs(p) within the small run's
/// sampling noise. A change to the simulator, the camera model or the fit that would change the
/// shipped file fails here until the file is regenerated. (Measured margins at 40 samples: λ*
/// median 0.03, p95 0.07; λs median 0.05, p95 0.12, in |log ratio|; a 10 % change of σ alone
/// would move λ* by 0.19.)
#[test]
fn calibrate_regenerates_the_shipped_calibration() {
    regenerates(None, &breadcrumb_noise::Calibration::shipped(), 4000);
}

/// The same for the BlueROV2 camera's (a pinhole lens: most of the box is outside its view, so
/// fewer cases).
#[test]
fn calibrate_regenerates_the_shipped_bluerov2_calibration() {
    let camera = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../services/camera-model/cameras/bluerov2_1080p.yaml"
    );
    let bluerov = breadcrumb_camera_model::Camera::from_file(std::path::Path::new(camera)).unwrap();
    let shipped = breadcrumb_noise::Calibration::shipped_for(&bluerov).unwrap();
    assert_eq!(shipped.camera_name, "bluerov2_1080p.yaml");
    regenerates(Some(camera), &shipped, 1000);
}

/// `calibrate` (at 40 samples, with `camera` if given) against `shipped`: same settings, fits
/// that agree within the small run's noise, a report of more than `cases` test cases.
fn regenerates(camera: Option<&str>, shipped: &breadcrumb_noise::Calibration, cases: usize) {
    use breadcrumb_noise::Calibration;
    use nalgebra::Vector3;

    let dir = std::env::temp_dir().join(format!(
        "breadcrumb-calibrate-{}-{}",
        std::process::id(),
        shipped.camera_name
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("small.json");
    let report = dir.join("report");
    let mut args = vec![
        "calibrate",
        "--pixel-noise",
        "0.15",
        "--samples",
        "40",
        "--out",
        out.to_str().unwrap(),
        "--report-dir",
        report.to_str().unwrap(),
    ];
    if let Some(c) = camera {
        args.extend(["--camera", c]);
    }
    let (json, _) = ok_json(&args);
    assert!(
        json["conservative_fraction"].as_f64().unwrap() > 0.9,
        "{json}"
    );
    let small = Calibration::from_file(&out).unwrap();
    assert_eq!(small.schema, shipped.schema);
    assert_eq!(small.camera, shipped.camera);
    assert_eq!(
        (small.marker_side_m, small.pixel_noise_px, small.alpha_m),
        (
            shipped.marker_side_m,
            shipped.pixel_noise_px,
            shipped.alpha_m
        )
    );
    assert_eq!(
        (small.training_grid, small.test_grid),
        (shipped.training_grid, shipped.test_grid)
    );
    assert_eq!(small.training_excluded, shipped.training_excluded);
    assert_eq!(shipped.samples, 1000);
    assert!(
        shipped.command_line.starts_with("breadcrumb calibrate ")
            && shipped.command_line.contains("--pixel-noise 0.15 "),
        "{}",
        shipped.command_line
    );
    assert!(small.command_line.contains("--samples 40"));

    let (a, b) = (small.predictor(), shipped.predictor());
    let mut large = Vec::new();
    let mut small_ev = Vec::new();
    for p in shipped.test_grid.positions() {
        if shipped
            .marker_view()
            .flat_marker_px(&p, shipped.marker_side_m, 0.0)
            .is_err()
        {
            continue;
        }
        let (x, y) = (a.fitted_m2(&p), b.fitted_m2(&p));
        large.push((x.large_m2 / y.large_m2).ln().abs());
        small_ev.push((x.small_m2 / y.small_m2).ln().abs());
    }
    let pct = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    let (m, p95) = (pct(&mut large, 0.5), pct(&mut large, 0.95));
    assert!(
        m < 0.06 && p95 < 0.15,
        "λ* fits differ: median {m}, p95 {p95} (log ratio)"
    );
    let (m, p95) = (pct(&mut small_ev, 0.5), pct(&mut small_ev, 0.95));
    assert!(
        m < 0.09 && p95 < 0.25,
        "λs fits differ: median {m}, p95 {p95} (log ratio)"
    );
    let below = Vector3::new(0.0, 0.0, 1.0);
    assert!(a.fitted_m2(&below).large_m2 > 0.0);
    // The safety factors agree within the small run's noise (its held-out ratios spread wider,
    // so its factors are larger).
    for (x, y) in [
        (&small.lambda_max, &shipped.lambda_max),
        (&small.lambda_small, &shipped.lambda_small),
    ] {
        assert!(y.safety_factor >= 1.05 && y.safety_factor <= x.safety_factor * 1.05);
        assert_eq!(x.safety_bands.len(), y.safety_bands.len());
    }

    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("validation.json")).unwrap())
            .unwrap();
    assert!(summary["cases"].as_array().unwrap().len() > cases);
    for svg in ["lambda_depth.svg", "lambda_lateral.svg", "directions.svg"] {
        let text = std::fs::read_to_string(report.join(svg)).unwrap();
        assert!(
            text.starts_with("<svg") && text.trim_end().ends_with("</svg>"),
            "{svg}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The shipped calibration's validation figures belong to the shipped predictor and to the
/// simulator as it is: the report's test cases are the predictor's own predictions, a sample of
/// them re-simulated with the recorded seed gives the recorded measurements, and the figures are
/// what those cases give.
#[test]
fn shipped_validation_is_reproducible() {
    use breadcrumb_noise::{Calibration, NoiseModel};
    use breadcrumb_noise_calibration::Simulator;
    use breadcrumb_noise_calibration::calibrate::TEST_STREAMS;
    use nalgebra::Vector3;

    let shipped = Calibration::shipped();
    let report = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/calibration/validation.json"
    );
    let report: Value = serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap();
    let cases = report["cases"].as_array().unwrap();
    assert_eq!(cases.len(), shipped.validation.test_positions);
    let model = NoiseModel::new(shipped.predictor());
    let position = |c: &Value| {
        Vector3::new(
            f(&c["position"][0]),
            f(&c["position"][1]),
            f(&c["position"][2]),
        )
    };
    let mut conservative = 0;
    let mut tightness = Vec::new();
    for c in cases {
        let predicted = model.covariance(&position(c)).unwrap().lambda_max_m2;
        let recorded = f(&c["predicted_lambda_m2"]);
        assert!((predicted / recorded - 1.0).abs() < 1e-12, "{c}");
        if f(&c["predicted_cstar"]) <= f(&c["measured_cstar"]) {
            conservative += 1;
        }
        tightness.push(recorded / f(&c["measured_lambda_m2"]));
    }
    let v = &shipped.validation;
    assert!((f64::from(conservative) / cases.len() as f64 - v.conservative_fraction).abs() < 1e-12);
    tightness.sort_by(f64::total_cmp);
    let mid = (tightness.len() - 1) as f64 / 2.0;
    let median = 0.5 * (tightness[mid.floor() as usize] + tightness[mid.ceil() as usize]);
    assert!(
        (median - v.tightness_median).abs() < 1e-12,
        "{median} vs {}",
        v.tightness_median
    );

    let sim = Simulator::new(
        shipped.camera.clone(),
        shipped.marker_side_m,
        shipped.pixel_noise_px,
    )
    .unwrap();
    let grid = shipped.test_grid.positions();
    for c in cases.iter().step_by(cases.len() / 8) {
        let p = position(c);
        let index = grid.iter().position(|g| (g - p).norm() < 1e-12).unwrap();
        let again = sim
            .simulate(
                &grid[index],
                0.0,
                shipped.samples,
                shipped.seed ^ TEST_STREAMS,
                index as u64,
            )
            .unwrap();
        let measured = again.stats().unwrap().eigenvalues[2];
        assert!(
            (measured / f(&c["measured_lambda_m2"]) - 1.0).abs() < 1e-12,
            "{c}"
        );
    }
}

#[test]
fn structure_loads_validates_and_summarizes() {
    let (json, raw) = ok_json(&["structure", "--structure", "pyramid:30,24,18"]);
    assert!(
        raw.starts_with(r#"{"structure":"pyramid:30,24,18","cell_size":0.4,"blocks":1800,"#),
        "{raw}"
    );
    let layers: Vec<u64> = json["layers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["blocks"].as_u64().unwrap())
        .collect();
    assert_eq!(layers, [900, 576, 324]);
    assert_eq!(json["markers"].as_array().unwrap().len(), 3);
    let pallet = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../services/planner/structures/pallet4.json"
    );
    let (json, _) = ok_json(&["structure", "--structure", pallet, "--markers", "4"]);
    assert_eq!(json["blocks"], 4);
    assert_eq!(json["markers"][0], serde_json::json!([18, 12, 0]));
    fails(
        &["structure", "--structure", pallet, "--markers", "5"],
        2,
        "4 marker start slots for 5 markers",
    );
    fails(&["structure", "--structure", "pyramid:6,8"], 2, "overhang");
    fails(
        &["structure", "--structure", "/nonexistent/s.json"],
        2,
        "/nonexistent/s.json",
    );
    let dir = std::env::temp_dir().join(format!("breadcrumb-structure-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let split = dir.join("split.json");
    std::fs::write(
        &split,
        r#"{"cell_side_length":0.4,"structure":[{"x":0,"y":0,"z":0,"block_type":"normal"},{"x":4,"y":0,"z":0,"block_type":"normal"}]}"#,
    )
    .unwrap();
    // A layer in two parts is a structure like any other (the planner walks between them).
    let out = breadcrumb(&["structure", "--structure", split.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn plan_check_and_sweep_end_to_end() {
    let dir = std::env::temp_dir().join(format!("breadcrumb-plan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan = dir.join("plan.json");
    let svg = dir.join("plan.svg");
    let (summary, _) = ok_json(&[
        "plan",
        "--structure",
        "pyramid:10,8,6",
        "--markers",
        "3",
        "--radius",
        "1.5",
        "--out",
        plan.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(summary["blocks"], 200);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // The file has the issue's shape and replays under every invariant.
    let text = std::fs::read_to_string(&plan).unwrap();
    let file: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(file["schema"], "breadcrumb.plan.v1");
    assert_eq!(file["cell_size"], 0.4);
    assert_eq!(file["coverage_radius"], 1.5);
    assert_eq!(file["slots"].as_array().unwrap().len(), 200);
    // Both kinds of action, with their fields (the plan may start with either: the markers can
    // start in reach of the first cluster).
    let actions = file["actions"].as_array().unwrap();
    let first_move = actions.iter().find(|a| a["kind"] == "move_marker").unwrap();
    assert!(
        first_move["marker"].is_u64()
            && first_move["from"].is_array()
            && first_move["to"].is_array()
    );
    assert!(
        actions
            .iter()
            .any(|a| a["kind"] == "place_block" && a["slot"].is_array())
    );
    breadcrumb_planner::Plan::from_json_str(&text, "plan.json")
        .and_then(|p| p.validate())
        .unwrap();

    let (report, _) = ok_json(&["check", plan.to_str().unwrap()]);
    for key in [
        "steps",
        "block_placements",
        "marker_moves",
        "p_success",
        "min_certainty",
        "steps_with_two_markers_visible",
        "infeasible_steps",
    ] {
        assert!(report.get(key).is_some(), "check prints {key}");
    }
    assert_eq!(report["block_placements"], 200);
    assert_eq!(report["steps"], summary["steps"]);
    let p = report["p_success"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&p));
    // An infeasible step makes P(success) zero, and is named with why.
    if let Some(first) = report["infeasible_steps"].as_array().unwrap().first() {
        assert_eq!(p, 0.0);
        assert!(
            first["why"].as_str().unwrap().contains("no marker in view"),
            "{first}"
        );
    }

    // Table I on the 200-block pyramid: fewer steps as r grows, and occlusion (hidden lines of
    // sight) counted.
    let (rows, _) = ok_json(&[
        "sweep",
        "--structure",
        "pyramid:10,8,6",
        "--markers",
        "3",
        "--radius",
        "1.0,1.5,2.0,2.5",
        "--json",
    ]);
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    let steps: Vec<u64> = rows.iter().map(|r| r["steps"].as_u64().unwrap()).collect();
    let ps: Vec<f64> = rows
        .iter()
        .map(|r| r["p_success"].as_f64().unwrap())
        .collect();
    assert!(steps.windows(2).all(|w| w[1] < w[0]), "{steps:?}");
    // The planner plans for certainty: at least the paper's Table I at every r (0.99 / 0.96 /
    // 0.82 / 0, here 0.6 at r = 2.5), in no more steps than the distance-based plans had
    // (488 / 338 / 288 / 270).
    for ((p, want), (n, most)) in ps
        .iter()
        .zip([0.99, 0.96, 0.82, 0.6])
        .zip(steps.iter().zip([488, 338, 288, 270]))
    {
        assert!(*p >= want && *n <= most, "{ps:?} {steps:?}");
    }
    assert!(ps[0] > 0.5, "r = 1 is feasible: {ps:?}");
    // The gait and the step-up keep a covering marker in sight: no blind step at any radius.
    for r in rows {
        assert_eq!(r["infeasible_steps"], 0, "{r}");
        assert!(r["p_success"].as_f64().unwrap() > 0.0, "{r}");
    }
    assert!(
        rows.iter()
            .all(|r| r["occluded_sightlines"].as_u64().unwrap() > 0)
    );
    let md = breadcrumb(&[
        "sweep",
        "--structure",
        "pyramid:10,8,6",
        "--radius",
        "1.0,2.5",
    ]);
    let md = String::from_utf8(md.stdout).unwrap();
    assert!(md.contains("| r (m) | P(success) | steps |"), "{md}");

    // Every step's certainty on request; their product is P(success).
    let (steps, _) = ok_json(&["check", plan.to_str().unwrap(), "--per-step"]);
    let per_step = steps["per_step"].as_array().unwrap();
    assert_eq!(per_step.len() as u64, summary["steps"].as_u64().unwrap());
    let product: f64 = per_step.iter().map(|s| f(&s["certainty"])).product();
    assert!(
        (product - p).abs() <= 1e-9 * p.max(1e-300),
        "{product} vs {p}"
    );

    // --refine: the same plan file, plus what the cone program found beside it.
    let refined = dir.join("refined.json");
    let (summary, _) = ok_json(&[
        "plan",
        "--structure",
        "pyramid:10,8,6",
        "--markers",
        "3",
        "--radius",
        "1.5",
        "--refine",
        "--out",
        refined.to_str().unwrap(),
    ]);
    let gain = &summary["refine"];
    assert!(gain["clusters_refined"].as_u64().unwrap() > 0, "{gain}");
    let wd = &gain["worst_distance_m"];
    assert!(
        f(&wd["refined"]["max"]) <= f(&wd["farthest_point"]["max"]),
        "{gain}"
    );
    assert!(
        f(&wd["refined"]["mean"]) < f(&wd["farthest_point"]["mean"]),
        "{gain}"
    );
    assert!(f(&wd["stations"]["max"]) > 0.0, "{gain}");
    assert_eq!(
        std::fs::read_to_string(&refined).unwrap(),
        std::fs::read_to_string(&plan).unwrap(),
        "--refine changed the plan"
    );
    let text = std::fs::read_to_string(&refined).unwrap();
    breadcrumb_planner::Plan::from_json_str(&text, "refined.json")
        .and_then(|p| p.validate())
        .unwrap();

    // Bad plan files are refused by name.
    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"{"schema":"breadcrumb.plan.v0"}"#).unwrap();
    fails(&["check", bad.to_str().unwrap()], 2, "breadcrumb.plan.v0");
    let mut broken: Value = file.clone();
    let first_move = broken["actions"]
        .as_array()
        .unwrap()
        .iter()
        .position(|a| a["kind"] == "move_marker")
        .unwrap();
    broken["actions"][first_move]["from"] = serde_json::json!([40, 40, 0]);
    std::fs::write(&bad, broken.to_string()).unwrap();
    fails(
        &["check", bad.to_str().unwrap()],
        1,
        &format!("action {first_move}"),
    );
    let mut broken: Value = file;
    broken["cell_size"] = serde_json::json!("wide");
    std::fs::write(&bad, broken.to_string()).unwrap();
    fails(&["check", bad.to_str().unwrap()], 2, "cell_size");
    fails(
        &[
            "plan",
            "--structure",
            "pyramid:10,8,6",
            "--radius",
            "0.2",
            "--out",
            plan.to_str().unwrap(),
        ],
        1,
        "smaller than the cell",
    );
    fails(
        &[
            "plan",
            "--structure",
            "pyramid:10,8,6",
            "--radius",
            "nan",
            "--out",
            plan.to_str().unwrap(),
        ],
        2,
        "--radius",
    );
    fails(
        &[
            "plan",
            "--structure",
            "pyramid:10,8,6",
            "--radius",
            "1.5",
            "--out",
            "/nonexistent/p.json",
        ],
        2,
        "--out",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_bench_input_is_refused_before_anything_is_measured() {
    fails(&["bench", "--cpu-latency", "soon"], 2, "--cpu-latency");
    fails(&["bench", "--cpu-latency=-1"], 2, "--cpu-latency");
    fails(
        &["bench", "--cpu-latency", "3000000000"],
        2,
        "at most 2147483647",
    );
    fails(
        &["bench", "--cpu-latency", "5000000000"],
        2,
        "--cpu-latency",
    );
    fails(
        &["bench", "--quick", "--svg", "/nonexistent/dir/hops.svg"],
        2,
        "--svg",
    );
}

#[test]
fn topics_lists_the_registry_and_the_readme_table_follows_it() {
    let (topics, _) = ok_json(&["topics"]);
    let topics = topics.as_array().unwrap();
    assert!(topics.len() >= 15, "{topics:?}");
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md")).unwrap();
    for t in topics {
        let name = t["name"].as_str().unwrap();
        let type_name = t["type_name"].as_str().unwrap();
        assert!(type_name.contains("breadcrumb."), "{t}");
        assert!(t.get("qos").is_some() && t.get("kind").is_some(), "{t}");
        assert!(
            readme.contains(&format!("| `{name}` |")),
            "README's Interfaces table lacks {name}"
        );
    }
}

#[test]
fn topics_gives_each_payloads_field_layout_from_the_compiler() {
    let (topics, _) = ok_json(&["topics"]);
    let pose = topics
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "fusion/pose")
        .expect("fusion/pose is registered");
    let layout = &pose["layouts"][0];
    assert_eq!(layout["kind"], "struct", "{layout}");
    assert_eq!(layout["type_name"], "breadcrumb.PoseEstimate.v2");
    assert_eq!(
        layout["size"].as_u64().unwrap() as usize,
        size_of::<breadcrumb_interfaces::PoseEstimate>()
    );
    let field = |name: &str| {
        layout["fields"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["name"] == name)
            .unwrap_or_else(|| panic!("no field {name} in {layout}"))
            .clone()
    };
    let position = field("position_world_m");
    assert_eq!(
        position["offset"].as_u64().unwrap() as usize,
        core::mem::offset_of!(breadcrumb_interfaces::PoseEstimate, position_world_m)
    );
    assert_eq!(position["unit"], "m");
    assert_eq!(position["type"]["kind"], "array");
    assert_eq!(position["type"]["len"], 3);
    assert_eq!(position["type"]["element"]["name"], "f64");
    let ids = field("marker_ids");
    assert_eq!(ids["type"]["kind"], "vec");
    assert_eq!(
        ids["type"]["capacity"],
        breadcrumb_interfaces::MAX_OBSERVATIONS
    );
    let status = field("status");
    assert_eq!(status["type"]["kind"], "enum");
    assert_eq!(status["type"]["variants"][0]["name"], "Ok");
}

#[test]
fn check_of_a_plan_with_an_infeasible_step_gives_p_zero_and_exit_1() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.json");
    let plan_s = plan.to_str().unwrap();
    let planned = breadcrumb(&[
        "plan",
        "--structure",
        "pyramid:3,1",
        "--markers",
        "3",
        "--radius",
        "1.5",
        "--out",
        plan_s,
    ]);
    assert!(planned.status.success(), "{planned:?}");
    let (report, _) = ok_json(&["check", plan_s]);
    assert_eq!(report["infeasible_steps"].as_array().unwrap().len(), 0);
    // The same plan judged with a coverage radius its markers do not meet: every step is
    // infeasible. Before, P(success) was the markers' 0.9999 and the exit 0.
    let mut tight: Value = serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    tight["coverage_radius"] = serde_json::json!(0.3);
    let tight_path = dir.path().join("tight.json");
    std::fs::write(&tight_path, tight.to_string()).unwrap();
    let out = breadcrumb(&["check", tight_path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("infeasible") && stderr.contains("step 0"),
        "{stderr}"
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["p_success"], 0.0);
    assert_eq!(report["min_certainty"], 0.0);
    assert!(!report["infeasible_steps"].as_array().unwrap().is_empty());
}

#[test]
fn a_namespace_too_long_for_the_system_is_a_usage_error() {
    let long = "n".repeat(300);
    for cmd in [
        &["status", "--namespace", long.as_str()][..],
        &["demo", "--namespace", long.as_str()][..],
        &["localize", "--namespace", long.as_str()][..],
    ] {
        fails(cmd, 2, "at most 100 characters");
    }
}
