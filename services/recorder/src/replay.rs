//! A recording published again: each message of the chosen channels sent on its topic as the
//! bytes it was recorded with (its own stamps inside), at the recorded pace or faster.
//!
//! The file is read as a stream ([`mcap::io::MessageReader`]: memory grows with a chunk, not
//! with the file), in file order, which is the order the recorder received the messages; the
//! pace follows their publish times (when they were received). A channel is replayed only when
//! the running binaries know it as it was recorded: its topic registered, its schema named by
//! the same versioned type name and holding the same layouts. Any other channel is skipped and
//! reported once, never sent. A message whose bytes make a sample its subscribers would refuse
//! (a tampered file) is counted and not sent ([`breadcrumb_interfaces::inject`]).
//!
//! A file that is not MCAP is refused before anything is sent. A file cut short (a recorder
//! killed mid-run) is replayed up to the last message that can be read, and the replay says so.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::Namespace;
use breadcrumb_interfaces::inject::{Inject, InjectError};
use breadcrumb_interfaces::registry::{TopicInfo, registry};
use breadcrumb_interfaces::tap::{Tap, Tapped};
use iceoryx2::prelude::ipc;
use mcap::McapError;

use crate::{MESSAGE_ENCODING, SCHEMA_ENCODING};

/// The longest record read from a file (a chunk, compressed or not, an attachment): past it
/// the file is refused there, so a hostile length field cannot make the reader allocate what it
/// claims. Well above what a recorder writes (chunks close at 8 MB, attachments at 64 MB).
pub const MAX_RECORD_BYTES: usize = 256 * 1024 * 1024;

/// The slowest pace `--rate` takes, a factor of the recorded one.
pub const MIN_RATE: f64 = 1e-3;

/// The longest wait between two messages replayed at the recorded pace: a longer gap in the
/// recording (a hostile publish time, a clock jump) is not waited out; the pace starts again
/// from the next message, and the replay says so.
pub const MAX_GAP: Duration = Duration::from_secs(10);

/// A stream reader of the recording `source` holds, with a limit on every record's length
/// ([`MAX_RECORD_BYTES`]) and each chunk's CRC checked before its messages are handed out.
pub fn reader<R: Read>(source: R) -> mcap::io::MessageReader<R> {
    mcap::io::MessageReader::new_with_options(
        source,
        mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(MAX_RECORD_BYTES)
            .with_prevalidate_chunk_crcs(true),
    )
}

/// The longest `--rate max` waits for the loop's answer to a frame ([`Replay::pace`]) before
/// it sends the next one: a frame the detector refuses has none.
pub const PACE_TIMEOUT: Duration = Duration::from_millis(500);

/// Frames in a row left unanswered after which `--rate max` stops waiting for answers (no loop
/// runs, or it died) and says so.
pub const PACE_GIVE_UP: u64 = 3;

/// The most answers read for one frame in one step: a flood on the answering topic does not
/// hold the replay.
const PACE_READS: usize = 1024;

/// The longest single wait for an answer inside [`Replay::step`]: a stop is seen between.
const PACE_NAP: Duration = Duration::from_millis(50);

/// How fast a recording is replayed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// This many times the recorded pace (1: as recorded).
    Times(f64),
    /// Without waiting: each message as soon as the one before was sent, but a frame not
    /// before the loop has answered the one before ([`Replay::pace`]).
    Max,
}

impl std::str::FromStr for Rate {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "max" {
            return Ok(Self::Max);
        }
        match s.parse::<f64>() {
            Ok(x) if x.is_finite() && x >= MIN_RATE => Ok(Self::Times(x)),
            _ => Err(format!(
                "{s:?}: a factor of the recorded pace from {MIN_RATE} (1: as recorded), or \"max\""
            )),
        }
    }
}

/// Why a replay stopped or could not start.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be opened or read.
    #[error("{}: {why}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What failed.
        why: String,
    },
    /// A topic could not be published.
    #[error("{0}")]
    Publish(String),
}

/// One replayed channel's counts.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChannelCount {
    /// The topic.
    pub topic: String,
    /// Messages sent.
    pub sent: u64,
    /// Messages whose bytes its subscribers would refuse: not sent.
    pub refused: u64,
}

