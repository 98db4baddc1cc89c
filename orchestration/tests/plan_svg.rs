//! `breadcrumb plan --svg`, `breadcrumb check --svg` and `breadcrumb plan --strict`, run against
//! the built binary.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Output};

use breadcrumb_planner::Plan;
use breadcrumb_planner::plan::describe;
use serde_json::Value;

fn breadcrumb(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_breadcrumb"))
        .args(args)
        .output()
        .expect("the breadcrumb binary runs")
}

/// Runs a command that must succeed; returns its JSON.
fn ok_json(args: &[&str]) -> Value {
    let out = breadcrumb(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `plan` of `structure` (3 markers, r = 1.5), with `extra` arguments.
fn plan_of(structure: &str, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "plan",
        "--structure",
        structure,
        "--markers",
        "3",
        "--radius",
        "1.5",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    breadcrumb(&args)
}

fn ok_plan(out: &Path, extra: &[&str]) -> Value {
    ok_plan_of("pyramid:5,3,1", out, extra)
}

fn ok_plan_of(structure: &str, out: &Path, extra: &[&str]) -> Value {
    let o = plan_of(structure, out, extra);
    assert!(
        o.status.success(),
        "plan {extra:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Every step's certainty, as `check --per-step` predicts it.
fn per_step(plan: &Path, extra: &[&str]) -> (Value, Vec<f64>) {
    let mut args = vec!["check", s(plan), "--per-step"];
    args.extend_from_slice(extra);
    let report = ok_json(&args);
    let c = report["per_step"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["certainty"].as_f64().unwrap())
        .collect();
    (report, c)
}

/// What a drawing says of a step.
#[derive(Debug)]
struct Drawn {
    step: usize,
    kind: String,
    certainty: f64,
    worst: Option<usize>,
}

/// What a drawing holds: its steps, its worst-step labels (step, rank, text), its legend's text,
/// and how many tours it draws.
struct Drawing {
    steps: Vec<Drawn>,
    labels: Vec<(usize, usize, String)>,
    legend: Option<String>,
    tours: usize,
}

fn has_class(n: &roxmltree::Node<'_, '_>, class: &str) -> bool {
    n.attribute("class")
        .is_some_and(|c| c.split_whitespace().any(|c| c == class))
}

fn text_of(n: &roxmltree::Node<'_, '_>) -> String {
    n.descendants()
        .filter(roxmltree::Node::is_text)
        .filter(|t| t.parent().is_none_or(|p| p.tag_name().name() != "title"))
        .filter_map(|t| t.text())
        .collect::<Vec<_>>()
        .join(" ")
}

fn read_svg(path: &Path) -> Drawing {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    let mut steps = Vec::new();
    let mut labels = Vec::new();
    let mut legend = None;
    let mut tours = 0;
    for n in doc.descendants().filter(roxmltree::Node::is_element) {
        if let Some(step) = n.attribute("data-step") {
            steps.push(Drawn {
                step: step.parse().unwrap(),
                kind: n.attribute("data-kind").unwrap().to_owned(),
                certainty: n.attribute("data-certainty").unwrap().parse().unwrap(),
                worst: n.attribute("data-worst").map(|r| r.parse().unwrap()),
            });
        }
        if has_class(&n, "worst-label") {
            labels.push((
                n.attribute("data-label-step").unwrap().parse().unwrap(),
                n.attribute("data-rank").unwrap().parse().unwrap(),
                text_of(&n),
            ));
        }
        if has_class(&n, "legend") {
            assert!(legend.is_none(), "one legend");
            assert!(
                n.descendants().any(|d| has_class(&d, "colour-bar")),
                "the legend has a colour bar"
            );
            legend = Some(text_of(&n));
        }
        tours += usize::from(has_class(&n, "tour"));
    }
    Drawing {
        steps,
        labels,
        legend,
        tours,
    }
}

/// The `k` steps of lowest certainty (ties: the earlier step first).
fn lowest(c: &[f64], k: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..c.len()).collect();
    order.sort_by(|&a, &b| c[a].total_cmp(&c[b]).then(a.cmp(&b)));
    order.truncate(k);
    order
}

fn assert_drawing(path: &Path, plan: &Plan, certainty: &[f64]) {
    let d = read_svg(path);
    let n = plan.actions.len();
    assert_eq!(certainty.len(), n);
    // One element per action, data-step 0 .. n-1.
    let mut steps = d.steps;
    steps.sort_by_key(|s| s.step);
    assert_eq!(
        steps.iter().map(|s| s.step).collect::<Vec<_>>(),
        (0..n).collect::<Vec<_>>(),
        "{path:?}: one element per step"
    );
    for (s, action) in steps.iter().zip(&plan.actions) {
        let kind = match action {
            breadcrumb_planner::Action::PlaceBlock { .. } => "place_block",
            breadcrumb_planner::Action::MoveMarker { .. } => "move_marker",
        };
        assert_eq!(s.kind, kind, "{path:?}: step {}", s.step);
        assert!(
            (s.certainty - certainty[s.step]).abs() <= 1e-9,
            "{path:?}: step {} drawn with C* {} but checked {}",
            s.step,
            s.certainty,
            certainty[s.step]
        );
    }
    // The legend names its scale.
    let legend = d.legend.unwrap_or_else(|| panic!("{path:?}: no legend"));
    for word in ["1 \u{2212} C*", "log scale", "1e-8", "1e-1", "green", "red"] {
        assert!(
            legend.contains(word),
            "{path:?}: legend {legend:?} lacks {word:?}"
        );
    }
    // Exactly five labels, naming the five steps of lowest certainty, worst first.
    let worst = lowest(certainty, 5);
    assert_eq!(d.labels.len(), 5, "{path:?}: {:?}", d.labels);
    let mut labels = d.labels;
    labels.sort_by_key(|l| l.1);
    for (rank, ((step, r, text), &expected)) in labels.iter().zip(&worst).enumerate() {
        assert_eq!(*r, rank + 1);
        assert_eq!(*step, expected, "{path:?}: label {text:?}");
        assert!(
            text.starts_with(&format!("#{step} C*=")),
            "{path:?}: label {text:?} names step {step}"
        );
        let shown: f64 = text
            .trim_start_matches(&format!("#{step} C*="))
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((shown - certainty[*step]).abs() < 1e-4, "{text:?}");
    }
    // And those five (only) are drawn bold, with their rank.
    let bold: BTreeSet<(usize, usize)> = steps
        .iter()
        .filter_map(|s| s.worst.map(|r| (s.step, r)))
        .collect();
    let expected: BTreeSet<(usize, usize)> =
        worst.iter().enumerate().map(|(r, &s)| (s, r + 1)).collect();
    assert_eq!(bold, expected, "{path:?}");
}

#[test]
fn plan_and_check_draw_every_step_with_its_certainty() {
    let dir = tempfile::tempdir().unwrap();
    let (out, plan_svg, check_svg) = (
        dir.path().join("p.json"),
        dir.path().join("p.svg"),
        dir.path().join("c.svg"),
    );
    let summary = ok_plan(&out, &["--svg", s(&plan_svg)]);
    let text = std::fs::read_to_string(&out).unwrap();
    let p = Plan::from_json_str(&text, "p.json").unwrap();
    let report = ok_json(&["check", s(&out), "--svg", s(&check_svg)]);
    let (_, certainty) = per_step(&out, &[]);
    assert_eq!(summary["steps"], report["steps"]);
    assert_eq!(summary["p_success"], report["p_success"]);

    assert_drawing(&plan_svg, &p, &certainty);
    assert_drawing(&check_svg, &p, &certainty);
    // The planner's clusters and tours are drawn by `plan` (a tour per layer), not by `check`,
    // which only has the plan file.
    let layers = summary["layers"].as_u64().unwrap() as usize;
    assert_eq!(read_svg(&plan_svg).tours, layers);
    assert_eq!(read_svg(&check_svg).tours, 0);

    // An unwritable drawing is refused before the check, by name.
    let o = breadcrumb(&["check", s(&out), "--svg", "/nonexistent/c.svg"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--svg"));
}

#[test]
fn strict_refuses_a_plan_below_the_requirement_and_writes_nothing() {
    const REQUIRED: &str = "0.9999999999";
    // The planner meets even this on the small pyramid; on the one-block-thick wall some step
    // cannot.
    const STRUCTURE: &str = "wall:12,4";
    let required: f64 = REQUIRED.parse().unwrap();
    let dir = tempfile::tempdir().unwrap();

    // Without --strict: written, with the steps below the requirement listed.
    let out = dir.path().join("lenient.json");
    let summary = ok_plan_of(STRUCTURE, &out, &["--required-certainty", REQUIRED]);
    assert!(out.exists());
    let p = Plan::from_json_str(&std::fs::read_to_string(&out).unwrap(), "lenient.json").unwrap();
    let (report, certainty) = per_step(&out, &["--required-certainty", REQUIRED]);
    assert_eq!(summary["p_success"], report["p_success"]);
    assert_eq!(summary["min_certainty"], report["min_certainty"]);
    let listed = summary["steps_below_required"].as_array().unwrap();
    let below: Vec<usize> = (0..certainty.len())
        .filter(|&i| certainty[i] < required)
        .collect();
    assert!(
        !below.is_empty(),
        "some step is below {REQUIRED}: {certainty:?}"
    );
    assert_eq!(
        listed.len() as u64,
        report["steps_below_required"].as_u64().unwrap()
    );
    for (entry, &i) in listed.iter().zip(&below) {
        assert_eq!(entry["step"].as_u64().unwrap() as usize, i, "{entry}");
        assert_eq!(entry["action"].as_str().unwrap(), describe(&p.actions[i]));
        let c = entry["certainty"].as_f64().unwrap();
        assert!((c - certainty[i]).abs() <= 1e-12, "{entry}");
        assert!(c < required, "{entry}");
    }

    // With --strict: refused, each step named on the one line, and no plan (nor drawing).
    let (out, svg) = (
        dir.path().join("strict.json"),
        dir.path().join("strict.svg"),
    );
    let o = plan_of(
        STRUCTURE,
        &out,
        &[
            "--required-certainty",
            REQUIRED,
            "--strict",
            "--svg",
            s(&svg),
        ],
    );
    let stderr = String::from_utf8(o.stderr).unwrap();
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(o.stdout.is_empty());
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("error: --strict"), "{stderr}");
    for &i in &below {
        let named = format!("step {i} ({}) C*={}", describe(&p.actions[i]), certainty[i]);
        assert!(stderr.contains(&named), "{stderr} lacks {named}");
    }
    assert_eq!(stderr.matches("step ").count(), below.len(), "{stderr}");
    assert!(!out.exists(), "--strict wrote the refused plan");
    assert!(!svg.exists(), "--strict drew the refused plan");

    // At the default requirement the same plan passes --strict and is written.
    let summary = ok_plan_of(STRUCTURE, &out, &["--strict"]);
    assert!(out.exists());
    assert_eq!(summary["steps_below_required"], serde_json::json!([]));
    assert!(
        summary["min_certainty"].as_f64().unwrap()
            >= summary["required_certainty"].as_f64().unwrap()
    );
}
