//! `breadcrumb-pose-watch`: an example node (the walk-through of docs/architecture.md).
//!
//! Subscribes to the fused pose on `fusion/pose`, prints one line per pose on standard output
//! (`<frame seq> <x> <y> <z> <C*>`, metres), and holds in its health while the certainty is below
//! `--below` (so `breadcrumb status` shows why); SIGINT / SIGTERM stop it with exit 0.

use breadcrumb_interfaces::FusionStatus;
use breadcrumb_interfaces::topics::POSE;
use breadcrumb_node::{Node, Transport};

/// Watches the fused pose.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-pose-watch", version, about)]
struct Args {
    /// Hold while `C*` is below this (between 0 and 1).
    #[arg(long, default_value_t = 0.92, value_parser = breadcrumb_node::args::open_unit)]
    below: f64,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("pose-watch", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let poses = node.input(&POSE)?;
    node.ready();
    node.run(&[&poses], &[], |_wake, ctx| {
        while let Some(pose) = poses.receive()? {
            if pose.status != FusionStatus::Ok {
                ctx.hold(&format!("frame {}: {:?}", pose.frame_seq, pose.status));
                continue;
            }
            let [x, y, z] = pose.position_world_m;
            let c = pose.certainty;
            println!("{} {x:.4} {y:.4} {z:.4} {c:.4}", pose.frame_seq);
            if c < args.below {
                ctx.hold(&format!("C* {c:.3} is below {}", args.below));
            } else {
                ctx.resume();
            }
        }
        Ok(())
    })
}
