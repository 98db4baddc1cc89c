//! The recorder (issue 18): the graph's topics into one MCAP file.
//!
//! - One channel per topic. A message is the sample's bytes as they lie in shared memory
//!   ([`breadcrumb_interfaces::tap`]: every field bit for bit, padding zero; a slice sample its
//!   header's bytes then its elements'), so a replay publishes exactly what was sent.
//! - The channel's schema is named by the payload's versioned type name, encoded
//!   [`SCHEMA_ENCODING`]: the topic's field layouts from the registry (names, types, offsets,
//!   units), which any reader can decode a message with.
//! - Log time is the message's own monotonic stamp (its `stamp_ns` or `source_stamp_ns`), or the
//!   time it was taken for a type without one, never before the channel's latest (messages of
//!   several publishers come in the transport's order); publish time is when it was taken. The file's
//!   `clock` metadata pairs a monotonic and a wall-clock instant, taken together.
//! - Out of the loop's way ([`Recording::defer`]): the recorder binary reads the streams on a
//!   timer, waking no process of the loop, and the camera's frames only once the loop's pose
//!   has come after them, so copying, compressing and drawing a frame take the CPUs between
//!   frames.
//! - zstd chunks, each closed at least once a [`FLUSH_PERIOD`]: a recorder killed mid-run leaves
//!   a file readable up to its last closed chunk (MCAP keeps the schemas and channels inside the
//!   chunks, so the summary a killed writer never wrote is not needed).
//!
//! Beside the writer: [`replay`] publishes a recording again, [`contents`] says what one holds
//! (a recorder killed mid-run leaves it unfinished), [`place`] says where recordings go.
//!
//! - View channels ([`Recording::add_views`]): what [`breadcrumb_view`] makes of the recorded
//!   messages, in Foxglove's well-known schemas, so the file opens as a picture in Foxglove.
//! - Parts ([`Recording::set_max_bytes`]): a size cap closes a file and goes on in the next,
//!   each a whole recording. Request traffic arrives as the node runtime's journal, a stream.

pub mod contents;
pub mod place;
pub mod replay;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use breadcrumb_interfaces::monotonic_now_ns;
use breadcrumb_interfaces::registry::{TopicInfo, TopicKind};
use breadcrumb_interfaces::tap::{Tap, Tapped};
use breadcrumb_interfaces::topics::Origin;

/// How a message's bytes are to be read: the payload as it lies in memory on the recording
/// machine (little-endian, the compiler's `#[repr(C)]` layout given by the schema).
pub const MESSAGE_ENCODING: &str = "breadcrumb.repr_c.v1";

/// How a schema is written: JSON, `{"topic", "kind", "type_name", "layouts"}` with the layouts
/// of `breadcrumb topics --layouts`.
pub const SCHEMA_ENCODING: &str = "breadcrumb.layout.v1+json";

/// The `kind` in a view channel's metadata (a stream's is its topic kind).
pub const VIEW_KIND: &str = "view";

/// The MCAP profile of a breadcrumb recording.
pub const PROFILE: &str = "breadcrumb";

/// The longest a chunk stays open: what a killed recorder can lose.
pub const FLUSH_PERIOD: Duration = Duration::from_secs(1);

/// How old a chunk is when it closes: short of [`FLUSH_PERIOD`] by the time a message can wait
/// before it is written (a poll, and a frame's hold for its pose) and a poll after, so every
/// message is in the file within a [`FLUSH_PERIOD`] of when it came.
const CHUNK_AGE: Duration = Duration::from_millis(900);

/// zstd's fastest positive level: a frame's 1.5 MB compress in about a millisecond, which the
/// loop it shares two CPUs with does not feel (the default, 3, is about three times slower).
const ZSTD_LEVEL: u32 = 1;

/// How much the recorder lowers its own scheduling priority by default (`nice`): recording is
/// background work, and on a small computer the loop's stages must win the CPU when both want
/// it.
pub const DEFAULT_NICE: i32 = 10;

/// Lowers this thread's (and the threads it starts later) scheduling priority by `by` (0: as
/// it is). Any user may lower its own priority.
///
/// # Errors
/// The kernel refused, as one sentence.
pub fn lower_priority(by: i32) -> Result<(), String> {
    if by == 0 {
        return Ok(());
    }
    rustix::process::nice(by)
        .map(drop)
        .map_err(|e| format!("cannot lower the recorder's priority by {by}: {e}"))
}

/// The most samples of one topic a poll takes (a topic's subscriber buffer holds at most 64).
const MAX_PER_POLL: usize = 256;

