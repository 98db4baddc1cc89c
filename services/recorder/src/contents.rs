//! What a recording holds, read as a stream with the `mcap` crate: per channel, how many
//! messages and the log times they span; whether the file was finished (its summary and end
//! written) or was cut short, as a recorder that was killed leaves it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use crate::replay::{ReplayError, describe, reader};

/// One channel's messages in a recording.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChannelContents {
    /// The topic.
    pub topic: String,
    /// The schema's name: the payload's versioned type name.
    pub type_name: String,
    /// Messages that can be read.
    pub messages: u64,
    /// The first and the last message's log time (its own monotonic stamp), nanoseconds.
    pub first_log_time_ns: u64,
    /// See `first_log_time_ns`.
    pub last_log_time_ns: u64,
}

/// What a recording holds.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Contents {
    /// Whether the recorder finished the file (its summary and closing magic are there).
    pub complete: bool,
    /// Messages that can be read, all channels.
    pub messages: u64,
    /// Each channel with a message, by topic.
    pub channels: Vec<ChannelContents>,
    /// Where a file that was not finished stops being readable, and why.
    pub cut_short: Option<String>,
}

/// Reads `path` through and says what it holds.
///
/// # Errors
/// [`ReplayError::File`]: it cannot be opened, or is not MCAP.
pub fn inspect(path: &Path) -> Result<Contents, ReplayError> {
    let fail = |why: String| ReplayError::File {
        path: path.to_owned(),
        why,
    };
    let file = File::open(path).map_err(|e| fail(e.to_string()))?;
    let mut channels: BTreeMap<String, ChannelContents> = BTreeMap::new();
    let mut messages = 0u64;
    let mut cut_short = None;
    for message in reader(BufReader::new(file)) {
        let m = match message {
            Ok(m) => m,
            Err(e @ mcap::McapError::BadMagic) if messages == 0 => {
                return Err(fail(describe(&e, 0)));
            }
            Err(e) => {
                cut_short = Some(describe(&e, messages));
                break;
            }
        };
        messages += 1;
        let c = channels
            .entry(m.channel.topic.clone())
            .or_insert_with(|| ChannelContents {
                topic: m.channel.topic.clone(),
                type_name: m
                    .channel
                    .schema
                    .as_ref()
                    .map_or_else(String::new, |s| s.name.clone()),
                messages: 0,
                first_log_time_ns: m.log_time,
                last_log_time_ns: m.log_time,
            });
        c.messages += 1;
        c.first_log_time_ns = c.first_log_time_ns.min(m.log_time);
        c.last_log_time_ns = c.last_log_time_ns.max(m.log_time);
    }
    Ok(Contents {
        complete: cut_short.is_none(),
        messages,
        channels: channels.into_values().collect(),
        cut_short,
    })
}
