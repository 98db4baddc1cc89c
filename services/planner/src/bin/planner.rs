//! `breadcrumb-planner`: the assembly planner service.
//!
//! Serves [`PLAN_REQUESTS`]: each request is validated, planned by Algorithm 2, published on
//! [`PLAN`] and then answered ([`Planner::answer`]), so a client holding `Planned` finds its
//! `plan_id` on the plan topic. With `--out-dir DIR` every plan is also written as
//! `DIR/plan-<plan_id>.json` (the `breadcrumb.plan.v1` file) before it is published. The wire
//! conventions of a plan are in [`breadcrumb_planner::service`].
//!
//! Planning runs in the loop's thread and can take seconds for a large structure; requests that
//! arrive meanwhile wait in iceoryx2's queue and are answered in order (a SIGINT / SIGTERM during
//! planning takes effect once that plan is answered).
//!
//! iceoryx2 hands a late subscriber the topic's history only when the publisher updates its
//! connections, which it does by itself only when it sends. Plans are rare, so the loop also
//! ticks every [`breadcrumb_node::HISTORY_REFRESH`] to update them: a subscriber that joins gets the latest plan
//! within that time.

use std::path::PathBuf;

use anyhow::Context as _;
use breadcrumb_interfaces::topics::{PLAN, PLAN_REQUESTS};
use breadcrumb_node::{Node, Transport};
use breadcrumb_planner::service::{Judge, Planner};

/// The assembly planner service of breadcrumb.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-planner", version, about)]
struct Args {
    /// Also write every plan as DIR/plan-<plan_id>.json (created if missing).
    #[arg(long, value_name = "DIR")]
    out_dir: Option<PathBuf>,
    /// The noise calibration steps are judged with [default: the one that ships for the
    /// camera].
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// The vehicle's camera and its mount: the certainty of a step is predicted from where that
    /// camera is when the vehicle is at the step's site.
    #[command(flatten)]
    camera: breadcrumb_node::args::CameraArg,
}

/// Actions the plan publisher's first loan holds; larger plans grow it by powers of two.
const INITIAL_MAX_ACTIONS: usize = 1024;

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("planner", wiring)
}

fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let plans = node.output_slice(&PLAN, INITIAL_MAX_ACTIONS)?;
    let server = node.server(&PLAN_REQUESTS)?;
    if node.describe_now() {
        return Ok(()); // before --out-dir is made
    }
    if let Some(dir) = &args.out_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out-dir {}: cannot create it", dir.display()))?;
    }
    let judge = Judge {
        calibration: breadcrumb_noise::Calibration::for_camera(
            args.calibration.as_deref(),
            &args.camera.camera(),
        )
        .map_err(anyhow::Error::msg)?,
        mount: args.camera.mount(),
    };
    let mut planner = Planner::new(args.out_dir, judge);
    tracing::info!("serving {} on {}", PLAN_REQUESTS.name, PLAN.name);
    node.serve(&server, &plans, |_| {
        while let Some(active) = server.receive()? {
            let id = active.payload().request_id;
            let reply = planner.answer(active.payload(), |header, actions| {
                plans.publish_slice(header, actions)
            });
            if let Err(e) = server.reply(&active, reply) {
                // Not fatal: the client is gone or will ask again.
                tracing::warn!("request {id}: the reply was not sent: {e}");
            }
        }
        Ok(())
    })
}

#[cfg(test)]
#[path = "tests/wiring.rs"]
mod wiring_tests;
