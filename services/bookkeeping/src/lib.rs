//! Marker bookkeeping: the marker map (id -> world pose, in-gripper flag, version), changed only
//! by pick-up and put-down requests, persisted so that a change that was acknowledged survives a
//! crash.
//!
//! - [`MarkerBook`] is the map and its rules ([`MarkerBook::apply`]): pure, no I/O.
//! - [`Store`] persists a book atomically (temporary file, fsync, rename, directory fsync) and
//!   loads it back; [`load_initial`] reads the map a new store starts from.
//! - [`Bookkeeper`] joins the two the way the service runs them: a change is persisted before it
//!   is acknowledged, and a change that cannot be persisted is not made.
//!
//! The binary `breadcrumb-bookkeeping` wires a [`Bookkeeper`] to the
//! [`MARKER_REQUESTS`](breadcrumb_interfaces::topics::MARKER_REQUESTS) server and the
//! [`MARKER_MAP`](breadcrumb_interfaces::topics::MARKER_MAP) publisher.

use std::path::{Path, PathBuf};

use breadcrumb_interfaces::{MarkerReply, MarkerReplyStatus, MarkerRequest};

mod book;
mod store;

pub use book::{
    APPLIED_MEMORY, AppliedRequest, DEFAULT_MIN_SEPARATION_M, DEFAULT_VERTICAL_SEPARATION_M,
    INITIAL_VERSION, Identity, MAX_COORDINATE_M, MarkerBook, Outcome, Rules,
};
pub use store::{MAX_STORE_BYTES, STORE_SCHEMA, Store, load_initial, read_initial};

/// Everything that can go wrong in bookkeeping; every variant names its file, marker or request.
#[derive(Debug, thiserror::Error)]
pub enum BookError {
    /// A marker of a map is not valid.
    #[error("marker {id}: {problem}")]
    InvalidMarker {
        /// Its id.
        id: u32,
        /// What is wrong.
        problem: String,
    },
    /// A map holds more markers than the [`MarkerMap`](breadcrumb_interfaces::MarkerMap)
    /// message carries.
    #[error("{count} markers, at most {max} fit the marker map")]
    TooManyMarkers {
        /// Markers given.
        count: usize,
        /// [`MAX_MAP_MARKERS`](breadcrumb_interfaces::MAX_MAP_MARKERS).
        max: usize,
    },
    /// Two markers are in the one gripper.
    #[error("markers {first} and {second} are both in the gripper (there is one gripper)")]
    TwoInGripper {
        /// The first, by the order given.
        first: u32,
        /// The second.
        second: u32,
    },
    /// A remembered request does not fit the map.
    #[error("applied request {request_id}: {problem}")]
    InvalidAppliedRequest {
        /// Its id.
        request_id: u64,
        /// What is wrong.
        problem: String,
    },
    /// A configuration value is out of range.
    #[error("{name} = {value} is not a finite, non-negative length")]
    InvalidRule {
        /// Its name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The store path does not name a file.
    #[error("store path {} does not name a file", path.display())]
    StorePath {
        /// The path given.
        path: PathBuf,
    },
    /// The store does not exist and there is no initial map to create it from.
    #[error("store {} does not exist and no initial map was given to create it", path.display())]
    NoInitialMap {
        /// The store file.
        path: PathBuf,
    },
    /// A file could not be read.
    #[error("cannot read {}: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// A file is not valid JSON of its schema.
    #[error("{}: at {field}: {detail}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Path of the field that failed, e.g. `markers[2].pose.x_m` (`.` for the document).
        field: String,
        /// The parser's message, with line and column.
        detail: String,
    },
    /// A store file of another schema.
    #[error("{}: schema {found}, this build reads {:?}", path.display(), STORE_SCHEMA)]
    Schema {
        /// The file.
        path: PathBuf,
        /// The `schema` value found, as JSON.
        found: String,
    },
    /// A file parsed but its content is invalid.
    #[error("{}: {problem}", path.display())]
    InFile {
        /// The file.
        path: PathBuf,
        /// What is wrong in it.
        problem: Box<BookError>,
    },
    /// The store exists but was made from another initial layout (another world or structure).
    #[error(
        "store {} was made from another initial layout than {}: it belongs to another world or structure; restore the right store, or start bookkeeping with --reset to begin a new one (the old is kept beside it)",
        store.display(),
        initial.display()
    )]
    OtherLayout {
        /// The store.
        store: PathBuf,
        /// The initial map it does not match.
        initial: PathBuf,
    },
    /// A step of replacing the store failed.
    #[error("cannot {step} {}: {error}", path.display())]
    Write {
        /// The file or directory of the step.
        path: PathBuf,
        /// The step: create, write, fsync, rename, ...
        step: &'static str,
        /// Why.
        error: std::io::Error,
    },
}

