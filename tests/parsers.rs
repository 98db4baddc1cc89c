//! Arbitrary documents into every file parser (issue 17): structures, plans, calibrations,
//! cameras, graph files, marker stores and mission progress. Each parser, given a mutation of
//! a real document (values replaced by others of any type and size, keys dropped, text cut or
//! spliced), must not panic and must give either a value that parses again from itself, or an
//! error of one line. 1 000 cases per parser per run.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use breadcrumb_camera_model::Camera as CameraModel;
use breadcrumb_noise::calibration::Calibration;
use breadcrumb_planner::assemble::{PlanOptions, plan};
use breadcrumb_planner::plan::Plan;
use breadcrumb_planner::structure::Structure;
use breadcrumb_runtime::graph::{BinarySearch, Graph};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::Value;

const CASES: u32 = 1000;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn read(path: &str) -> String {
    std::fs::read_to_string(repo(path)).unwrap()
}

/// Any JSON value: the scalars a parser might choke on (huge, negative, fractional, empty),
/// and small nests of them.
fn any_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        prop_oneof![
            Just(0.0),
            Just(-1.0),
            Just(1e308),
            Just(-1e308),
            Just(5e-324),
            -1e6..1e6_f64
        ]
        .prop_map(Value::from),
        prop_oneof![
            Just(String::new()),
            Just("teleport".to_owned()),
            Just("breadcrumb.plan.v1".to_owned()),
            "[a-z_]{0,12}",
            "\\PC{0,8}"
        ]
        .prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::btree_map("[a-z_]{1,8}", inner, 0..4)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Every node of `v`, depth first (the root first), as a path of indices.
fn paths(v: &Value, here: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
    out.push(here.clone());
    let children: Vec<&Value> = match v {
        Value::Array(a) => a.iter().collect(),
        Value::Object(o) => o.values().collect(),
        _ => Vec::new(),
    };
    for (i, c) in children.into_iter().enumerate() {
        here.push(i);
        paths(c, here, out);
        here.pop();
    }
}

fn node_mut<'a>(v: &'a mut Value, path: &[usize]) -> &'a mut Value {
    path.iter().fold(v, |v, &i| match v {
        Value::Array(a) => &mut a[i],
        Value::Object(o) => o.values_mut().nth(i).unwrap(),
        _ => unreachable!("a path goes through containers only"),
    })
}

/// One change to a document.
#[derive(Debug, Clone)]
enum Edit {
    /// The node at (index modulo the node count) becomes this value.
    Replace(usize, Value),
    /// The node's container loses it.
    Drop(usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        3 => (any::<usize>(), any_value()).prop_map(|(i, v)| Edit::Replace(i, v)),
        1 => any::<usize>().prop_map(Edit::Drop),
    ];
    prop::collection::vec(edit, 1..4)
}

fn apply(mut doc: Value, edits: &[Edit]) -> Value {
    for e in edits {
        let mut all = Vec::new();
        paths(&doc, &mut Vec::new(), &mut all);
        match e {
            Edit::Replace(i, v) => *node_mut(&mut doc, &all[i % all.len()]) = v.clone(),
            Edit::Drop(i) => {
                let path = &all[i % all.len()];
                if let Some((&last, parent)) = path.split_last() {
                    match node_mut(&mut doc, parent) {
                        Value::Array(a) => {
                            a.remove(last);
                        }
                        Value::Object(o) => {
                            let key = o.keys().nth(last).unwrap().clone();
                            o.remove(&key);
                        }
                        _ => {}
                    }
                }
            }
        }
    }
    doc
}

/// A text mutation: the document cut at a point, or a piece of it repeated there.
fn text_edits() -> impl Strategy<Value = (usize, usize, bool)> {
    (any::<usize>(), 0_usize..200, any::<bool>())
}

fn splice(text: &str, (at, len, cut): (usize, usize, bool)) -> String {
    let mut at = at % (text.len() + 1);
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    if cut {
        return text[..at].to_owned();
    }
    let mut end = (at + len).min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}{}{}", &text[..at], &text[at..end], &text[at..])
}

