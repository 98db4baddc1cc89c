//! `breadcrumb-bookkeeping`: the marker map service.
//!
//! Serves [`MARKER_REQUESTS`] (pick-up, put-down) and publishes the map on [`MARKER_MAP`] at
//! start and after every accepted change. An accepted change is persisted to `--store` before it
//! is published and acknowledged. Blocks in a WaitSet on the request listener; SIGINT and
//! SIGTERM stop it with exit status 0.
//!
//! iceoryx2 hands a late subscriber the topic's history only when the publisher updates its
//! connections, which it does by itself only when it sends. The map changes rarely, so the
//! WaitSet also ticks every [`HISTORY_REFRESH`] to update them: a subscriber that joins gets the
//! current map within that time (it is not woken for it; it finds it on its next receive).

use core::time::Duration;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use breadcrumb_bookkeeping::{
    BookError, Bookkeeper, DEFAULT_MIN_SEPARATION_M, Outcome, Rules, Start, Store,
};
use breadcrumb_interfaces::process;
use breadcrumb_interfaces::topics::{MARKER_MAP, MARKER_REQUESTS, Publisher, Server};
use breadcrumb_interfaces::{MarkerMap, MarkerReply, MarkerRequest};
use clap::Parser;
use iceoryx2::port::update_connections::UpdateConnections as _;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;

