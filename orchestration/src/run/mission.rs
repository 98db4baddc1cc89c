//! `breadcrumb mission pause|resume|abort`: an operator's command to the running mission (on
//! `mission/control`), acknowledged by the mission's status.

use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{Delivery, MISSION_CONTROL, MISSION_STATUS};
use breadcrumb_interfaces::{MissionCommand, MissionControl, Namespace, monotonic_now_ns};
use iceoryx2_bb_container::string::String as _;
use serde_json::{Value, json};

use crate::failure::Failure;

/// `breadcrumb mission`.
#[derive(Debug, clap::Args)]
pub(crate) struct MissionArgs {
    /// `pause` (hold position until resume), `resume` (go on; after the pilot took the vehicle,
    /// hand it back to the link) or `abort` (end the mission where it stands).
    #[arg(value_parser = ["pause", "resume", "abort"])]
    command: String,
    /// The graph's namespace.
    #[arg(long, value_name = "NS", default_value = "breadcrumb", value_parser = crate::args::namespace)]
    namespace: Namespace,
    /// How long to wait for the mission's acknowledgement, seconds.
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = crate::args::positive)]
    timeout: f64,
}

/// Sends the command and waits for the mission's status to acknowledge it.
pub(crate) fn run(a: &MissionArgs) -> Result<Value, Failure> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let command = match a.command.as_str() {
        "pause" => MissionCommand::Pause,
        "resume" => MissionCommand::Resume,
        _ => MissionCommand::Abort,
    };
    let run = |e: String| Failure::Run(e);
    let node = breadcrumb_interfaces::process::node(&format!("mission-cli-{}", std::process::id()))
        .map_err(|e| run(e.to_string()))?;
    let status = MISSION_STATUS
        .subscriber(&node, &a.namespace)
        .map_err(|e| run(e.to_string()))?;
    let control = MISSION_CONTROL
        .publisher(&node, &a.namespace)
        .map_err(|e| run(e.to_string()))?;
    // Unique enough: the monotonic clock's ns, never 0.
    let command_id = monotonic_now_ns().max(1);
    control
        .publish(MissionControl {
            command_id,
            stamp_ns: monotonic_now_ns(),
            command: command.into(),
        })
        .map_err(|e| run(e.to_string()))?;
    let t0 = Instant::now();
    let mut last = None;
    while t0.elapsed() < Duration::from_secs_f64(a.timeout) {
        while let Some(s) = status.receive().map_err(|e| run(e.to_string()))? {
            if let Some(s) = Delivery::ok(s) {
                if s.acknowledged == command_id {
                    return Ok(json!({
                        "command": a.command,
                        "command_id": command_id,
                        "acknowledged": true,
                        "state": format!("{:?}", s.state),
                        "reason": s.reason.as_str(),
                        "next_action": s.next_action,
                    }));
                }
                last = Some(s);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let seen = last.map_or_else(
        || "no mission status at all (is a mission running in this namespace?)".to_owned(),
        |s| format!("the mission is {:?}: {}", s.state, s.reason.as_str()),
    );
    Err(Failure::Run(format!(
        "{} not acknowledged within {} s in namespace {}; {seen}",
        a.command,
        a.timeout,
        a.namespace.as_str()
    )))
}