/// How [`Bookkeeper::open`] found its book.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// Loaded from the existing store.
    Loaded,
    /// Made from the initial map and written to the new store.
    Created,
}

/// A change the rules accepted but the store could not persist, so it was not made.
#[derive(Debug)]
pub struct Unpersisted {
    /// The reply to send: [`MarkerReplyStatus::PersistFailed`], the version unchanged.
    pub reply: MarkerReply,
    /// Why the store could not be written.
    pub error: BookError,
}

/// The service's state: a book and the store it is persisted in, changed only through
/// [`Bookkeeper::handle`].
#[derive(Debug)]
pub struct Bookkeeper {
    book: MarkerBook,
    store: Store,
    rules: Rules,
}

impl Bookkeeper {
    /// Loads the book from `store`; if the store does not exist, makes it from the `initial` map
    /// file (a new epoch) and writes the store at once, so a later edit of the initial file
    /// cannot change a map already in use. When the store exists and `initial` is given, the
    /// store must have been made from that layout: a store of another world or structure is
    /// refused ([`BookError::OtherLayout`]) rather than flown; [`Bookkeeper::reset`] replaces it.
    ///
    /// # Errors
    /// [`BookError::NoInitialMap`] if neither exists; [`BookError::OtherLayout`]; any error of
    /// [`Store::load`], [`load_initial`] or [`Store::save`].
    pub fn open(
        store: Store,
        initial: Option<&Path>,
        rules: Rules,
    ) -> Result<(Self, Start), BookError> {
        let (book, start) = match store.load()? {
            Some(book) => {
                if let Some(initial) = initial {
                    let layout = read_initial(initial)?.layout_digest();
                    if book.identity().layout != layout {
                        return Err(BookError::OtherLayout {
                            store: store.path().to_path_buf(),
                            initial: initial.to_path_buf(),
                        });
                    }
                }
                (book, Start::Loaded)
            }
            None => {
                let Some(initial) = initial else {
                    return Err(BookError::NoInitialMap {
                        path: store.path().to_path_buf(),
                    });
                };
                let book = load_initial(initial)?;
                store.save(&book)?;
                (book, Start::Created)
            }
        };
        Ok((Self { book, store, rules }, start))
    }

