//! The `breadcrumb` command line's contracts, run against the built binary.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::process::{Command, Output};

use serde_json::Value;

fn breadcrumb(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_breadcrumb"))
        .args(args)
        .output()
        .expect("the breadcrumb binary runs")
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

#[test]
fn coverage_accepts_a_camera_file() {
    let cam = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../services/camera-model/cameras/flir_senko_land.yaml"
    );
    let (json, _) = ok_json(&[
        "coverage", "--marker", "0:0,0,0", "--at", "0,0,1", "--camera", cam,
    ]);
    assert!(json["fused"]["cstar"].as_f64().unwrap() > 0.9);
}

#[test]
fn coverage_radius_reports_the_radius() {
    let (json, _) = ok_json(&["coverage-radius", "--standoff", "1", "--certainty", "0.92"]);
    let r = f(&json["radius"]);
    assert!(r > 1.0 && r < 1.5, "{r}");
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