/// Runs `check` on `CASES` mutated documents: structural edits of `seed` (serialized by
/// `write`) and text splices of its text. (A run gives both outcomes for every parser: some
/// 10 % of the documents parse, the rest are refused.)
fn fuzz(
    seed: &str,
    parse_seed: fn(&str) -> Value,
    write: fn(&Value) -> Option<String>,
    check: &dyn Fn(&str) -> bool,
) {
    use std::sync::atomic::{AtomicU32, Ordering};
    let parsed = AtomicU32::new(0);
    let doc = parse_seed(seed);
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = prop_oneof![
        3 => edits().prop_map(Some),
        1 => Just(None),
    ];
    runner
        .run(&(strategy, text_edits()), |(edits, splice_at)| {
            // A document the format cannot express (a null in TOML) is spliced text instead.
            let text = edits
                .and_then(|edits| write(&apply(doc.clone(), &edits)))
                .unwrap_or_else(|| splice(seed, splice_at));
            if check(&text) {
                parsed.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
    // The mutations reach both sides of the parser, or the test means little.
    let parsed = parsed.load(Ordering::Relaxed);
    assert!(
        parsed > 0 && parsed < CASES,
        "{parsed} of {CASES} documents parsed"
    );
}

fn json_value(text: &str) -> Value {
    serde_json::from_str(text).unwrap()
}

fn json_text(v: &Value) -> Option<String> {
    serde_json::to_string(v).ok()
}

/// An error is one line that says something. (False: the document did not parse.)
fn one_line(e: &dyn std::fmt::Display) -> bool {
    let text = e.to_string();
    assert!(!text.trim().is_empty(), "an empty error");
    assert!(!text.contains('\n'), "more than one line: {text}");
    false
}

#[test]
fn structure_files() {
    fuzz(
        &read("services/planner/structures/pallet4.json"),
        json_value,
        json_text,
        &|t| match Structure::from_json_str(t, "s.json") {
            Ok(s) => {
                assert!(s.cell_size_m.is_finite() && s.cell_size_m > 0.0);
                true
            }
            Err(e) => one_line(&e),
        },
    );
}

/// The plan of a small pyramid (10 blocks, 3 markers).
fn small_plan() -> Plan {
    let structure = Structure::from_arg("pyramid:3,1")
        .and_then(|s| s.with_markers(3))
        .unwrap();
    plan(&structure, PlanOptions::new(1.5)).unwrap().plan
}

#[test]
fn plan_files() {
    let seed = small_plan().to_json();
    fuzz(
        &seed,
        json_value,
        json_text,
        &|t| match Plan::from_json_str(t, "p.json") {
            Ok(p) => {
                // What parsed is written and read again the same; replaying it either holds or
                // names the action that breaks.
                let again = Plan::from_json_str(&p.to_json(), "again").unwrap();
                assert_eq!(again.to_json(), p.to_json());
                if let Err(e) = p.validate() {
                    one_line(&e);
                }
                true
            }
            Err(e) => one_line(&e),
        },
    );
}

#[test]
fn calibration_files() {
    fuzz(
        &read("services/noise/calibrations/flir_senko_tank.json"),
        json_value,
        json_text,
        &|t| match Calibration::from_json_str(t, "c.json") {
            Ok(c) => {
                let text = serde_json::to_string(&c).unwrap();
                let again = Calibration::from_json_str(&text, "again").unwrap();
                assert_eq!(again, c);
                true
            }
            Err(e) => one_line(&e),
        },
    );
}

fn yaml_value(text: &str) -> Value {
    serde_norway::from_str(text).unwrap()
}

fn yaml_text(v: &Value) -> Option<String> {
    serde_norway::to_string(v).ok()
}

#[test]
fn camera_files() {
    for seed in ["flir_senko_tank.yaml", "flir_senko_land.yaml"] {
        let seed = read(&format!("services/camera-model/cameras/{seed}"));
        fuzz(
            &seed,
            yaml_value,
            yaml_text,
            &|t| match CameraModel::from_yaml_str(t, "cam.yaml") {
                Ok(c) => {
                    assert!(c.width > 0 && c.height > 0);
                    true
                }
                Err(e) => one_line(&e),
            },
        );
    }
    // Nesting far beyond a camera file's is refused before the parser sees it, at once.
    // (Quotes and comment signs do not hide brackets; compact sequences count each level.)
    for deep in [
        format!("a: {}1{}", "[".repeat(50_000), "]".repeat(50_000)),
        format!("a: [a#b, {}1{}]", "[".repeat(50_000), "]".repeat(50_000)),
        format!("a: [a'b, {}1{}]", "[".repeat(50_000), "]".repeat(50_000)),
        format!("a:\n  {}x\n", "- ".repeat(50_000)),
    ] {
        let t0 = std::time::Instant::now();
        let e = CameraModel::from_yaml_str(&deep, "deep.yaml").unwrap_err();
        assert!(e.to_string().contains("nested"), "{e}");
        assert!(t0.elapsed().as_secs_f64() < 1.0, "{:?}", t0.elapsed());
    }
}

fn toml_value(text: &str) -> Value {
    let v: toml::Value = toml::from_str(text).unwrap();
    serde_json::to_value(v).unwrap()
}

fn toml_text(v: &Value) -> Option<String> {
    let t: toml::Value = serde_json::from_value(v.clone()).ok()?;
    toml::to_string(&t).ok()
}

#[test]
fn graph_files() {
    // In the graphs folder, so `extends` finds its base; binaries are looked up as the CLI does.
    let at = repo("orchestration/graphs/fuzzed.toml");
    // The services' binaries, built beside the CLI, so a graph can parse whole.
    let search = BinarySearch {
        dirs: vec![
            Path::new(env!("CARGO_BIN_EXE_breadcrumb"))
                .parent()
                .unwrap()
                .to_path_buf(),
        ],
    };
    for seed in ["localize.toml", "build.toml"] {
        let seed = read(&format!("orchestration/graphs/{seed}"));
        fuzz(
            &seed,
            toml_value,
            toml_text,
            &|t| match Graph::parse(t, &at, &search) {
                Ok(g) => {
                    assert!(!g.services.is_empty(), "a graph of no service parsed");
                    true
                }
                Err(e) => one_line(&e),
            },
        );
    }
}

#[test]
fn marker_stores() {
    use breadcrumb_bookkeeping::{Bookkeeper, Rules, Store};
    let dir = tempfile::tempdir().unwrap();
    let initial = dir.path().join("initial.json");
    std::fs::write(
        &initial,
        r#"{"markers": [
            {"id": 0, "pose": {"x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}},
            {"id": 1, "in_gripper": true, "pose": {"x_m": 0.6, "y_m": 0.2, "z_m": 0.4, "yaw_rad": 0.0}}
        ]}"#,
    )
    .unwrap();
    let path = dir.path().join("store.json");
    let (_, _) =
        Bookkeeper::open(Store::new(&path).unwrap(), Some(&initial), Rules::default()).unwrap();
    let seed = std::fs::read_to_string(&path).unwrap();
    let fuzzed = dir.path().join("fuzzed.json");
    fuzz(&seed, json_value, json_text, &|t| {
        std::fs::write(&fuzzed, t).unwrap();
        let store = Store::new(&fuzzed).unwrap();
        match store.load() {
            Ok(Some(book)) => {
                // What loaded saves and loads again the same.
                store.save(&book).unwrap();
                assert_eq!(store.load().unwrap().unwrap(), book);
                true
            }
            Ok(None) => panic!("the file exists"),
            Err(e) => one_line(&e),
        }
    });
}

#[test]
fn mission_progress() {
    use breadcrumb_mission::{Progress, ProgressStore};
    let planned = small_plan();
    let actions: Vec<_> = planned
        .actions
        .iter()
        .zip(0_u32..)
        .map(|(a, i)| breadcrumb_planner::service::to_message(i, a))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("progress.json");
    let store = ProgressStore::new(&path);
    let mut seed = Progress::start(7, planned.cell_size, &actions);
    seed.next_action = 3;
    seed.blocks_placed = 3;
    seed.store_epoch = Some(99);
    store.save(&seed).unwrap();
    let seed = std::fs::read_to_string(&path).unwrap();
    fuzz(&seed, json_value, json_text, &|t| {
        std::fs::write(&path, t).unwrap();
        match store.load() {
            Ok(Some(p)) => {
                assert!(p.check().is_ok());
                store.save(&p).unwrap();
                assert_eq!(store.load().unwrap().unwrap(), p);
                true
            }
            Ok(None) => panic!("the file exists"),
            Err(e) => one_line(&e),
        }
    });
}