    /// The operator's reset: a new store (a new epoch) from the `initial` map; the old store, if
    /// any, is kept beside it ([`Store::set_aside`]), whatever state it is in.
    ///
    /// # Errors
    /// Those of [`load_initial`], [`Store::set_aside`] and [`Store::save`].
    pub fn reset(store: Store, initial: &Path, rules: Rules) -> Result<(Self, Start), BookError> {
        let book = load_initial(initial)?;
        // The old store is named by its epoch when it can be read, else by the time.
        let name = match store.load() {
            Ok(Some(old)) => format!("{:016x}", old.identity().epoch),
            _ => format!(
                "unreadable-{}",
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs())
            ),
        };
        if let Some(aside) = store.set_aside(&name)? {
            tracing::warn!("reset: the old store is kept as {}", aside.display());
        }
        store.save(&book)?;
        Ok((Self { book, store, rules }, Start::Created))
    }

    /// The current book.
    #[must_use]
    pub fn book(&self) -> &MarkerBook {
        &self.book
    }

    /// The store.
    #[must_use]
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The rules requests are decided by.
    #[must_use]
    pub fn rules(&self) -> &Rules {
        &self.rules
    }

    /// Decides `request` ([`MarkerBook::apply`]); an accepted change is persisted before this
    /// returns, so its reply may be sent at once.
    ///
    /// # Errors
    /// [`Unpersisted`] if the change was accepted but could not be written: the book is left as
    /// it was and the reply is [`MarkerReplyStatus::PersistFailed`]. The client may retry with
    /// the same `request_id`; whether the store was left old or (when only the final directory
    /// fsync failed) new, the retry is answered consistently: applied once, or repeated.
    pub fn handle(&mut self, request: &MarkerRequest) -> Result<Outcome, Unpersisted> {
        let mut next = self.book.clone();
        let outcome = next.apply(request, &self.rules);
        if !outcome.changed() {
            return Ok(outcome);
        }
        match self.store.save(&next) {
            Ok(()) => {
                self.book = next;
                Ok(outcome)
            }
            Err(error) => Err(Unpersisted {
                reply: MarkerReply {
                    request_id: request.request_id,
                    status: MarkerReplyStatus::PersistFailed.into(),
                    map_version: self.book.version(),
                },
                error,
            }),
        }
    }
}

/// The answer to one request, as the service sends it ([`Bookkeeper::respond`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Response {
    /// The reply for the client.
    pub reply: MarkerReply,
    /// Whether the map changed (and is to be published before the reply is sent).
    pub changed: bool,
    /// One line for the log.
    pub line: String,
}

impl Bookkeeper {
    /// The service's start: the bookkeeper on the store at `store`, made from `initial` if the
    /// store does not exist yet (or, with `reset`, made anew from it), under the rule
    /// `min_separation_m`; logged.
    ///
    /// # Errors
    /// A bad rule, store or initial map, each named (no store and no initial map: the fix).
    pub fn start(
        store: &Path,
        initial: Option<&Path>,
        min_separation_m: f64,
        reset: bool,
    ) -> Result<Self, BookError> {
        let rules = Rules::with_min_separation(min_separation_m)?;
        let store = Store::new(store)?;
        let (keeper, start) = match (reset, initial) {
            (true, Some(initial)) => Self::reset(store, initial, rules)?,
            (true, None) => {
                return Err(BookError::NoInitialMap {
                    path: store.path().to_path_buf(),
                });
            }
            (false, _) => Self::open(store, initial, rules)?,
        };
        let (book, path) = (keeper.book(), keeper.store().path().display());
        let (version, markers) = (book.version(), book.markers().len());
        match start {
            Start::Loaded => tracing::info!(
                "loaded {path} (epoch {:016x}, version {version}, {markers} markers)",
                book.identity().epoch
            ),
            Start::Created => tracing::info!(
                "no store at {path}: a new one (epoch {:016x}) from the initial map (version {version}, {markers} markers)",
                book.identity().epoch
            ),
        }
        Ok(keeper)
    }