/// A channel not replayed, and why.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Skipped {
    /// The channel's topic.
    pub topic: String,
    /// Why.
    pub why: String,
    /// Its messages in the file.
    pub messages: u64,
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReplaySummary {
    /// The channels replayed, in the order they were met.
    pub replayed: Vec<ChannelCount>,
    /// The channels skipped.
    pub skipped: Vec<Skipped>,
    /// Set when the file ends early: what was wrong where it stopped being readable.
    pub cut_short: Option<String>,
    /// At `--rate max`, how the consumers paced the frames ([`Replay::pace`]).
    pub paced: Option<PaceCount>,
}

/// How the consumers paced a replay at `--rate max`.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct PaceCount {
    /// The topic whose messages answer a frame (the loop's last stage).
    pub after: String,
    /// Frames answered before the next one was sent.
    pub answered: u64,
    /// Frames the next one followed after [`PACE_TIMEOUT`] without an answer.
    pub timed_out: u64,
    /// Set when the replay stopped waiting for answers, and why.
    pub stopped: Option<String>,
}

/// The pace of `--rate max` ([`Replay::pace`]).
struct Pace {
    /// The topic whose messages wait for an answer (the camera's frames), and its injector
    /// once its channel is met.
    bulk: String,
    bulk_route: Option<usize>,
    /// A tap on the topic that answers them.
    tap: Box<dyn Tap>,
    buffer: Vec<u8>,
    /// The stamp of the frame last sent and when it was, while its answer is awaited.
    awaited: Option<(u64, Instant)>,
    /// Frames in a row left unanswered.
    unanswered: u64,
    /// Set after [`PACE_GIVE_UP`] frames in a row without an answer: frames go without
    /// waiting until an answer comes again.
    gave_up: bool,
}

/// What one step of a replay did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// A message was sent (or counted as refused, or skipped with its channel).
    Sent,
    /// The next message is due in this long.
    Wait(Duration),
    /// The file is done.
    End,
}

#[derive(Clone, Copy)]
enum Route {
    Send(usize),
    Skip(usize),
}

/// A recording being replayed.
pub struct Replay<R: Read> {
    path: PathBuf,
    reader: mcap::io::MessageReader<R>,
    /// The next message, read and not yet due.
    pending: Option<mcap::Message<'static>>,
    routes: HashMap<u16, Route>,
    injectors: Vec<Box<dyn Inject>>,
    summary: ReplaySummary,
    rate: Rate,
    topics: Vec<String>,
    /// The first message's publish time and when it was sent.
    start: Option<(u64, Instant)>,
    /// When the publishers last handed their history to new subscribers.
    refreshed: Instant,
    /// The publish time of the last message sent.
    last_sent: Option<u64>,
    done: bool,
    pace: Option<Pace>,
}

/// How often the publishers hand their history (the marker map) to subscribers that came
/// since: a stage that starts after the map was replayed still gets it.
pub const HISTORY_REFRESH: Duration = Duration::from_millis(100);

impl Replay<BufReader<File>> {
    /// Opens `path` to replay the channels of `topics` (all of them if empty) at `rate`, and
    /// reads up to its first message: a file that is not MCAP is refused here.
    ///
    /// # Errors
    /// [`ReplayError::File`].
    pub fn open(path: &Path, topics: &[String], rate: Rate) -> Result<Self, ReplayError> {
        let file = File::open(path).map_err(|e| ReplayError::File {
            path: path.to_owned(),
            why: e.to_string(),
        })?;
        Self::new(path, BufReader::new(file), topics, rate)
    }
}

impl<R: Read> Replay<R> {
    /// A replay of the recording `source` reads (named `path` in what it says).
    ///
    /// # Errors
    /// [`ReplayError::File`]: not an MCAP file, or not one message in it can be read.
    pub fn new(path: &Path, source: R, topics: &[String], rate: Rate) -> Result<Self, ReplayError> {
        let mut replay = Self {
            path: path.to_owned(),
            reader: reader(source),
            pending: None,
            routes: HashMap::new(),
            injectors: Vec::new(),
            summary: ReplaySummary::default(),
            rate,
            topics: topics.to_vec(),
            start: None,
            refreshed: Instant::now(),
            last_sent: None,
            done: false,
            pace: None,
        };
        match replay.reader.next() {
            Some(Ok(m)) => replay.pending = Some(m),
            Some(Err(e)) => {
                return Err(ReplayError::File {
                    path: path.to_owned(),
                    why: describe(&e, 0),
                });
            }
            None => replay.done = true,
        }
        Ok(replay)
    }

