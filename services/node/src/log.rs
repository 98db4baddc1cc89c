//! Logs: one line per event on standard error, `<UTC time> <LEVEL> <service>: <message> <fields>`:
//!
//! ```text
//! 2026-12-15T09:30:00.123456Z  INFO fusion: attitude ahrs, alpha 0.02 m
//! 2026-12-15T09:30:04.001822Z  WARN camera: frame 41 late by 80 ms (3 more in the last 5 s)
//! ```
//!
//! The filter is `BREADCRUMB_LOG` (else `RUST_LOG`, else `info`), in `tracing`'s `EnvFilter` syntax
//! (`debug`, `warn,breadcrumb_fusion=trace`). The supervisor sets it per service from the graph
//! (`log = "debug"`) and from `breadcrumb up --log SERVICE=FILTER`, and writes each service's
//! standard error to `<run dir>/logs/<service>.log` as well as its own console.

use std::collections::HashMap;
use std::fmt;
use std::time::{Duration, Instant};

use tracing::{Event, Subscriber};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// The variable holding a service's log filter.
pub const LOG_ENV: &str = "BREADCRUMB_LOG";

/// The house line format.
struct Line {
    service: &'static str,
}

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        SystemTime.format_time(&mut writer)?;
        write!(
            writer,
            " {:>5} {}: ",
            event.metadata().level(),
            self.service
        )?;
        ctx.field_format().format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}

/// The filter from [`LOG_ENV`], else `RUST_LOG`, else `info`; with the text of a filter that did
/// not parse (then `info` holds).
fn filter() -> (EnvFilter, Option<String>) {
    let spec = std::env::var(LOG_ENV)
        .ok()
        .filter(|s| !s.trim().is_empty())
        .or_else(|| {
            std::env::var("RUST_LOG")
                .ok()
                .filter(|s| !s.trim().is_empty())
        });
    match spec {
        None => (EnvFilter::new("info"), None),
        Some(s) => match EnvFilter::try_new(&s) {
            Ok(f) => (f, None),
            Err(e) => (EnvFilter::new("info"), Some(format!("{s:?}: {e}"))),
        },
    }
}

/// Starts the logs of `service` (once per process; later calls do nothing).
pub fn init(service: &'static str) {
    let (filter, bad) = filter();
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .event_format(Line { service })
        .try_init()
        .is_ok();
    if installed && let Some(bad) = bad {
        tracing::warn!("{LOG_ENV} {bad}; logging at info");
    }
}

/// Warnings that repeat, logged at most once per period per key, with the count of the ones held
/// back: a camera that drops every frame says so every five seconds, not thirty times a second.
#[derive(Debug)]
pub struct Throttle {
    period: Duration,
    last: HashMap<&'static str, (Instant, u64)>,
    total: u64,
}

impl Default for Throttle {
    fn default() -> Self {
        Self::new(Duration::from_secs(5))
    }
}

impl Throttle {
    /// At most one line per `period` per key.
    #[must_use]
    pub fn new(period: Duration) -> Self {
        Self {
            period,
            last: HashMap::new(),
            total: 0,
        }
    }

    /// Logs `message` as a warning unless `key` was logged less than a period ago; returns
    /// whether it was logged.
    pub fn warn(&mut self, key: &'static str, message: impl fmt::Display) -> bool {
        self.total += 1;
        let now = Instant::now();
        match self.last.get_mut(key) {
            Some((at, held)) if now.duration_since(*at) < self.period => {
                *held += 1;
                false
            }
            Some((at, held)) => {
                let n = std::mem::take(held);
                *at = now;
                if n > 0 {
                    tracing::warn!("{message} ({n} more like it in the last {:?})", self.period);
                } else {
                    tracing::warn!("{message}");
                }
                true
            }
            None => {
                self.last.insert(key, (now, 0));
                tracing::warn!("{message}");
                true
            }
        }
    }

    /// Warnings asked for so far, the held-back ones included.
    #[must_use]
    pub fn total(&self) -> u64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_warning_is_held_back_per_key() {
        let mut t = Throttle::new(Duration::from_secs(3600));
        assert!(t.warn("late", "frame late"));
        assert!(!t.warn("late", "frame late"));
        assert!(!t.warn("late", "frame late"));
        assert!(t.warn("bad", "bad sample"));
        assert_eq!(t.total(), 4);
        let mut quick = Throttle::new(Duration::ZERO);
        assert!(quick.warn("late", "a"));
        assert!(quick.warn("late", "b"));
    }
}