/// Runs this thread (and the threads it starts later) only on CPU time nothing else wants:
/// Linux's `SCHED_IDLE`, which any user may choose for its own threads. Stronger than any
/// `nice`: the loop's stages never wait for the recorder, which in turn falls behind (and
/// counts what it missed) when the CPUs are busy.
///
/// # Errors
/// The kernel refused, as one sentence.
pub fn run_when_idle() -> Result<(), String> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: a system call on the calling thread (pid 0) with a valid parameter block.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &raw const param) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "cannot run the recorder at idle priority: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// The longest a deferred sample waits for the loop's pose ([`Recording::defer`]), from the
/// poll that first saw it: with the recorder's 20 ms poll, a frame no pose answers is read at
/// most 60 ms after it came, before a third frame of a camera up to 30 Hz pushes it out of its
/// two-deep buffer.
pub const DEFER_HOLD: Duration = Duration::from_millis(20);

/// The uncompressed size at which a chunk closes before its time is up.
const CHUNK_BYTES: u64 = 8 * 1024 * 1024;

/// What stops a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created (it exists, or its directory is missing or not writable).
    #[error("{}: cannot create the recording: {why}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// What failed.
        why: String,
    },
    /// Writing failed (a full disk): the file holds what was flushed before.
    #[error("{}: writing failed ({why}); the recording stops, the file keeps what was flushed before", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        why: String,
    },
    /// A topic could not be read.
    #[error("{topic}: {why}")]
    Read {
        /// The topic.
        topic: String,
        /// What failed.
        why: String,
    },
}

/// `e` with its causes: mcap says only "I/O error from writing" where the file system said
/// why (no space left on device).
fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.contains(&more) {
            text = format!("{text}: {more}");
        }
        cause = c.source();
    }
    text
}

/// One recorded topic's counts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicCount {
    /// The topic.
    pub topic: &'static str,
    /// Messages written.
    pub recorded: u64,
    /// Samples refused at the boundary (not written).
    pub refused: u64,
    /// Samples left out by the topic's decimation ([`Recording::add_every`]).
    pub decimated: u64,
    /// The numbers missing between the messages taken (recorded, decimated or refused) of each
    /// publisher, i.e. sent and not taken: a slice topic's own numbers ([`SEQUENCED`]), a value
    /// topic's publisher count ([`breadcrumb_interfaces::topics::MessageHeader`]). A jump in a
    /// count too large to be a loss is not counted.
    pub missing: u64,
}

/// The topics whose messages carry their publisher's count of the messages it sent: the
/// field, and on a topic of many publishers the field that tells them apart.
pub const SEQUENCED: [(&str, &str, Option<&str>); 4] = [
    ("camera/frames", "seq", None),
    ("camera/frame_truth", "frame_seq", None),
    ("node/health", "sequence", Some("service")),
    ("node/journal", "sequence", Some("service")),
];

/// The most publishers of one topic whose numbers are followed (a topic has at most 32).
const MAX_PUBLISHERS_TRACKED: usize = 64;

/// Where a sequenced topic's numbers lie in its messages, and the last one of each publisher.
struct Sequence {
    /// The `u64` sequence field's offset.
    at: usize,
    /// The publisher's field (offset, bytes), on a topic of many.
    key: Option<(usize, usize)>,
    last: BTreeMap<Vec<u8>, u64>,
}

impl Sequence {
    /// For `info`'s topic, if it is one of [`SEQUENCED`]: the message's struct is its value's,
    /// or a slice's header (the last layout), which the message starts with.
    fn of(info: &TopicInfo) -> Option<Self> {
        use breadcrumb_interfaces::layout::Shape;
        let (_, field, key) = SEQUENCED.iter().find(|(t, _, _)| *t == info.name)?;
        let layout = (info.layouts)().pop()?;
        let Shape::Struct { fields, .. } = &layout.shape else {
            return None;
        };
        let find = |name: &str| fields.iter().find(|f| f.name == name);
        let at = find(field)?.offset;
        let key = match key {
            Some(k) => {
                let f = find(k)?;
                Some((f.offset, f.layout.size))
            }
            None => None,
        };
        Some(Self {
            at,
            key,
            last: BTreeMap::new(),
        })
    }

    /// The numbers missing before `message` (0 for a publisher's first, or one that started
    /// again from a lower number).
    fn missing(&mut self, message: &[u8]) -> u64 {
        let Some(seq) = message
            .get(self.at..self.at + 8)
            .and_then(|b| b.try_into().ok())
            .map(u64::from_le_bytes)
        else {
            return 0;
        };
        let key = self
            .key
            .and_then(|(at, n)| message.get(at..at + n))
            .map(<[u8]>::to_vec)
            .unwrap_or_default();
        // A peer inventing publishers cannot grow this without bound: past the most a topic
        // has, the numbers start again.
        if self.last.len() >= MAX_PUBLISHERS_TRACKED && !self.last.contains_key(&key) {
            self.last.clear();
        }
        let before = self.last.insert(key, seq);
        match before {
            Some(b) if seq > b => seq - b - 1,
            _ => 0,
        }
    }
}

