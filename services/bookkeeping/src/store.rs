//! The files: the store the book is persisted in, and the initial map it starts from.
//!
//! The store (schema [`STORE_SCHEMA`]) is one JSON document, replaced atomically on every
//! change ([`breadcrumb_node::files::write_atomic`]: an exclusive temporary file in the same
//! directory, fsynced, renamed over the store, the directory fsynced), so after a crash the
//! store holds either the old map or the new one, never a mix, and a change that was
//! acknowledged is on disk. It is read without following a symlink, and refused above
//! [`MAX_STORE_BYTES`] before it is parsed.
//!
//! Its identity: `epoch`, drawn at random when the store is made (the map's
//! [`MarkerMap::epoch`](breadcrumb_interfaces::MarkerMap::epoch), so a consumer tells a new
//! store from an old one whatever their versions), and `layout`, a digest of the initial layout
//! it was made from, so a store of another world or structure is refused rather than flown.
//!
//! ```json
//! {
//!   "schema": "breadcrumb.marker_map.v2",
//!   "epoch": 12345678901234567,
//!   "layout": "9f2c4e1a77b0d3e5",
//!   "version": 3,
//!   "markers": [
//!     { "id": 0, "in_gripper": false, "pose": { "x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0 } }
//!   ],
//!   "applied_requests": [
//!     { "request_id": 7, "operation": "pick_up", "marker_id": 0, "map_version": 2 },
//!     { "request_id": 8, "operation": "put_down", "marker_id": 0, "map_version": 3,
//!       "pose": { "x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0 } }
//!   ]
//! }
//! ```
//!
//! The initial map is `{"markers": [...]}` with the same marker records (`in_gripper` optional,
//! default false); a new store starts from it, and an existing store is held against it.

use std::io;
use std::path::{Path, PathBuf};

use breadcrumb_node::files::{self, Access};

use breadcrumb_interfaces::{MarkerMapEntry, MarkerOperation, MarkerPose, MarkerRequest};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::BookError;
use crate::book::{AppliedRequest, INITIAL_VERSION, Identity, MarkerBook};

/// The `schema` string of a store file.
pub const STORE_SCHEMA: &str = "breadcrumb.marker_map.v2";

/// The largest store or initial map read (a full map of 64 markers and 64 remembered requests
/// is about 20 KB).
pub const MAX_STORE_BYTES: u64 = 1024 * 1024;

/// The file the book is persisted in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Store {
    path: PathBuf,
}

impl Store {
    /// The store at `path` (the file need not exist yet).
    ///
    /// # Errors
    /// [`BookError::StorePath`] if `path` does not name a file (`/`, `..`).
    pub fn new(path: impl Into<PathBuf>) -> Result<Self, BookError> {
        let path = path.into();
        if path.file_name().is_none() {
            return Err(BookError::StorePath { path });
        }
        Ok(Self { path })
    }

    /// The store file.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The book in the store, or `None` if the store file does not exist.
    ///
    /// # Errors
    /// [`BookError::Read`], [`BookError::Parse`] naming the field, [`BookError::Schema`], or
    /// [`BookError::InFile`] naming the invalid marker or request.
    pub fn load(&self) -> Result<Option<MarkerBook>, BookError> {
        let text = match files::read_limited(&self.path, MAX_STORE_BYTES) {
            Ok(text) => text,
            Err(error) if error.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(error) => {
                return Err(BookError::Read {
                    path: self.path.clone(),
                    error,
                });
            }
        };
        let probe: SchemaProbe = parse(&self.path, &text)?;
        match probe.schema {
            Some(serde_json::Value::String(s)) if s == STORE_SCHEMA => {}
            Some(found) => {
                return Err(BookError::Schema {
                    path: self.path.clone(),
                    found: found.to_string(),
                });
            }
            None => {
                return Err(BookError::Parse {
                    path: self.path.clone(),
                    field: "schema".to_owned(),
                    detail: format!("missing (expected {STORE_SCHEMA:?})"),
                });
            }
        }
        let file: StoreFile = parse(&self.path, &text)?;
        let applied = file
            .applied_requests
            .into_iter()
            .map(AppliedRecord::into_applied);
        let markers = file.markers.into_iter().map(MarkerRecord::into_entry);
        let layout = u64::from_str_radix(&file.layout, 16).map_err(|e| BookError::Parse {
            path: self.path.clone(),
            field: "layout".to_owned(),
            detail: format!("{:?} is not a 64-bit hexadecimal digest: {e}", file.layout),
        })?;
        MarkerBook::new(markers, file.version, applied)
            .map(|book| {
                Some(book.with_identity(Identity {
                    epoch: file.epoch,
                    layout,
                }))
            })
            .map_err(|e| in_file(&self.path, e))
    }