/// The marker map service of breadcrumb.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-bookkeeping", version, about)]
struct Args {
    /// The store: a JSON file the map is persisted in (created from --initial if absent).
    #[arg(long, value_name = "PATH")]
    store: PathBuf,
    /// The initial map, `{"markers": [...]}`; read only when the store does not exist yet.
    #[arg(long, value_name = "FILE")]
    initial: Option<PathBuf>,
    /// A put-down closer than this (metres, horizontally) to a resting marker is refused.
    #[arg(long, value_name = "M", default_value_t = DEFAULT_MIN_SEPARATION_M, allow_negative_numbers = true)]
    min_separation: f64,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("breadcrumb-bookkeeping: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// How often the map publisher looks for new subscribers to hand the current map to.
const HISTORY_REFRESH: Duration = Duration::from_millis(100);

type MapPublisher = Publisher<ipc::Service, MarkerMap, ()>;
type RequestServer = Server<ipc::Service, MarkerRequest, MarkerReply>;

fn run(args: &Args) -> anyhow::Result<()> {
    // The files first: a bad store or map is reported before any shared memory is touched.
    let mut keeper = open(args)?;
    let namespace = process::namespace_from_env()?;
    let node = process::node("bookkeeping")?;
    // Installs iceoryx2's SIGINT/SIGTERM handlers now (the WaitSet would only on its first wait),
    // so a stop during start-up is a clean exit rather than death by the default disposition.
    // Its only failures are those signals.
    if node.wait(Duration::ZERO).is_err() {
        return Ok(());
    }
    let publisher = MARKER_MAP.publisher(&node, &namespace)?;
    let server = MARKER_REQUESTS.server(&node, &namespace)?;
    // Late subscribers get this through the topic's history.
    publisher.publish(keeper.book().message_now())?;

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create the WaitSet: {e}"))?;
    let requests = waitset
        .attach_notification(server.listener())
        .map_err(|e| {
            anyhow::anyhow!("cannot attach {} to the WaitSet: {e}", MARKER_REQUESTS.name)
        })?;
    let refresh = waitset
        .attach_interval(HISTORY_REFRESH)
        .map_err(|e| anyhow::anyhow!("cannot attach an interval to the WaitSet: {e}"))?;
    // Requests sent before the listener existed woke nobody.
    serve(&server, &publisher, &mut keeper)?;
    process::announce_ready();

    let mut failure = None;
    let mut refresh_failing = false;
    let result = waitset
        .wait_and_process(|id| {
            let result = if id.has_event_from(&requests) {
                serve(&server, &publisher, &mut keeper)
            } else if id.has_event_from(&refresh) {
                refresh_connections(&publisher, &mut refresh_failing);
                Ok(())
            } else {
                Ok(())
            };
            match result {
                Ok(()) => CallbackProgression::Continue,
                Err(e) => {
                    failure = Some(e);
                    CallbackProgression::Stop
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("waiting for requests: {e}"))?;
    if let Some(e) = failure {
        return Err(e);
    }
    match result {
        WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest => {
            eprintln!("bookkeeping: stopping on a signal");
        }
        WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
    }
    Ok(())
}

/// Lets the publisher hand the current map to subscribers that joined since the last call. Not
/// fatal: a failure only delays the map for a subscriber iceoryx2 cannot reach yet. Logged when
/// it starts and stops failing, not ten times a second.
fn refresh_connections(publisher: &MapPublisher, failing: &mut bool) {
    match publisher.port().update_connections() {
        Ok(()) if *failing => {
            eprintln!(
                "bookkeeping: {}: connections updated again",
                publisher.topic()
            );
            *failing = false;
        }
        Err(e) if !*failing => {
            eprintln!(
                "bookkeeping: {}: cannot update connections: {e}",
                publisher.topic()
            );
            *failing = true;
        }
        _ => {}
    }
}

/// The bookkeeper on `--store`, made from `--initial` if the store does not exist.
fn open(args: &Args) -> anyhow::Result<Bookkeeper> {
    let rules = Rules::with_min_separation(args.min_separation).context("--min-separation")?;
    let store = Store::new(&args.store)?;
    let (keeper, start) = match Bookkeeper::open(store, args.initial.as_deref(), rules) {
        Err(BookError::NoInitialMap { path }) => anyhow::bail!(
            "store {} does not exist: give --initial FILE to create it",
            path.display()
        ),
        other => other?,
    };
    let (book, path) = (keeper.book(), keeper.store().path().display());
    let (version, markers) = (book.version(), book.markers().len());
    match start {
        Start::Loaded => {
            eprintln!("bookkeeping: loaded {path} (version {version}, {markers} markers)");
            if let Some(initial) = &args.initial {
                eprintln!(
                    "bookkeeping: the store exists, so {} is not read",
                    initial.display()
                );
            }
        }
        Start::Created => eprintln!(
            "bookkeeping: created {path} from the initial map (version {version}, {markers} markers)"
        ),
    }
    Ok(keeper)
}

/// Answers every pending request. An accepted change is persisted by the bookkeeper, then
/// published, then acknowledged, so a client holding `Accepted` can find that version on the
/// map topic. A failed publish is fatal (subscribers would keep an old map; a restart
/// republishes); a failed reply is not (the client retries and is answered from memory).
fn serve(
    server: &RequestServer,
    publisher: &MapPublisher,
    keeper: &mut Bookkeeper,
) -> anyhow::Result<()> {
    // Drained before receiving, so a request arriving meanwhile wakes the WaitSet again.
    server.drain_notifications()?;
    while let Some(active) = server.receive()? {
        let request = *active.payload();
        let (reply, note) = match keeper.handle(&request) {
            Ok(outcome) => {
                if outcome.changed() {
                    publisher.publish(keeper.book().message_now())?;
                }
                let note = match outcome {
                    Outcome::Repeated(_) => " (a retry: answered again, not applied again)",
                    Outcome::Applied(_) | Outcome::Refused(_) => "",
                };
                (outcome.reply(), note)
            }
            Err(unpersisted) => {
                eprintln!(
                    "bookkeeping: request {}: not persisted, so not made: {}",
                    request.request_id, unpersisted.error
                );
                (unpersisted.reply, "")
            }
        };
        eprintln!(
            "bookkeeping: request {} {:?} marker {}: {:?}, map version {}{note}",
            request.request_id,
            request.operation,
            request.marker_id,
            reply.status,
            reply.map_version
        );
        if let Err(e) = server.reply(&active, reply) {
            eprintln!("bookkeeping: request {}: {e}", request.request_id);
        }
    }
    Ok(())
}
