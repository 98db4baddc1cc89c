//! `breadcrumb status`: the services of a running graph (its status file,
//! [`breadcrumb_runtime::status`]), every node's health from `node/health`, and the rate of every
//! topic ([`breadcrumb_runtime::rates`]).

use std::time::Duration;

use breadcrumb_interfaces::topics::HEALTH;
use breadcrumb_interfaces::{Namespace, NodeHealth, monotonic_now_ns};
use breadcrumb_runtime::rates::RateCounter;
use breadcrumb_runtime::status::{
    StatusError, process_alive, read_status_file, run_dir, status_file_in,
};
use iceoryx2_bb_container::string::String as _;
use iceoryx2_bb_container::vector::Vector as _;
use serde_json::{Value, json};

use crate::failure::Failure;

/// Longest measurement of `breadcrumb status`, seconds.
const MAX_SECONDS: f64 = 3600.0;

fn seconds_arg(s: &str) -> Result<f64, String> {
    let v = crate::args::positive(s)?;
    if v > MAX_SECONDS {
        return Err(format!("must be at most {MAX_SECONDS}, got {v}"));
    }
    Ok(v)
}

/// `breadcrumb status`: the services of a running graph and the rate of every topic.
#[derive(Debug, clap::Args)]
pub(crate) struct StatusArgs {
    /// The graph's namespace.
    #[arg(long, value_name = "NS", default_value = "breadcrumb", value_parser = crate::args::namespace)]
    namespace: Namespace,
    /// How long to count each topic's samples, seconds.
    #[arg(long, value_name = "S", default_value_t = 1.0, value_parser = seconds_arg)]
    seconds: f64,
}

/// Runs `breadcrumb status`.
pub(crate) fn run(args: &StatusArgs) -> Result<Value, Failure> {
    // iceoryx2's warnings (no config file: defaults used) are noise here; IOX2_LOG_LEVEL wins.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let ns = &args.namespace;
    let dir = run_dir(ns).map_err(|e| match e {
        StatusError::Private(why) => Failure::Run(why.to_string()),
        other => Failure::bad("--namespace", other),
    })?;
    let path = status_file_in(&dir);
    let status = match read_status_file(&path) {
        Ok(s) => s,
        Err(StatusError::Missing { path }) => {
            return Err(Failure::Run(format!(
                "no graph is running in namespace {} (no status file {path})",
                ns.as_str()
            )));
        }
        Err(e) => return Err(Failure::Run(e.to_string())),
    };
    if !process_alive(status.supervisor_pid) {
        return Err(Failure::Run(format!(
            "the graph in namespace {} is not running: its supervisor (pid {}) is gone; stale status file {}",
            ns.as_str(),
            status.supervisor_pid,
            path.display()
        )));
    }

    let node_name = format!("status-{}", std::process::id());
    let node = breadcrumb_interfaces::process::node(&node_name)
        .map_err(|e| Failure::Run(format!("cannot create the iceoryx2 node {node_name}: {e}")))?;
    // Every node's heartbeat (history gives each node's last one at once).
    let health = HEALTH
        .subscriber(&node, ns)
        .map_err(|e| Failure::Run(e.to_string()))?;
    let mut counter = RateCounter::open(&node, ns);
    let elapsed = counter
        .measure(&node, Duration::from_secs_f64(args.seconds))
        .map_err(|e| Failure::Run(e.to_string()))?;
    let elapsed_s = elapsed.as_secs_f64().max(f64::MIN_POSITIVE);
    let topics: Vec<Value> = counter
        .rates()
        .into_iter()
        .map(|r| {
            let rate_hz = (r.samples as f64 / elapsed_s * 1000.0).round() / 1000.0;
            let mut t = json!({"name": r.name, "rate_hz": rate_hz, "samples": r.samples});
            if let (Some(e), Some(obj)) = (r.error, t.as_object_mut()) {
                obj.insert("error".to_owned(), Value::from(e));
            }
            t
        })
        .collect();
    drop(counter);
    let mut latest: std::collections::BTreeMap<(String, u32), NodeHealth> = Default::default();
    while let Some(h) = health.receive().map_err(|e| Failure::Run(e.to_string()))? {
        let Some(h) = h.ok() else { continue };
        let key = (h.service.as_str().to_owned(), h.pid);
        if latest
            .get(&key)
            .is_none_or(|old| h.sequence >= old.sequence)
        {
            latest.insert(key, h);
        }
    }
    let now = monotonic_now_ns();
    let nodes: Vec<Value> = latest.values().map(|h| health_json(h, now)).collect();
    let mut services =
        serde_json::to_value(&status.services).map_err(|e| Failure::Run(format!("status: {e}")))?;
    let beats: Vec<&NodeHealth> = latest.values().collect();
    mark_stalled(&mut services, &beats, now, elapsed);
    Ok(json!({
        "namespace": status.namespace,
        "services": services,
        "topics": topics,
        "nodes": nodes,
    }))
}