    /// Moves the store aside (to `<store>.<tag>.replaced`, beside it) so a new one can be made
    /// without losing the old: the operator's reset. Its new path, or `None` if there was none.
    ///
    /// # Errors
    /// [`BookError::Write`] if it cannot be moved.
    pub fn set_aside(&self, tag: &str) -> Result<Option<PathBuf>, BookError> {
        if !self.path.exists() {
            return Ok(None);
        }
        // Never over an earlier one: `.replaced`, then `.replaced.1`, `.2`, ...
        let base = self
            .path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        for n in 0_u32.. {
            let suffix = if n == 0 {
                String::new()
            } else {
                format!(".{n}")
            };
            let aside = self
                .path
                .with_file_name(format!("{base}.{tag}.replaced{suffix}"));
            // A hard link fails if the name is taken; the store is then unlinked from its name.
            match std::fs::hard_link(&self.path, &aside) {
                Ok(()) => {
                    std::fs::remove_file(&self.path).map_err(|error| BookError::Write {
                        path: self.path.clone(),
                        step: "move aside",
                        error,
                    })?;
                    return Ok(Some(aside));
                }
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
                Err(error) => {
                    return Err(BookError::Write {
                        path: self.path.clone(),
                        step: "move aside",
                        error,
                    });
                }
            }
        }
        unreachable!("some name of the form <store>.<tag>.replaced.<n> is free")
    }

    /// Replaces the store with `book`, atomically and durably: when this returns `Ok` the book is
    /// on disk; after a crash at any point the store holds either this book or the previous one.
    ///
    /// # Errors
    /// [`BookError::Write`] naming the step that failed; the store is then unchanged or (if only
    /// the final directory fsync failed) already replaced but not known to be durable.
    pub fn save(&self, book: &MarkerBook) -> Result<(), BookError> {
        let identity = book.identity();
        let file = StoreFile {
            schema: STORE_SCHEMA.to_owned(),
            epoch: identity.epoch,
            layout: format!("{:016x}", identity.layout),
            version: book.version(),
            markers: book.markers().map(MarkerRecord::from_entry).collect(),
            applied_requests: book.applied().map(AppliedRecord::from_applied).collect(),
        };
        let mut json = serde_json::to_vec_pretty(&file).map_err(|e| BookError::Write {
            path: self.path.clone(),
            step: "serialize",
            error: io::Error::other(e),
        })?;
        json.push(b'\n');
        files::write_atomic(&self.path, &json, Access::Private).map_err(|error| BookError::Write {
            path: self.path.clone(),
            step: "replace",
            error,
        })
    }
}

/// The book of an initial map file: its markers at version [`INITIAL_VERSION`], no requests.
///
/// # Errors
/// [`BookError::Read`], [`BookError::Parse`] naming the field, or [`BookError::InFile`] naming
/// the invalid marker or the count of markers.
pub fn load_initial(path: &Path) -> Result<MarkerBook, BookError> {
    let book = read_initial(path)?;
    let layout = book.layout_digest();
    Ok(book.with_identity(Identity {
        epoch: fresh_epoch().map_err(|error| BookError::Read {
            path: PathBuf::from("/dev/urandom"),
            error,
        })?,
        layout,
    }))
}

/// The initial map file's markers at version [`INITIAL_VERSION`], in no store yet (no
/// identity): what an existing store's `layout` is held against.
///
/// # Errors
/// As [`load_initial`].
pub fn read_initial(path: &Path) -> Result<MarkerBook, BookError> {
    let text = files::read_limited(path, MAX_STORE_BYTES).map_err(|error| BookError::Read {
        path: path.to_path_buf(),
        error,
    })?;
    let file: InitialFile = parse(path, &text)?;
    let markers = file.markers.into_iter().map(MarkerRecord::into_entry);
    MarkerBook::new(markers, INITIAL_VERSION, []).map_err(|e| in_file(path, e))
}