    /// Decides `request` ([`Bookkeeper::handle`]) and says what to send: an accepted change is
    /// persisted already, to be published, then acknowledged; one that could not be persisted
    /// is answered [`MarkerReplyStatus::PersistFailed`] and not made.
    pub fn respond(&mut self, request: &MarkerRequest) -> Response {
        let (reply, changed, note) = match self.handle(request) {
            Ok(outcome) => {
                let note = match outcome {
                    Outcome::Repeated(_) => {
                        " (a retry: answered again, not applied again)".to_owned()
                    }
                    Outcome::Applied(_) | Outcome::Refused(_) => String::new(),
                };
                (outcome.reply(), outcome.changed(), note)
            }
            Err(unpersisted) => (
                unpersisted.reply,
                false,
                format!(" (not persisted, so not made: {})", unpersisted.error),
            ),
        };
        let line = format!(
            "request {} {:?} marker {}: {:?}, map version {}{note}",
            request.request_id,
            request.operation,
            request.marker_id,
            reply.status,
            reply.map_version
        );
        Response {
            reply,
            changed,
            line,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::fs;

    use breadcrumb_interfaces::{MarkerOperation, MarkerPose};

    use super::*;

    const INITIAL: &str = r#"{"markers": [
        {"id": 0, "pose": {"x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}},
        {"id": 1, "pose": {"x_m": 0.6, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}}
    ]}"#;

    fn pick_up(request_id: u64, marker_id: u32) -> MarkerRequest {
        MarkerRequest {
            request_id,
            operation: MarkerOperation::PickUp.into(),
            marker_id,
            pose: MarkerPose::default(),
        }
    }

    fn put_down(request_id: u64, marker_id: u32, x_m: f64) -> MarkerRequest {
        MarkerRequest {
            request_id,
            operation: MarkerOperation::PutDown.into(),
            marker_id,
            pose: MarkerPose {
                x_m,
                y_m: 1.0,
                z_m: 0.0,
                yaw_rad: 0.5,
            },
        }
    }

    /// A bookkeeper on a new store in `dir/store/map.json`, made from an initial map.
    fn open(dir: &Path) -> Bookkeeper {
        let initial = dir.join("initial.json");
        fs::write(&initial, INITIAL).unwrap();
        fs::create_dir_all(dir.join("store")).unwrap();
        let store = Store::new(dir.join("store").join("map.json")).unwrap();
        let (keeper, start) = Bookkeeper::open(store, Some(&initial), Rules::default()).unwrap();
        assert_eq!(start, Start::Created);
        keeper
    }

    #[test]
    fn a_new_store_is_written_from_the_initial_map_and_then_needs_it_no_more() {
        let dir = tempfile::tempdir().unwrap();
        let keeper = open(dir.path());
        assert_eq!(keeper.book().version(), INITIAL_VERSION);
        let path = keeper.store().path().to_path_buf();
        assert!(path.exists());
        drop(keeper);
        fs::remove_file(dir.path().join("initial.json")).unwrap();
        let (keeper, start) =
            Bookkeeper::open(Store::new(&path).unwrap(), None, Rules::default()).unwrap();
        assert_eq!(start, Start::Loaded);
        assert_eq!(keeper.book().markers().len(), 2);
    }

    #[test]
    fn without_store_or_initial_map_it_refuses_to_start() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::new(dir.path().join("map.json")).unwrap();
        let err = Bookkeeper::open(store, None, Rules::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("map.json") && err.contains("no initial map"),
            "{err}"
        );
        assert!(!dir.path().join("map.json").exists(), "nothing was created");
    }

    #[test]
    fn a_malformed_store_is_an_error_not_an_empty_map() {
        let dir = tempfile::tempdir().unwrap();
        let keeper = open(dir.path());
        let path = keeper.store().path().to_path_buf();
        drop(keeper);
        fs::write(&path, "{\"schema\": \"breadcrumb.marker_map.v2\", \"vers").unwrap();
        let initial = dir.path().join("initial.json");
        let err = Bookkeeper::open(Store::new(&path).unwrap(), Some(&initial), Rules::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains(path.to_str().unwrap()), "{err}");
        assert!(
            fs::read_to_string(&path).unwrap().ends_with("\"vers"),
            "the broken store is left for a human, not overwritten"
        );
    }

    #[test]
    fn an_accepted_change_is_on_disk_before_the_reply() {
        let dir = tempfile::tempdir().unwrap();
        let mut keeper = open(dir.path());
        let outcome = keeper.handle(&pick_up(1, 0)).unwrap();
        assert_eq!(outcome.reply().status, MarkerReplyStatus::Accepted);
        assert_eq!(outcome.reply().map_version, 2);
        let on_disk = keeper.store().load().unwrap().unwrap();
        assert_eq!(on_disk, *keeper.book());
        assert_eq!(on_disk.in_gripper(), Some(0));
    }

    #[test]
    fn a_refusal_does_not_touch_the_store() {
        let dir = tempfile::tempdir().unwrap();
        let mut keeper = open(dir.path());
        let path = keeper.store().path().to_path_buf();
        fs::remove_dir_all(dir.path().join("store")).unwrap();
        // The store is gone, but a refusal needs no write.
        let outcome = keeper.handle(&put_down(1, 0, 3.0)).unwrap();
        assert_eq!(outcome.reply().status, MarkerReplyStatus::NotInGripper);
        assert!(!path.exists());
    }

    #[test]
    fn a_failed_persist_rolls_back_and_reports_persist_failed() {
        let dir = tempfile::tempdir().unwrap();
        let mut keeper = open(dir.path());
        keeper.handle(&pick_up(1, 0)).unwrap();
        let before = keeper.book().clone();

        // Removing the directory fails the write even for root, who ignores permissions.
        let store_dir = dir.path().join("store");
        fs::remove_dir_all(&store_dir).unwrap();
        let failed = keeper.handle(&put_down(2, 0, 3.0)).unwrap_err();
        assert_eq!(
            failed.reply,
            MarkerReply {
                request_id: 2,
                status: MarkerReplyStatus::PersistFailed.into(),
                map_version: 2,
            }
        );
        assert!(
            failed.error.to_string().contains("cannot replace")
                && failed.error.to_string().contains("map.json"),
            "{}",
            failed.error
        );
        assert_eq!(*keeper.book(), before, "rolled back");
        assert!(
            keeper.book().applied().all(|a| a.request.request_id != 2),
            "a failed request is not remembered, so its retry is applied"
        );

        // The store comes back: the retry with the same id is applied, once.
        fs::create_dir_all(&store_dir).unwrap();
        let retried = keeper.handle(&put_down(2, 0, 3.0)).unwrap();
        assert!(retried.changed());
        assert_eq!(retried.reply().map_version, 3);
        let again = keeper.handle(&put_down(2, 0, 3.0)).unwrap();
        assert_eq!(again, Outcome::Repeated(retried.reply()));
        assert_eq!(keeper.store().load().unwrap().unwrap(), *keeper.book());
    }

    #[test]
    fn a_crash_loses_nothing_that_was_acknowledged() {
        let dir = tempfile::tempdir().unwrap();
        let mut keeper = open(dir.path());
        let mut replies = Vec::new();
        for (i, request) in [
            pick_up(10, 1),
            put_down(11, 1, 2.0),
            pick_up(12, 0),
            put_down(13, 0, 4.0),
            pick_up(14, 1),
        ]
        .iter()
        .enumerate()
        {
            let outcome = keeper.handle(request).unwrap();
            assert!(outcome.changed(), "request {i}: {outcome:?}");
            replies.push((*request, outcome.reply()));
        }
        let acknowledged = keeper.book().clone();
        let path = keeper.store().path().to_path_buf();
        // The "crash": no shutdown and nothing saved on the way out; the memory is simply gone.
        drop(keeper);

        let (mut reloaded, start) =
            Bookkeeper::open(Store::new(&path).unwrap(), None, Rules::default()).unwrap();
        assert_eq!(start, Start::Loaded);
        assert_eq!(*reloaded.book(), acknowledged);
        assert_eq!(reloaded.book().version(), INITIAL_VERSION + 5);
        assert_eq!(reloaded.book().in_gripper(), Some(1));
        assert_eq!(
            reloaded.book().message_now().markers,
            acknowledged.to_message(0).markers
        );
        // A client that restarted re-sends its requests: answered as before, nothing moves.
        for (request, reply) in replies {
            assert_eq!(reloaded.handle(&request).unwrap(), Outcome::Repeated(reply));
        }
        assert_eq!(*reloaded.book(), acknowledged);
    }
}