/// A node whose last heartbeat is older than this is stalled (three of the runtime's periods).
const STALLED_AFTER_NS: u64 = 3_000_000_000;

/// Whether a heartbeat stamped `stamp_ns` is stale at `now_ns`.
fn stalled(stamp_ns: u64, now_ns: u64) -> bool {
    now_ns.saturating_sub(stamp_ns) > STALLED_AFTER_NS
}

/// A running service whose process's heartbeat is stale is shown `stalled`, not `ready` (a
/// stopped process, a debugger, a loop that no longer returns). A process that sends nothing
/// cannot hand a new subscriber its last heartbeat either (iceoryx2 delivers history when the
/// publisher next sends), so one with no heartbeat at all in a watch of `window` is stalled too
/// when the watch was longer than three periods; in a shorter watch that tells nothing, and the
/// supervisor's view stands (`"heartbeat": null`). Every node on the contract beats once a second.
fn mark_stalled(services: &mut Value, health: &[&NodeHealth], now_ns: u64, window: Duration) {
    let Some(list) = services.as_array_mut() else {
        return;
    };
    for s in list {
        let Some(pid) = s["pid"].as_u64() else {
            continue;
        };
        let newest = health
            .iter()
            .filter(|h| u64::from(h.pid) == pid)
            .map(|h| h.stamp_ns)
            .max();
        if s["state"] != "ready" {
            continue;
        }
        match newest {
            Some(stamp) => {
                s["heartbeat_age_ms"] = Value::from(now_ns.saturating_sub(stamp) as f64 / 1e6);
                if stalled(stamp, now_ns) {
                    s["state"] = Value::from("stalled");
                }
            }
            None => {
                s["heartbeat_age_ms"] = Value::Null;
                if window.as_nanos() > u128::from(STALLED_AFTER_NS) {
                    s["state"] = Value::from("stalled");
                }
            }
        }
    }
}

/// One node's heartbeat as `status` prints it, ages from `now_ns`. Every field from shared
/// memory is checked: an unknown state code is shown as such, text as the bytes allow.
fn health_json(h: &NodeHealth, now_ns: u64) -> Value {
    let age_ms = |t: u64| {
        if t == 0 {
            Value::Null
        } else {
            Value::from(now_ns.saturating_sub(t) as f64 / 1e6)
        }
    };
    let state = h.state.get().map_or_else(
        |_| format!("unknown code {}", h.state.raw()),
        |s| s.name().to_owned(),
    );
    let inputs: Vec<Value> = h
        .inputs
        .as_slice()
        .iter()
        .map(|i| {
            json!({
                "topic": i.topic.as_str(),
                "received": i.received,
                "dropped": i.dropped,
                "invalid": i.invalid,
                "last_invalid": i.last_invalid.as_str(),
                "last_age_ms": age_ms(i.last_ns),
            })
        })
        .collect();
    json!({
        "service": h.service.as_str(),
        "pid": h.pid,
        "state": state,
        "reason": h.reason.as_str(),
        "heartbeat_age_ms": age_ms(h.stamp_ns),
        "stalled": stalled(h.stamp_ns, now_ns),
        "heartbeats": h.sequence + 1,
        "wakeups": h.wakeups,
        "published": h.published,
        "warnings": h.warnings,
        "inputs": inputs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_is_shown_with_checked_codes_and_ages() {
        let mut h = NodeHealth {
            stamp_ns: 1_000_000,
            service: breadcrumb_interfaces::wire_text("fusion"),
            pid: 7,
            state: breadcrumb_interfaces::NodeState::Holding.into(),
            reason: breadcrumb_interfaces::wire_text("no attitude"),
            sequence: 4,
            ..NodeHealth::default()
        };
        let _ = h.inputs.push(breadcrumb_interfaces::InputHealth {
            topic: breadcrumb_interfaces::wire_text("noise/covariances"),
            received: 10,
            dropped: 2,
            invalid: 1,
            last_invalid: breadcrumb_interfaces::wire_text(
                "observations: 33 elements in a vector of capacity 32",
            ),
            last_ns: 0,
        });
        let v = health_json(&h, 3_000_000);
        assert_eq!(v["state"], "holding");
        assert_eq!(v["reason"], "no attitude");
        assert_eq!(v["heartbeat_age_ms"], 2.0);
        assert_eq!(v["heartbeats"], 5);
        assert_eq!(v["inputs"][0]["dropped"], 2);
        assert!(v["inputs"][0]["last_age_ms"].is_null());
        assert_eq!(v["inputs"][0]["invalid"], 1);
        h.state = breadcrumb_interfaces::Code::from_raw(99);
        assert_eq!(health_json(&h, 0)["state"], "unknown code 99");
    }
}