    /// Sends the next message if it is due (opening its topic's publisher in namespace `ns`
    /// the first time its channel is met).
    ///
    /// # Errors
    /// [`ReplayError::Publish`]: a topic could not be opened or published on.
    pub fn step(
        &mut self,
        node: &iceoryx2::node::Node<ipc::Service>,
        ns: &Namespace,
    ) -> Result<Step, ReplayError> {
        if self.refreshed.elapsed() >= HISTORY_REFRESH {
            self.refreshed = Instant::now();
            for i in &self.injectors {
                i.update_connections()
                    .map_err(|e| ReplayError::Publish(e.to_string()))?;
            }
        }
        let Some(message) = self.pending.take() else {
            return Ok(Step::End);
        };
        let route = match self.routes.get(&message.channel.id) {
            Some(route) => *route,
            None => self.route(&message.channel, node, ns)?,
        };
        match route {
            Route::Skip(i) => self.summary.skipped[i].messages += 1,
            Route::Send(i) => {
                if let Some(wait) = self.due(message.publish_time) {
                    self.pending = Some(message);
                    return Ok(Step::Wait(wait));
                }
                let bulk = self.pace.as_ref().is_some_and(|p| p.bulk_route == Some(i));
                if bulk && self.awaiting()? {
                    self.pending = Some(message);
                    return Ok(Step::Wait(Duration::ZERO));
                }
                self.last_sent = Some(message.publish_time);
                let count = &mut self.summary.replayed[i];
                match self.injectors[i].send(&message.data) {
                    Ok(()) => {
                        count.sent += 1;
                        if bulk && let Some(p) = &mut self.pace {
                            p.awaited = Some((message.log_time, Instant::now()));
                        }
                    }
                    Err(
                        e @ (InjectError::Size { .. }
                        | InjectError::Invalid { .. }
                        | InjectError::Loan { .. }),
                    ) => {
                        count.refused += 1;
                        if count.refused % 1000 == 1 {
                            tracing::warn!(
                                "{}: message {}: {e} (not sent; {} refused on this topic)",
                                self.path.display(),
                                message.sequence,
                                count.refused
                            );
                        }
                    }
                    Err(InjectError::Transport(e)) => {
                        return Err(ReplayError::Publish(e.to_string()));
                    }
                }
            }
        }
        self.read_next();
        Ok(Step::Sent)
    }

    /// At `--rate max`, sends a message of topic `bulk` (the camera's frames) only once the
    /// loop has answered the one sent before: a message on `after` (the loop's last stage,
    /// `fusion/pose`, one per frame the detector takes) stamped at or after it, or
    /// [`PACE_TIMEOUT`] later. The re-run stages then see every frame, as fast as they take
    /// them, instead of the newest of a flood. The other topics are sent as they come. After
    /// [`PACE_GIVE_UP`] frames in a row without an answer the frames go without waiting (and
    /// the replay says so) until an answer comes again; when the file itself replays `after`,
    /// nothing is paced. A frame is matched by its recorded log time (the recorder's, the
    /// frame's own stamp): a file whose log times are not its frames' stamps is paced by the
    /// timeout at worst. Nothing is paced at a recorded pace.
    ///
    /// # Errors
    /// [`ReplayError::Publish`]: `after` cannot be tapped.
    pub fn pace(
        &mut self,
        node: &iceoryx2::node::Node<ipc::Service>,
        ns: &Namespace,
        bulk: &str,
        after: &TopicInfo,
    ) -> Result<(), ReplayError> {
        if self.rate != Rate::Max {
            return Ok(());
        }
        let open = after.tap.ok_or_else(|| {
            ReplayError::Publish(format!(
                "{}: a request service answers no frame",
                after.name
            ))
        })?;
        let tap = open(node, ns).map_err(|e| ReplayError::Publish(e.to_string()))?;
        self.pace = Some(Pace {
            bulk: bulk.to_owned(),
            bulk_route: self.summary.replayed.iter().position(|c| c.topic == bulk),
            tap,
            buffer: Vec::new(),
            awaited: None,
            unanswered: 0,
            gave_up: false,
        });
        self.summary.paced = Some(PaceCount {
            after: after.name.to_owned(),
            ..PaceCount::default()
        });
        Ok(())
    }