struct Channel {
    id: u16,
    count: TopicCount,
    sequence: u32,
    /// The latest log time written on the channel.
    last_log_time: u64,
    /// One sample in this many is written.
    every: u64,
    /// Samples taken so far (written or decimated).
    taken: u64,
    /// The channel's record, written again at the head of each part.
    schema_name: String,
    schema: Vec<u8>,
    metadata: BTreeMap<String, String>,
    /// A topic a late subscriber gets the latest of (a state: the map, the plan, the pose):
    /// its latest message is written again at the head of each part, so that every part
    /// holds the state it starts in.
    keeps_latest: bool,
    latest: Option<(mcap::records::MessageHeader, Vec<u8>)>,
    /// A sequenced topic's numbers, when every message is recorded (not decimated).
    numbers: Option<Sequence>,
    /// The last count of each of the topic's publishers ([`breadcrumb_interfaces::topics::MessageHeader`]).
    counts: Counts,
    /// Whether the topic has one publisher (its messages' MCAP sequence is then its count).
    one_publisher: bool,
}

impl Channel {
    /// The log time of a message stamped `stamp_ns`: its stamp, or the channel's latest log
    /// time if that is later. Messages of several publishers (heartbeats, the journal) are taken
    /// in the order the transport hands them out, not in their stamps' order; the message's
    /// bytes keep its own stamp.
    fn log_time(&mut self, stamp_ns: u64) -> u64 {
        self.last_log_time = self.last_log_time.max(stamp_ns);
        self.last_log_time
    }
}

/// The most publishers of one topic whose counts are followed: a hostile peer that makes
/// publishers without end makes no more memory grow.
const MAX_COUNTED_PUBLISHERS: usize = 256;

/// The largest jump in a publisher's count that is counted as missing messages (at 1 kHz,
/// more than four hours of them).
const MAX_GAP: u64 = 1 << 24;

/// The publishers' counts of a value topic ([`breadcrumb_interfaces::topics::MessageHeader`]): the last one of each.
#[derive(Default)]
struct Counts {
    last: std::collections::HashMap<u128, u64>,
}

impl Counts {
    /// How many messages its publisher sent before the one from `origin` that were not taken
    /// (a gap in the publisher's count); 0 for the first one of a publisher.
    fn missing(&mut self, origin: Origin) -> u64 {
        let Some(count) = origin.count else {
            return 0;
        };
        if self.last.len() >= MAX_COUNTED_PUBLISHERS && !self.last.contains_key(&origin.publisher) {
            // Publishers that came and went (restarts, or a peer that makes them without end):
            // start again from the ones that send now.
            self.last.clear();
        }
        match self.last.insert(origin.publisher, count) {
            // A jump no recorder falls behind by is no loss to count: a peer's count it
            // cannot trust.
            Some(before) if count > before && count - before <= MAX_GAP => count - before - 1,
            _ => 0,
        }
    }
}

/// A bulk topic (the camera's frames) read once the loop is done with its samples
/// ([`Recording::defer`]).
struct Deferral {
    /// The bulk topic's channel.
    bulk: usize,
    /// The channel of the loop's last stage (its pose), if it is recorded.
    pace: Option<usize>,
    /// When the bulk topic first woke the recorder since its samples were last read (its
    /// wake-ups are coalesced: how many samples wait is not known before they are read).
    since: Option<Instant>,
    /// The stamp of the newest bulk sample read: a pace message stamped after it answers a
    /// sample that waits (a pose carries its frame's stamp).
    last_stamp: u64,
    /// Whether a pace message stamped after `last_stamp` has come.
    answered: bool,
}

impl Deferral {
    fn woke(&mut self, n: usize) {
        if n > 0 {
            self.since.get_or_insert_with(Instant::now);
        }
    }

    /// Whether the waiting samples are read now: the loop has answered one of them (a pose
    /// of a frame newer than the last one read), or they have waited [`DEFER_HOLD`].
    fn due(&self, now: Instant) -> bool {
        self.since
            .is_some_and(|since| self.answered || now.duration_since(since) >= DEFER_HOLD)
    }

    /// A message of the pace topic, stamped `stamp_ns`, was taken.
    fn paced(&mut self, stamp_ns: Option<u64>) {
        if stamp_ns.is_some_and(|s| s > self.last_stamp) {
            self.answered = true;
        }
    }

    fn taken(&mut self) {
        self.since = None;
        self.answered = false;
    }
}

/// The view channels of a recording and what makes them.
struct ViewChannels {
    worker: breadcrumb_view::worker::ViewWorker,
    /// The MCAP channel of each of [`breadcrumb_view::channels`].
    ids: Vec<u16>,
    written: u64,
}

