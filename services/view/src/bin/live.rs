//! `breadcrumb-live`: the live view. A Foxglove WebSocket server (the `foxglove` crate's)
//! serving the same view channels a recording holds ([`breadcrumb_view::channels`]: the camera
//! with its tags, the 3D scene, the transforms and the plot values), made from the graph's
//! messages as they flow, so a laptop on the tether watches what the vehicle believes while it
//! builds. Open `ws://HOST:PORT` in Foxglove (Open connection, Foxglove WebSocket) and load the
//! layout `docs/foxglove-layout.json`.
//!
//! It binds to loopback unless told otherwise (`--bind`): the protocol has no authentication,
//! and whoever reaches the port sees the camera. Across the tether, bind to the tether's
//! address, or keep loopback and forward the port (`ssh -L 8765:127.0.0.1:8765 vehicle`).
//!
//! It reads the topics through taps, as the recorder does: a viewer is no consumer the graph's
//! flow check should ask a producer for. A camera image is encoded only while a client is
//! subscribed to it.

use std::net::IpAddr;
use std::time::Duration;

use anyhow::Context as _;
use breadcrumb_interfaces::registry::registry;
use breadcrumb_interfaces::tap::{Tap, Tapped};
use breadcrumb_interfaces::topics::FRAMES;
use breadcrumb_node::{Node, Wakeable};
use breadcrumb_view::worker::ViewWorker;
use breadcrumb_view::{Settings, Views, channels};
use foxglove::{PartialMetadata, Schema, WebSocketServer};

/// The live view of breadcrumb.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-live", version, about)]
struct Args {
    /// The address to listen on. The default serves this machine only; another one (the
    /// tether's, or 0.0.0.0 for every interface) serves whoever reaches it, without
    /// authentication.
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// The TCP port (0: any free one; the port taken is logged).
    #[arg(long, default_value_t = 8765)]
    port: u16,
    /// At most this many camera images a second (each one a JPEG to encode).
    #[arg(long, default_value_t = 5.0, value_parser = breadcrumb_node::args::positive)]
    image_hz: f64,
    /// The camera and its mount on the vehicle (the vehicle-to-camera transform).
    #[command(flatten)]
    camera: breadcrumb_node::args::CameraArg,
}

/// The most samples of one topic a wake-up takes.
const MAX_PER_WAKE: usize = 64;

/// How often the loop hands on what the views' thread made, with nothing to read.
const IDLE_PERIOD: Duration = Duration::from_millis(100);

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("live", serve)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn serve(args: Args, node: &mut Node) -> anyhow::Result<()> {
    if node.describe_now() {
        return Ok(()); // no declared ports: taps
    }
    let context = foxglove::Context::new();
    let mut outputs = Vec::new();
    for c in channels() {
        let channel = context
            .channel_builder(c.topic)
            .message_encoding(c.message_encoding)
            .schema(Schema::new(c.schema_name, c.schema_encoding, c.schema_data))
            .build_raw()
            .with_context(|| format!("the live view's channel {}", c.topic))?;
        outputs.push(channel);
    }
    let sources = Views::sources();
    let mut taps: Vec<Box<dyn Tap>> = Vec::new();
    for info in registry().iter().filter(|t| sources.contains(&t.name)) {
        let open = info.tap.context("a stream has a tap")?;
        taps.push(open(node.iceoryx(), node.namespace())?);
    }
    let server = WebSocketServer::new()
        .name(format!("breadcrumb {}", node.namespace().as_str()))
        .bind(args.bind.to_string(), args.port)
        .context(&context)
        .start_blocking()
        .with_context(|| format!("cannot serve the live view on {}:{}", args.bind, args.port))?;
    let port = server.port();
    tracing::info!(
        "live view on ws://{}:{port} ({} channels; open it in Foxglove as a Foxglove WebSocket connection)",
        args.bind,
        outputs.len()
    );
    if !args.bind.is_loopback() {
        tracing::warn!(
            "the live view listens on {}: whoever reaches it sees the camera (no authentication)",
            args.bind
        );
    }
    // The views are made on a thread of their own: a JPEG never holds up the taps.
    let mut worker = ViewWorker::start(Settings {
        image_period_ns: (1e9 / args.image_hz) as u64,
        mount: args.camera.mount(),
        ..Settings::default()
    })
    .context("cannot start the views' thread")?;
    let camera = outputs[0].clone();
    let mut buffer = Vec::new();
    let serve = |made: Vec<breadcrumb_view::worker::Made>| {
        for m in made.into_iter().flat_map(|(messages, _)| messages) {
            outputs[m.channel].log_with_meta(
                &m.data,
                PartialMetadata {
                    log_time: Some(m.log_time_ns),
                },
            );
        }
    };
    node.ready();
    let wakers: Vec<&dyn Wakeable> = taps.iter().map(|t| t as &dyn Wakeable).collect();
    node.run(&wakers, &[IDLE_PERIOD], |_, _| {
        for tap in &taps {
            let tap: &dyn Tap = &**tap;
            let _ = tap.drain();
            // A flooded topic does not starve the others (the rest waits for the next wake).
            for _ in 0..MAX_PER_WAKE {
                // Frames nobody watches are taken and let go, not encoded.
                let skipping = tap.topic() == FRAMES.name && !camera.has_sinks();
                let got = if skipping {
                    tap.skip()?
                } else {
                    tap.next(&mut buffer)?
                };
                match got {
                    None => break,
                    Some(Tapped::Refused { refusal, .. }) => {
                        tracing::debug!("{refusal} (not shown)")
                    }
                    Some(Tapped::Sample { .. }) if skipping => {}
                    Some(Tapped::Sample { .. }) => worker.offer(tap.topic(), &buffer, 0),
                }
            }
        }
        serve(worker.ready());
        Ok(())
    })?;
    serve(worker.finish());
    let cost = worker.cost();
    tracing::info!(
        "served {} camera images at {:.1} ms each ({} messages left out: the views' thread behind)",
        cost.images,
        1e3 * cost.seconds / cost.images.max(1) as f64,
        worker.behind
    );
    server.stop().wait_blocking();
    Ok(())
}