    /// Whether the frame sent last still awaits its answer; waits for it a while
    /// ([`PACE_NAP`]) if so.
    fn awaiting(&mut self) -> Result<bool, ReplayError> {
        let (Some(p), Some(count)) = (&mut self.pace, &mut self.summary.paced) else {
            return Ok(false);
        };
        let Some((stamp, sent)) = p.awaited else {
            return Ok(false);
        };
        // Bounded: a peer that floods the answering topic does not keep the replay here.
        for _ in 0..PACE_READS {
            let got = p
                .tap
                .next(&mut p.buffer)
                .map_err(|e| ReplayError::Publish(e.to_string()))?;
            match got {
                None => break,
                Some(Tapped::Refused { .. }) => {}
                Some(Tapped::Sample { stamp_ns, .. }) => {
                    if stamp_ns.is_some_and(|s| s >= stamp) {
                        p.awaited = None;
                        p.unanswered = 0;
                        count.answered += 1;
                        if p.gave_up {
                            p.gave_up = false;
                            tracing::info!(
                                "{}: {} answers again; the frames wait for it again",
                                self.path.display(),
                                count.after
                            );
                        }
                        return Ok(false);
                    }
                }
            }
        }
        if p.gave_up {
            p.awaited = None;
            return Ok(false);
        }
        let waited = sent.elapsed();
        if waited < PACE_TIMEOUT {
            // An answer that comes meanwhile wakes the wait; one that came between the
            // reads above and the wait left its wake-up pending, which ends it at once.
            let _ = p
                .tap
                .listener()
                .timed_wait(|_| {}, (PACE_TIMEOUT - waited).min(PACE_NAP));
            return Ok(true);
        }
        p.awaited = None;
        p.unanswered += 1;
        count.timed_out += 1;
        if p.unanswered >= PACE_GIVE_UP {
            let why = format!(
                "{} frames in a row without an answer on {} within {} ms: no loop answers; \
                 frames go without waiting until one does",
                p.unanswered,
                count.after,
                PACE_TIMEOUT.as_millis()
            );
            tracing::warn!("{}: {why}", self.path.display());
            count.stopped = Some(why);
            p.gave_up = true;
        }
        Ok(false)
    }

    /// How long until a message received at `publish_time` is due; `None`: now. A time that
    /// goes back from the message sent before is due at once; a gap of more than [`MAX_GAP`]
    /// after it (at this pace) is not waited out: the pace starts again from this message.
    fn due(&mut self, publish_time: u64) -> Option<Duration> {
        let Rate::Times(rate) = self.rate else {
            return None;
        };
        let now = Instant::now();
        let gap_s = self
            .last_sent
            .map_or(0.0, |p| (publish_time as f64 - p as f64) * 1e-9 / rate);
        if gap_s < 0.0 {
            return None;
        }
        let (t0, s0) = *self.start.get_or_insert((publish_time, now));
        let due = Duration::try_from_secs_f64(publish_time.saturating_sub(t0) as f64 * 1e-9 / rate)
            .ok()
            .and_then(|offset| s0.checked_add(offset));
        match due {
            Some(due) if gap_s <= MAX_GAP.as_secs_f64() => {
                Some(due.saturating_duration_since(now)).filter(|w| !w.is_zero())
            }
            _ => {
                tracing::warn!(
                    "{}: the recording's times jump {gap_s:.1} s ahead; replaying on from there \
                     without waiting it out",
                    self.path.display()
                );
                self.start = Some((publish_time, now));
                None
            }
        }
    }

    fn read_next(&mut self) {
        if self.done {
            return;
        }
        match self.reader.next() {
            Some(Ok(m)) => self.pending = Some(m),
            Some(Err(e)) => {
                let read: u64 = self
                    .summary
                    .replayed
                    .iter()
                    .map(|c| c.sent + c.refused)
                    .sum();
                let skipped: u64 = self.summary.skipped.iter().map(|s| s.messages).sum();
                let why = describe(&e, read + skipped);
                tracing::warn!("{}: {why}", self.path.display());
                self.summary.cut_short = Some(why);
                self.done = true;
            }
            None => self.done = true,
        }
    }