/// A recording being written: one file, or parts of at most [`Recording::set_max_bytes`] each.
pub struct Recording {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Vec<Channel>,
    views: Option<ViewChannels>,
    buffer: Vec<u8>,
    flushed: Instant,
    namespace: String,
    /// The first part's path; the others are named after it ([`part_path`]).
    first: PathBuf,
    /// The parts on disk, the current one last.
    parts: Vec<PathBuf>,
    /// The current part's number, from 0.
    part: usize,
    max_bytes: Option<u64>,
    /// The most parts kept on disk (the oldest removed): `None`, all.
    keep_parts: Option<usize>,
    /// Attachments, written into every part.
    attachments: Vec<(String, String, Vec<u8>)>,
    /// Earlier parts being closed.
    closing: Vec<std::thread::JoinHandle<Result<(), RecordError>>>,
    /// Stream messages written into the current part after its head.
    since_head: u64,
    /// The bulk topic read once the loop is done with its samples.
    deferral: Option<Deferral>,
}

/// The path of part `n` (from 0) of a recording whose first part is `first`:
/// `dive.mcap`, `dive.part-1.mcap`, `dive.part-2.mcap`...
#[must_use]
pub fn part_path(first: &Path, n: usize) -> PathBuf {
    if n == 0 {
        return first.to_owned();
    }
    let stem = first
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    first.with_file_name(format!("{stem}.part-{n}.mcap"))
}

/// Creates `path` (it must not exist; mode 0600, not through a symlink) and an MCAP writer on
/// it.
fn open_writer(path: &Path) -> Result<mcap::Writer<BufWriter<File>>, RecordError> {
    use std::os::unix::fs::OpenOptionsExt as _;
    let create = |why: String| RecordError::Create {
        path: path.to_owned(),
        why,
    };
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| create(chain(&e)))?;
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(ZSTD_LEVEL)
        .chunk_size(Some(CHUNK_BYTES))
        .profile(PROFILE)
        .create(BufWriter::new(file))
        .map_err(|e| create(chain(&e)))
}

/// Writes `writer`'s summary and footer and syncs its file.
fn close_writer(writer: mcap::Writer<BufWriter<File>>, path: &Path) -> Result<(), RecordError> {
    let fail = |why: String| RecordError::Write {
        path: path.to_owned(),
        why,
    };
    let mut writer = writer;
    writer.finish().map_err(|e| fail(chain(&e)))?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| fail(chain(e.error())))?;
    file.sync_all().map_err(|e| fail(chain(&e)))
}

/// The schema document of `info` ([`SCHEMA_ENCODING`]).
#[must_use]
pub fn schema_of(info: &TopicInfo) -> serde_json::Value {
    serde_json::json!({
        "topic": info.name,
        "kind": info.kind.name(),
        "type_name": info.type_name,
        "layouts": (info.layouts)(),
    })
}

/// Nanoseconds since the Unix epoch now (0 before it).
#[must_use]
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The view channels ([`breadcrumb_view::channels`]) added to `writer`: their ids, in order.
fn add_view_channels(
    writer: &mut mcap::Writer<BufWriter<File>>,
    path: &Path,
) -> Result<Vec<u16>, RecordError> {
    let fail = |e: mcap::McapError| RecordError::Write {
        path: path.to_owned(),
        why: chain(&e),
    };
    let mut ids = Vec::new();
    for c in breadcrumb_view::channels() {
        let schema = writer
            .add_schema(&c.schema_name, &c.schema_encoding, &c.schema_data)
            .map_err(fail)?;
        let metadata = BTreeMap::from([("kind".to_owned(), VIEW_KIND.to_owned())]);
        ids.push(
            writer
                .add_channel(schema, c.topic, c.message_encoding, &metadata)
                .map_err(fail)?,
        );
    }
    Ok(ids)
}

impl Recording {
    /// Creates `path` (it must not exist; mode 0600, not through a symlink) for a recording of
    /// namespace `namespace`, with the file's `breadcrumb` and `clock` metadata.
    ///
    /// # Errors
    /// [`RecordError::Create`].
    pub fn create(path: &Path, namespace: &str) -> Result<Self, RecordError> {
        let writer = open_writer(path)?;
        let mut r = Self {
            path: path.to_owned(),
            writer,
            channels: Vec::new(),
            views: None,
            buffer: Vec::new(),
            flushed: Instant::now(),
            namespace: namespace.to_owned(),
            first: path.to_owned(),
            parts: vec![path.to_owned()],
            part: 0,
            max_bytes: None,
            keep_parts: None,
            attachments: Vec::new(),
            closing: Vec::new(),
            since_head: 0,
            deferral: None,
        };
        r.head().map_err(|e| RecordError::Create {
            path: path.to_owned(),
            why: chain(&e),
        })?;
        Ok(r)
    }