/// A new store's identity: 64 random bits, never 0 (the epoch of a book no store holds yet).
fn fresh_epoch() -> io::Result<u64> {
    use std::io::Read as _;
    let mut bytes = [0_u8; 8];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(u64::from_le_bytes(bytes).max(1))
}

fn in_file(path: &Path, problem: BookError) -> BookError {
    BookError::InFile {
        path: path.to_path_buf(),
        problem: Box::new(problem),
    }
}

/// `T` from the JSON `text` of `path`, with the field that failed named.
fn parse<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, BookError> {
    let error = |field: String, detail: String| BookError::Parse {
        path: path.to_path_buf(),
        field,
        detail,
    };
    let mut de = serde_json::Deserializer::from_str(text);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = e.path().to_string();
        error(field, e.into_inner().to_string())
    })?;
    de.end()
        .map_err(|e| error("(end)".to_owned(), e.to_string()))?;
    Ok(value)
}

/// Reads only the schema, so a file of another schema is named as such rather than by the first
/// field this build does not know.
#[derive(Deserialize)]
struct SchemaProbe {
    schema: Option<serde_json::Value>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoreFile {
    schema: String,
    epoch: u64,
    layout: String,
    version: u64,
    markers: Vec<MarkerRecord>,
    applied_requests: Vec<AppliedRecord>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct InitialFile {
    markers: Vec<MarkerRecord>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkerRecord {
    id: u32,
    #[serde(default)]
    in_gripper: bool,
    pose: PoseRecord,
}

impl MarkerRecord {
    fn into_entry(self) -> MarkerMapEntry {
        MarkerMapEntry {
            id: self.id,
            in_gripper: self.in_gripper.into(),
            pose: self.pose.into_pose(),
        }
    }

    fn from_entry(entry: &MarkerMapEntry) -> Self {
        Self {
            id: entry.id,
            in_gripper: entry.in_gripper.is_true(),
            pose: PoseRecord::from_pose(&entry.pose),
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseRecord {
    x_m: f64,
    y_m: f64,
    z_m: f64,
    yaw_rad: f64,
}

impl PoseRecord {
    const fn into_pose(self) -> MarkerPose {
        MarkerPose {
            x_m: self.x_m,
            y_m: self.y_m,
            z_m: self.z_m,
            yaw_rad: self.yaw_rad,
        }
    }

    const fn from_pose(pose: &MarkerPose) -> Self {
        Self {
            x_m: pose.x_m,
            y_m: pose.y_m,
            z_m: pose.z_m,
            yaw_rad: pose.yaw_rad,
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum OperationRecord {
    PickUp,
    PutDown,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct AppliedRecord {
    request_id: u64,
    operation: OperationRecord,
    marker_id: u32,
    map_version: u64,
    /// The put-down pose; a pick-up's pose means nothing and is not kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pose: Option<PoseRecord>,
}

impl AppliedRecord {
    fn into_applied(self) -> AppliedRequest {
        let operation = match self.operation {
            OperationRecord::PickUp => MarkerOperation::PickUp,
            OperationRecord::PutDown => MarkerOperation::PutDown,
        };
        AppliedRequest {
            request: MarkerRequest {
                request_id: self.request_id,
                operation: operation.into(),
                marker_id: self.marker_id,
                pose: self.pose.map(PoseRecord::into_pose).unwrap_or_default(),
            },
            map_version: self.map_version,
        }
    }

    fn from_applied(applied: &AppliedRequest) -> Self {
        let request = &applied.request;
        // An applied request's operation was read as one (the book refuses any other code).
        let (operation, pose) = if request.operation == MarkerOperation::PutDown {
            (
                OperationRecord::PutDown,
                Some(PoseRecord::from_pose(&request.pose)),
            )
        } else {
            (OperationRecord::PickUp, None)
        };
        Self {
            request_id: request.request_id,
            operation,
            marker_id: request.marker_id,
            map_version: applied.map_version,
            pose,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::book::{Outcome, Rules};

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    const INITIAL: &str = r#"{"markers": [
        {"id": 2, "pose": {"x_m": 0.2, "y_m": 0.6, "z_m": 0.0, "yaw_rad": 0.0}},
        {"id": 0, "pose": {"x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 1.5707963267948966}},
        {"id": 1, "in_gripper": true, "pose": {"x_m": 0.6, "y_m": 0.2, "z_m": 0.4, "yaw_rad": -0.1}}
    ]}"#;

    #[test]
    fn an_initial_map_is_read_with_in_gripper_optional() {
        let dir = tempfile::tempdir().unwrap();
        let book = load_initial(&write(dir.path(), "initial.json", INITIAL)).unwrap();
        assert_eq!(book.version(), INITIAL_VERSION);
        let ids: Vec<u32> = book.markers().map(|m| m.id).collect();
        assert_eq!(ids, [0, 1, 2]);
        assert_eq!(book.in_gripper(), Some(1));
        assert!(!book.get(2).unwrap().in_gripper.is_true());
        assert_eq!(
            book.get(0).unwrap().pose.yaw_rad,
            core::f64::consts::FRAC_PI_2
        );
        assert_eq!(book.applied().len(), 0);
    }

    #[test]
    fn a_missing_store_is_none() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::new(dir.path().join("map.json")).unwrap();
        assert_eq!(store.load().unwrap(), None);
    }

    #[test]
    fn the_store_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let mut book = load_initial(&write(dir.path(), "initial.json", INITIAL)).unwrap();
        let rules = Rules::default();
        let odd = MarkerPose {
            x_m: 0.1 + 0.2,
            y_m: -1.0 / 3.0,
            z_m: 1e-300,
            yaw_rad: -core::f64::consts::PI,
        };
        let requests = [
            MarkerRequest {
                request_id: 11,
                operation: MarkerOperation::PutDown.into(),
                marker_id: 1,
                pose: odd,
            },
            MarkerRequest {
                request_id: 12,
                operation: MarkerOperation::PickUp.into(),
                marker_id: 2,
                pose: MarkerPose::default(),
            },
        ];
        for r in &requests {
            assert!(book.apply(r, &rules).changed());
        }
        let store = Store::new(dir.path().join("map.json")).unwrap();
        store.save(&book).unwrap();
        let loaded = store.load().unwrap().expect("the store exists");
        assert_eq!(loaded, book);
        assert_eq!(
            loaded.get(1).unwrap().pose,
            odd,
            "floats round-trip bit for bit"
        );
        assert!(
            !dir.path().join("map.json.tmp").exists(),
            "no temporary left"
        );

        let text = std::fs::read_to_string(store.path()).unwrap();
        assert!(text.contains(STORE_SCHEMA), "{text}");
        // A retry after the reload is still recognised, with the put-down pose compared.
        let mut loaded = loaded;
        assert!(matches!(
            loaded.apply(&requests[0], &rules),
            Outcome::Repeated(_)
        ));
        // Saving again replaces the file.
        let mut next = loaded.clone();
        next.apply(
            &MarkerRequest {
                request_id: 13,
                operation: MarkerOperation::PutDown.into(),
                marker_id: 2,
                pose: MarkerPose { x_m: 5.0, ..odd },
            },
            &rules,
        );
        store.save(&next).unwrap();
        assert_eq!(
            store.load().unwrap().unwrap().version(),
            loaded.version() + 1
        );
    }

    #[test]
    fn a_store_path_names_a_file() {
        assert!(Store::new("map.json").is_ok());
        assert!(Store::new("/").is_err());
    }

    #[test]
    fn a_failed_save_names_the_step_and_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let book = load_initial(&write(dir.path(), "initial.json", INITIAL)).unwrap();
        let store = Store::new(dir.path().join("gone").join("map.json")).unwrap();
        let err = store.save(&book).unwrap_err().to_string();
        assert!(
            err.contains("gone/map.json") && err.contains("replace"),
            "{err}"
        );
    }

    /// `text` loaded as a store must fail with an error containing every one of `needles`.
    fn assert_store_error(text: &str, needles: &[&str]) {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "map.json", text);
        let err = Store::new(&path).unwrap().load().unwrap_err().to_string();
        assert!(
            err.contains(path.to_str().unwrap()),
            "names the file: {err}"
        );
        for needle in needles {
            assert!(err.contains(needle), "{needle:?} in {err}");
        }
    }

    fn store_text(markers: &str, applied: &str) -> String {
        format!(
            r#"{{"schema": "breadcrumb.marker_map.v2", "epoch": 9, "layout": "00000000000000ff", "version": 4, "markers": [{markers}], "applied_requests": [{applied}]}}"#
        )
    }

    const POSE: &str = r#""pose": {"x_m": 1.0, "y_m": 2.0, "z_m": 0.0, "yaw_rad": 0.0}"#;

    #[test]
    fn malformed_stores_name_the_field() {
        assert_store_error("", &["EOF"]);
        assert_store_error("{\"schema\": \"breadcrumb.marker_map.v2\", ", &["EOF"]);
        assert_store_error(r#"{"version": 1}"#, &["schema", "missing"]);
        assert_store_error(
            r#"{"schema": "breadcrumb.marker_map.v1", "whatever": 1}"#,
            &["breadcrumb.marker_map.v1", STORE_SCHEMA],
        );
        assert_store_error(
            &store_text("", "").replace("00000000000000ff", "zz"),
            &["layout", "hexadecimal"],
        );
        assert_store_error(
            &store_text(
                r#"{"id": 1, "pose": {"x_m": null, "y_m": 2.0, "z_m": 0.0, "yaw_rad": 0.0}}"#,
                "",
            ),
            &["markers[0].pose.x_m", "null"],
        );
        assert_store_error(
            &store_text(
                r#"{"id": 1, "pose": {"x_m": 1e999, "y_m": 2.0, "z_m": 0.0, "yaw_rad": 0.0}}"#,
                "",
            ),
            &["markers[0].pose.x_m"],
        );
        assert_store_error(
            &store_text(&format!(r#"{{"id": -1, {POSE}}}"#), ""),
            &["markers[0].id"],
        );
        assert_store_error(
            &store_text(&format!(r#"{{"id": 1, "colour": 3, {POSE}}}"#), ""),
            &["markers[0]", "colour"],
        );
        assert_store_error(
            &store_text(
                &format!(r#"{{"id": 1, {POSE}}}"#),
                r#"{"request_id": 1, "operation": "throw", "marker_id": 1, "map_version": 2}"#,
            ),
            &["applied_requests[0].operation", "throw"],
        );
        assert_store_error(
            r#"{"schema": "breadcrumb.marker_map.v2", "epoch": 1, "layout": "01", "version": 4, "markers": []}"#,
            &["applied_requests"],
        );
        assert_store_error(
            &format!("{} trailing", store_text("", "")),
            &["(end)", "trailing"],
        );
    }

    #[test]
    fn invalid_stores_name_the_marker() {
        let one = format!(r#"{{"id": 3, {POSE}}}"#);
        assert_store_error(
            &store_text(&format!("{one}, {one}"), ""),
            &["marker 3", "twice"],
        );
        assert_store_error(
            &store_text(
                r#"{"id": 5, "pose": {"x_m": 1.0, "y_m": 2.0, "z_m": -20000.0, "yaw_rad": 0.0}}"#,
                "",
            ),
            &["marker 5", "z_m"],
        );
        assert_store_error(
            &store_text(
                &format!(
                    r#"{{"id": 1, "in_gripper": true, {POSE}}}, {{"id": 2, "in_gripper": true, {POSE}}}"#
                ),
                "",
            ),
            &["markers 1 and 2"],
        );
        assert_store_error(
            &store_text(
                &one,
                r#"{"request_id": 9, "operation": "pick_up", "marker_id": 3, "map_version": 5}"#,
            ),
            &["request 9", "version 5"],
        );
    }

    #[test]
    fn malformed_initial_maps_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let check = |text: &str, needles: &[&str]| {
            let path = write(dir.path(), "initial.json", text);
            let err = load_initial(&path).unwrap_err().to_string();
            assert!(
                err.contains(path.to_str().unwrap()),
                "names the file: {err}"
            );
            for needle in needles {
                assert!(err.contains(needle), "{needle:?} in {err}");
            }
        };
        check(r#"{"marker": []}"#, &["marker"]);
        check(
            r#"{"markers": [{"id": 0, "pose": {"x_m": 1.0, "y_m": 2.0, "yaw_rad": 0.0}}]}"#,
            &["markers[0].pose", "z_m"],
        );
        let many: Vec<String> = (0..65)
            .map(|i| format!(r#"{{"id": {i}, "pose": {{"x_m": {i}.0, "y_m": 0.0, "z_m": 0.0, "yaw_rad": 0.0}}}}"#))
            .collect();
        check(
            &format!(r#"{{"markers": [{}]}}"#, many.join(",")),
            &["65 markers"],
        );
        let err = load_initial(&dir.path().join("absent.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("absent.json"), "{err}");
    }
}