    /// Decides what to do with the messages of `channel`: replay them on its topic, or skip
    /// them, saying why once.
    fn route(
        &mut self,
        channel: &mcap::Channel<'_>,
        node: &iceoryx2::node::Node<ipc::Service>,
        ns: &Namespace,
    ) -> Result<Route, ReplayError> {
        let route = match self.replayable(channel) {
            Err(why) => {
                // A view is the recorder's picture of messages that are replayed: no news.
                if !is_view(channel)
                    && (self.topics.is_empty() || self.topics.contains(&channel.topic))
                {
                    tracing::warn!(
                        "{}: channel {}: {why}; skipped",
                        self.path.display(),
                        channel.topic
                    );
                }
                self.summary.skipped.push(Skipped {
                    topic: channel.topic.clone(),
                    why,
                    messages: 0,
                });
                Route::Skip(self.summary.skipped.len() - 1)
            }
            Ok(open) => {
                if let (Some(_), Some(count)) = (&self.pace, &mut self.summary.paced)
                    && count.after == channel.topic
                {
                    let why = format!(
                        "the file replays {} itself: the frames are not paced by it",
                        channel.topic
                    );
                    tracing::info!("{}: {why}", self.path.display());
                    count.stopped = Some(why);
                    self.pace = None;
                }
                let injector = open(node, ns).map_err(|e| ReplayError::Publish(e.to_string()))?;
                self.injectors.push(injector);
                if let Some(p) = &mut self.pace
                    && p.bulk == channel.topic
                {
                    p.bulk_route = Some(self.injectors.len() - 1);
                }
                self.summary.replayed.push(ChannelCount {
                    topic: channel.topic.clone(),
                    sent: 0,
                    refused: 0,
                });
                Route::Send(self.injectors.len() - 1)
            }
        };
        self.routes.insert(channel.id, route);
        Ok(route)
    }

    /// The injector of `channel`'s topic, if the running binaries know it as recorded.
    fn replayable(
        &self,
        channel: &mcap::Channel<'_>,
    ) -> Result<breadcrumb_interfaces::registry::Injector, String> {
        if !self.topics.is_empty() && !self.topics.contains(&channel.topic) {
            return Err("not among the topics asked for".to_owned());
        }
        if is_view(channel) {
            return Err(VIEW_SKIPPED.to_owned());
        }
        known(channel)?
            .inject
            .ok_or_else(|| "a request service, which is not replayed".to_owned())
    }

    /// What was replayed so far.
    #[must_use]
    pub fn summary(&self) -> &ReplaySummary {
        &self.summary
    }

    /// The summary, once done.
    #[must_use]
    pub fn finish(self) -> ReplaySummary {
        self.summary
    }
}

/// Why a view channel is skipped.
pub const VIEW_SKIPPED: &str =
    "a view (the recorder's picture of the recorded messages), not replayed";

/// Whether `channel` is one of the recorder's view channels ([`crate::Recording::add_views`]).
#[must_use]
pub fn is_view(channel: &mcap::Channel<'_>) -> bool {
    channel
        .metadata
        .get("kind")
        .is_some_and(|k| k == crate::VIEW_KIND)
}

/// The registry's entry of `channel`'s topic, if this build knows the channel as recorded: the
/// message encoding, the topic, the schema's versioned type name and its field layouts; else
/// why not, as a sentence.
///
/// # Errors
/// What differs.
pub fn known(channel: &mcap::Channel<'_>) -> Result<TopicInfo, String> {
    if channel.message_encoding != MESSAGE_ENCODING {
        return Err(format!(
            "message encoding {:?}, not {MESSAGE_ENCODING:?}",
            channel.message_encoding
        ));
    }
    let info = registry()
        .into_iter()
        .find(|i| i.name == channel.topic)
        .ok_or_else(|| "no such topic in this version of breadcrumb".to_owned())?;
    let schema = channel.schema.as_ref().ok_or("no schema")?;
    if schema.name != info.type_name {
        return Err(format!(
            "recorded as {}, which this version does not read (it has {})",
            schema.name, info.type_name
        ));
    }
    if schema.encoding != SCHEMA_ENCODING || !same_layouts(&info, &schema.data) {
        return Err(format!(
            "{} recorded with other field layouts than this build's",
            schema.name
        ));
    }
    Ok(info)
}

/// Whether the schema document `data` ([`SCHEMA_ENCODING`]) holds `info`'s layouts.
fn same_layouts(info: &TopicInfo, data: &[u8]) -> bool {
    let Ok(doc) = serde_json::from_slice::<serde_json::Value>(data) else {
        return false;
    };
    serde_json::to_value((info.layouts)()).is_ok_and(|mine| doc.get("layouts") == Some(&mine))
}

/// `e`, met after `read` messages, as a sentence.
#[must_use]
pub fn describe(e: &McapError, read: u64) -> String {
    match e {
        McapError::BadMagic if read == 0 => {
            "not an MCAP file (it does not start with MCAP's magic)".to_owned()
        }
        McapError::BadMagic => format!(
            "its closing magic is wrong (damaged at its end, or not written by a recorder): \
             {read} messages before it were read"
        ),
        McapError::UnexpectedEof | McapError::UnexpectedEoc => format!(
            "the file ends early (a recorder stopped without closing it?): {read} messages \
             before the cut were read"
        ),
        other => format!("unreadable after {read} messages: {other}"),
    }
}