    /// Closes the file and goes on in a new part once a file holds `max_bytes` (checked as each
    /// chunk is closed, so a part may pass it by a chunk), keeping at most `keep_parts` parts
    /// on disk (the oldest removed first; `None`: every part). Each part is a whole
    /// recording: its metadata (`part` says which), attachments, every channel and the latest
    /// message of each state topic.
    pub fn set_max_bytes(&mut self, max_bytes: Option<u64>, keep_parts: Option<usize>) {
        self.max_bytes = max_bytes.map(|b| b.max(1));
        self.keep_parts = keep_parts.map(|k| k.max(1));
    }

    /// The parts on disk, the current one last (one without a size cap).
    #[must_use]
    pub fn parts(&self) -> &[PathBuf] {
        &self.parts
    }

    /// The head of the current part: its metadata and attachments, then (in a later part)
    /// every channel again and the latest message of each state topic.
    fn head(&mut self) -> Result<(), RecordError> {
        self.since_head = 0;
        let (monotonic, unix) = (monotonic_now_ns(), unix_now_ns());
        let part = self.part;
        self.metadata(
            "breadcrumb",
            &[
                ("version", env!("CARGO_PKG_VERSION").to_owned()),
                ("namespace", self.namespace.clone()),
                ("message_encoding", MESSAGE_ENCODING.to_owned()),
                ("schema_encoding", SCHEMA_ENCODING.to_owned()),
                ("part", part.to_string()),
            ],
        )?;
        self.metadata(
            "clock",
            &[
                ("monotonic_ns", monotonic.to_string()),
                ("unix_ns", unix.to_string()),
            ],
        )?;
        for (name, media_type, data) in std::mem::take(&mut self.attachments) {
            self.write_attachment(&name, &media_type, &data)?;
            self.attachments.push((name, media_type, data));
        }
        for i in 0..self.channels.len() {
            let ch = &self.channels[i];
            let schema_id = self
                .writer
                .add_schema(&ch.schema_name, SCHEMA_ENCODING, &ch.schema)
                .map_err(|e| self.write_error(e))?;
            let id = self
                .writer
                .add_channel(schema_id, ch.count.topic, MESSAGE_ENCODING, &ch.metadata)
                .map_err(|e| self.write_error(e))?;
            let ch = &mut self.channels[i];
            ch.id = id;
            if let Some((mut header, data)) = ch.latest.take() {
                header.channel_id = id;
                let written = self.writer.write_to_known_channel(&header, &data);
                self.channels[i].latest = Some((header, data));
                written.map_err(|e| self.write_error(e))?;
            }
        }
        if let Some(v) = &mut self.views {
            v.ids = add_view_channels(&mut self.writer, &self.path)?;
            v.worker.redraw();
        }
        Ok(())
    }

    /// Closes the current part and opens the next one.
    fn rotate(&mut self) -> Result<(), RecordError> {
        // A part left by an earlier recording of the same name is stepped over, not refused.
        let mut n = self.part + 1;
        while std::fs::symlink_metadata(part_path(&self.first, n)).is_ok() {
            n += 1;
        }
        let next = part_path(&self.first, n);
        let writer = open_writer(&next)?;
        self.parts.push(next.clone());
        self.part = n;
        let old = std::mem::replace(&mut self.writer, writer);
        let old_path = std::mem::replace(&mut self.path, next);
        // Closed on a thread: its summary and the sync of up to a part's size take seconds on
        // slow storage, longer than the topics' buffers hold.
        let closing = old_path.clone();
        self.closing.push(
            std::thread::Builder::new()
                .name("close-part".to_owned())
                .spawn(move || close_writer(old, &closing))
                .map_err(|e| self.write_error(e))?,
        );
        self.head()?;
        tracing::info!(
            "{} reached the size cap; the recording goes on in {}",
            old_path.display(),
            self.path.display()
        );
        if let Some(keep) = self.keep_parts {
            while self.parts.len() > keep {
                let oldest = self.parts.remove(0);
                match std::fs::remove_file(&oldest) {
                    Ok(()) => tracing::info!("removed {} (--keep-parts {keep})", oldest.display()),
                    Err(e) => tracing::warn!("cannot remove {}: {e}", oldest.display()),
                }
            }
        }
        Ok(())
    }

    fn write_error(&self, e: impl std::error::Error) -> RecordError {
        RecordError::Write {
            path: self.path.clone(),
            why: chain(&e),
        }
    }

    /// A metadata record `name` of `pairs`.
    ///
    /// # Errors
    /// [`RecordError::Write`].
    pub fn metadata(&mut self, name: &str, pairs: &[(&str, String)]) -> Result<(), RecordError> {
        let metadata = pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect();
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_owned(),
                metadata,
            })
            .map_err(|e| self.write_error(e))
    }

    /// A file kept in the recording (the graph, a calibration) as an attachment `name`.
    ///
    /// # Errors
    /// [`RecordError::Write`].
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
        self.write_attachment(name, media_type, data)?;
        self.attachments
            .push((name.to_owned(), media_type.to_owned(), data.to_vec()));
        Ok(())
    }

    fn write_attachment(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let now = unix_now_ns();
        self.writer
            .attach(&mcap::Attachment {
                log_time: now,
                create_time: now,
                name: name.to_owned(),
                media_type: media_type.to_owned(),
                data: Cow::Borrowed(data),
            })
            .map_err(|e| self.write_error(e))
    }

    /// A channel for `info`'s topic; the taps given to [`Self::poll`] follow the order of the
    /// channels added.
    ///
    /// # Errors
    /// [`RecordError::Write`]; [`RecordError::Read`] for a request topic (not a stream).
    pub fn add(&mut self, info: &TopicInfo) -> Result<(), RecordError> {
        self.add_every(info, 1)
    }

    /// As [`Self::add`], writing one sample in `every` (the first, then every `every`-th; the
    /// others counted as decimated): frames once a second, say. The channel's metadata says so.
    ///
    /// # Errors
    /// As [`Self::add`].
    pub fn add_every(&mut self, info: &TopicInfo, every: u64) -> Result<(), RecordError> {
        let every = every.max(1);
        if info.kind == TopicKind::RequestResponse {
            return Err(RecordError::Read {
                topic: info.name.to_owned(),
                why: "a request service is not a stream a recorder can read".to_owned(),
            });
        }
        let schema = serde_json::to_vec(&schema_of(info)).map_err(|e| self.write_error(e))?;
        let schema_id = self
            .writer
            .add_schema(&info.type_name, SCHEMA_ENCODING, &schema)
            .map_err(|e| self.write_error(e))?;
        let metadata = BTreeMap::from([
            ("kind".to_owned(), info.kind.name().to_owned()),
            ("every".to_owned(), every.to_string()),
        ]);
        let id = self
            .writer
            .add_channel(schema_id, info.name, MESSAGE_ENCODING, &metadata)
            .map_err(|e| self.write_error(e))?;
        self.channels.push(Channel {
            id,
            count: TopicCount {
                topic: info.name,
                recorded: 0,
                refused: 0,
                decimated: 0,
                missing: 0,
            },
            sequence: 0,
            last_log_time: 0,
            every,
            taken: 0,
            schema_name: info.type_name.clone(),
            schema,
            metadata,
            // A state of one publisher (of many, the latest would be one of theirs).
            keeps_latest: info
                .qos
                .is_some_and(|q| q.history_size > 0 && q.max_publishers == 1),
            latest: None,
            numbers: if every == 1 { Sequence::of(info) } else { None },
            counts: Counts::default(),
            one_publisher: info.qos.is_some_and(|q| q.max_publishers == 1),
        });
        Ok(())
    }

    /// Reads the added topic `bulk` (the camera's frames) only once the loop is done with its
    /// samples: after a message on the added topic `pace` (the loop's last stage, the fused
    /// pose, which carries its frame's stamp) stamped after the newest `bulk` sample read so
    /// far, or [`DEFER_HOLD`] after the poll that first saw them. Copying, compressing and
    /// drawing a frame then takes the CPUs between frames, not the ones the loop's stages want
    /// while a frame goes through them. A sample's publish time (when it was received) is then
    /// the time it was read. With no pose after them, the frames of a camera faster than about
    /// 30 Hz (at a 20 ms poll, with the frames' two-deep buffer) can be pushed out before they
    /// are read, and are counted missing. Whether `bulk` is recorded (nothing is deferred
    /// otherwise).
    pub fn defer(&mut self, bulk: &TopicInfo, pace: Option<&str>) -> bool {
        let find = |name: &str| self.channels.iter().position(|c| c.count.topic == name);
        let Some(i) = find(bulk.name) else {
            return false;
        };
        self.deferral = Some(Deferral {
            bulk: i,
            pace: pace.and_then(find),
            since: None,
            last_stamp: 0,
            answered: false,
        });
        true
    }

    /// Adds the view channels ([`breadcrumb_view::channels`]): from now on each recorded message
    /// a view is made of also writes its view messages, stamped as it is.
    ///
    /// # Errors
    /// [`RecordError::Write`].
    pub fn add_views(&mut self, settings: breadcrumb_view::Settings) -> Result<(), RecordError> {
        let ids = add_view_channels(&mut self.writer, &self.path)?;
        let worker = breadcrumb_view::worker::ViewWorker::start(settings)
            .map_err(|e| self.write_error(e))?;
        self.views = Some(ViewChannels {
            worker,
            ids,
            written: 0,
        });
        Ok(())
    }

    /// The view messages written so far, what the camera's images cost, and the messages left
    /// out of the views because their thread was behind; `None` without views.
    #[must_use]
    pub fn view_counts(&self) -> Option<(u64, breadcrumb_view::ImageCost, u64)> {
        self.views
            .as_ref()
            .map(|v| (v.written, v.worker.cost(), v.worker.behind))
    }

    /// Lets the views' thread make what it holds and writes it (once the topics are drained;
    /// [`Self::finish`] does it too); no view is made after it.
    ///
    /// # Errors
    /// [`RecordError::Write`].
    pub fn finish_views(&mut self) -> Result<(), RecordError> {
        let made = self
            .views
            .as_mut()
            .map(|v| v.worker.finish())
            .unwrap_or_default();
        self.write_views(made)
    }

    /// Hands the message in the buffer to the views' thread.
    fn offer_view(&mut self, topic: &'static str, received: u64) {
        if let Some(v) = &mut self.views {
            v.worker.offer(topic, &self.buffer, received);
        }
    }

    /// Writes the view messages the views' thread has made (`made`).
    fn write_views(&mut self, made: Vec<breadcrumb_view::worker::Made>) -> Result<(), RecordError> {
        let Some(v) = &mut self.views else {
            return Ok(());
        };
        for (messages, received) in made {
            for m in messages {
                let header = mcap::records::MessageHeader {
                    channel_id: v.ids[m.channel],
                    sequence: u32::try_from(v.written).unwrap_or(u32::MAX),
                    log_time: m.log_time_ns,
                    publish_time: received,
                };
                self.writer
                    .write_to_known_channel(&header, &m.data)
                    .map_err(|e| RecordError::Write {
                        path: self.path.clone(),
                        why: chain(&e),
                    })?;
                v.written += 1;
            }
        }
        Ok(())
    }

    /// Writes every sample the taps hold (`taps[i]` the tap of the `i`-th channel added), but
    /// a deferred topic's before the loop is done with them ([`Self::defer`]), and closes the
    /// chunk if it is [`FLUSH_PERIOD`] old; how many it wrote. A refused sample is counted and
    /// logged (the first one of a topic, then every thousandth).
    ///
    /// # Errors
    /// [`RecordError::Write`], [`RecordError::Read`].
    pub fn poll(&mut self, taps: &[Box<dyn Tap>]) -> Result<usize, RecordError> {
        self.poll_taps(taps, false)
    }

    /// As [`Self::poll`], a deferred topic's samples too, whether or not the loop is done with
    /// them: the last poll before [`Self::finish`].
    ///
    /// # Errors
    /// As [`Self::poll`].
    pub fn poll_all(&mut self, taps: &[Box<dyn Tap>]) -> Result<usize, RecordError> {
        self.poll_taps(taps, true)
    }

    fn poll_taps(&mut self, taps: &[Box<dyn Tap>], all: bool) -> Result<usize, RecordError> {
        assert_eq!(taps.len(), self.channels.len(), "one tap per channel");
        let deferred = self.deferral.as_ref().map(|d| d.bulk);
        for (i, tap) in taps.iter().enumerate() {
            // A wake-up that cannot be read is taken as one: a deferred sample is then read
            // at the latest a hold later.
            let woke = tap.drain().unwrap_or(1);
            if Some(i) == deferred
                && let Some(d) = &mut self.deferral
            {
                d.woke(woke);
            }
        }
        let mut written = 0;
        for (i, tap) in taps.iter().enumerate() {
            if Some(i) != deferred {
                written += self.take(i, tap.as_ref())?;
            }
        }
        if let Some(d) = &mut self.deferral
            && (all || d.due(Instant::now()))
        {
            d.taken();
            let bulk = d.bulk;
            written += self.take(bulk, taps[bulk].as_ref())?;
        }
        let made = self
            .views
            .as_ref()
            .map(|v| v.worker.ready())
            .unwrap_or_default();
        self.write_views(made)?;
        if self.flushed.elapsed() >= CHUNK_AGE {
            self.flush()?;
        }
        Ok(written)
    }

    /// Writes the samples channel `i`'s tap holds (at most [`MAX_PER_POLL`]); how many.
    fn take(&mut self, i: usize, tap: &dyn Tap) -> Result<usize, RecordError> {
        let mut written = 0;
        // A topic flooded faster than it is written is not let starve the others: the rest
        // waits for the next poll (the period's timer at the latest).
        for _ in 0..MAX_PER_POLL {
            let ch = &mut self.channels[i];
            // A sample the decimation leaves out is checked and counted, never copied.
            let keep = ch.taken.is_multiple_of(ch.every);
            let got = if keep {
                tap.next(&mut self.buffer)
            } else {
                tap.skip()
            };
            let got = got.map_err(|e| RecordError::Read {
                topic: tap.topic().to_owned(),
                why: chain(&e),
            })?;
            match got {
                None => break,
                Some(Tapped::Refused { refusal: r, origin }) => {
                    // Refused is not missing: its number is taken, so no gap follows it.
                    if let Some(o) = origin {
                        let _ = ch.counts.missing(o);
                    }
                    ch.count.refused += 1;
                    if ch.count.refused % 1000 == 1 {
                        tracing::warn!(
                            "{r} (not recorded; {} refused on this topic)",
                            ch.count.refused
                        );
                    }
                }
                Some(Tapped::Sample { stamp_ns, origin }) => {
                    ch.taken += 1;
                    if let Some(d) = &mut self.deferral {
                        if d.pace == Some(i) {
                            d.paced(stamp_ns);
                        } else if d.bulk == i
                            && let Some(s) = stamp_ns
                        {
                            d.last_stamp = d.last_stamp.max(s);
                        }
                    }
                    // A gap in a publisher's count (a value topic's header), where the
                    // message carries no number of its own the recorder checks instead.
                    if ch.numbers.is_none()
                        && let Some(o) = origin
                    {
                        ch.count.missing = ch.count.missing.saturating_add(ch.counts.missing(o));
                    }
                    if !keep {
                        ch.count.decimated += 1;
                        continue;
                    }
                    let received = monotonic_now_ns();
                    // A topic of one publisher: the message's sequence is that publisher's
                    // count, so a reader sees what it sent and what the file lacks.
                    let sequence = match origin.and_then(|o| o.count) {
                        Some(count) if ch.one_publisher => count as u32,
                        _ => ch.sequence,
                    };
                    let header = mcap::records::MessageHeader {
                        channel_id: ch.id,
                        sequence,
                        log_time: ch.log_time(stamp_ns.unwrap_or(received)),
                        publish_time: received,
                    };
                    self.writer
                        .write_to_known_channel(&header, &self.buffer)
                        .map_err(|e| RecordError::Write {
                            path: self.path.clone(),
                            why: chain(&e),
                        })?;
                    ch.sequence = ch.sequence.wrapping_add(1);
                    ch.count.recorded += 1;
                    self.since_head += 1;
                    if let Some(numbers) = &mut ch.numbers {
                        ch.count.missing = ch
                            .count
                            .missing
                            .saturating_add(numbers.missing(&self.buffer));
                    }
                    if ch.keeps_latest {
                        let latest = ch.latest.get_or_insert_with(|| (header, Vec::new()));
                        latest.0 = header;
                        latest.1.clone_from(&self.buffer);
                    }
                    written += 1;
                    self.offer_view(tap.topic(), received);
                }
            }
        }
        Ok(written)
    }

    /// Closes the chunk and hands it to the file.
    ///
    /// # Errors
    /// [`RecordError::Write`].
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush().map_err(|e| self.write_error(e))?;
        self.flushed = Instant::now();
        if let Some(max) = self.max_bytes {
            // The chunk is in the file's buffer: what the file holds, near enough.
            let len = self.writer_position();
            // Not before a message follows the head: a cap below the head's size (the
            // attachments) would otherwise make a part a second.
            if len >= max && self.since_head > 0 {
                self.rotate()?;
            }
        }
        Ok(())
    }

    /// The bytes written to the current part so far (its file's length once buffered bytes
    /// land).
    fn writer_position(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }

    /// Each topic's counts so far.
    #[must_use]
    pub fn counts(&self) -> Vec<TopicCount> {
        self.channels.iter().map(|c| c.count.clone()).collect()
    }

    /// Writes the summary and the footer and syncs the file; each topic's counts.
    ///
    /// # Errors
    /// [`RecordError::Write`].
    pub fn finish(mut self) -> Result<Vec<TopicCount>, RecordError> {
        self.finish_views()?;
        let counts = self.counts();
        // What was taken and left, for a reader to hold the file to (the `recorder` record).
        let pairs: Vec<(&str, String)> = counts
            .iter()
            .map(|c| {
                let text = serde_json::json!({
                    "recorded": c.recorded, "refused": c.refused,
                    "decimated": c.decimated, "missing": c.missing,
                })
                .to_string();
                (c.topic, text)
            })
            .collect();
        self.metadata("recorder", &pairs)?;
        close_writer(self.writer, &self.path)?;
        Ok(counts)
    }
}

#[cfg(test)]
mod tests;
