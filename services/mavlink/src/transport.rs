//! An open MAVLink endpoint: a thread reads it (and opens it again when it fails) into a
//! queue the node takes from; sends go out from the node's own thread.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use breadcrumb_interfaces::monotonic_now_ns;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavConnection as _, MavHeader, MavlinkVersion};

use crate::link::Endpoint;

/// What the reader hands over.
#[derive(Debug)]
pub enum Event {
    /// The endpoint is open.
    Open,
    /// A message, received at this machine's monotonic ns.
    Message(MavHeader, Box<MavMessage>, u64),
    /// Bytes that are no message of the dialect (a peer speaking another one, garbage).
    Garbage(String),
    /// The endpoint failed; the reader opens it again a second later.
    Failed(String),
}

type Shared = Arc<Mutex<Option<Arc<mavlink::Connection<MavMessage>>>>>;

/// An endpoint with its reader thread.
pub struct Transport {
    endpoint: Endpoint,
    header: MavHeader,
    events: Receiver<Event>,
    shared: Shared,
    sent: AtomicU64,
    received: AtomicU64,
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("endpoint", &self.endpoint)
            .field("sent", &self.sent)
            .field("received", &self.received)
            .finish_non_exhaustive()
    }
}

impl Transport {
    /// Starts reading `endpoint`, sending as `system_id` / `component_id`. Opening happens on
    /// the reader's thread (a `tcpin` endpoint waits there for its client); its failures come
    /// as [`Event::Failed`].
    ///
    /// # Errors
    /// The thread could not be started.
    pub fn start(endpoint: Endpoint, system_id: u8, component_id: u8) -> std::io::Result<Self> {
        let (tx, rx) = std::sync::mpsc::channel();
        let shared: Shared = Arc::new(Mutex::new(None));
        {
            let (endpoint, shared) = (endpoint.clone(), Arc::clone(&shared));
            std::thread::Builder::new()
                .name("mavlink-reader".to_owned())
                .spawn(move || read(&endpoint, &tx, &shared))?;
        }
        Ok(Self {
            endpoint,
            header: MavHeader {
                system_id: u32::from(system_id),
                component_id,
                sequence: 0,
            },
            events: rx,
            shared,
            sent: AtomicU64::new(0),
            received: AtomicU64::new(0),
        })
    }

    /// The next event, if one waits.
    ///
    /// # Errors
    /// The reader thread is gone.
    pub fn next(&self) -> Result<Option<Event>, String> {
        match self.events.try_recv() {
            Ok(e) => {
                if matches!(e, Event::Message(..)) {
                    self.received.fetch_add(1, Ordering::Relaxed);
                }
                Ok(Some(e))
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(format!(
                "{}: the MAVLink reader stopped",
                self.endpoint.address()
            )),
        }
    }

    /// Sends `m`.
    ///
    /// # Errors
    /// Why it did not go: the endpoint is not open, nobody spoke on a `udpin` endpoint yet
    /// (it answers the last sender), or the write failed.
    pub fn send(&self, m: &MavMessage) -> Result<(), String> {
        let c = self
            .shared
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
            .ok_or_else(|| format!("{} is not open", self.endpoint.address()))?;
        match c.send(&self.header, m) {
            Ok(0) => Err(format!(
                "{}: nobody has spoken on it yet",
                self.endpoint.address()
            )),
            Ok(_) => {
                self.sent.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(e) => Err(format!(
                "cannot send {}: {e}",
                mavlink::Message::message_name(m)
            )),
        }
    }

    /// Messages sent so far.
    #[must_use]
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    /// Messages received so far.
    #[must_use]
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }
}

fn read(endpoint: &Endpoint, events: &Sender<Event>, shared: &Shared) {
    let address = endpoint.address();
    // A serial port is read with a timeout: the crate's blocking read retries every error but
    // the end of the file, so an unplugged device (broken pipe) would be retried forever and
    // the port never opened again.
    let serial = matches!(endpoint, Endpoint::Serial { .. });
    loop {
        let opened = match endpoint {
            Endpoint::Serial { path, baud } => {
                use mavlink::Connectable as _;
                mavlink::SerialConfig::new(path.clone(), *baud)
                    .timeout(Duration::from_millis(100))
                    .connect::<MavMessage>()
            }
            _ => mavlink::connect::<MavMessage>(&address),
        };
        match opened {
            Ok(mut c) => {
                c.set_protocol_version(MavlinkVersion::V2);
                c.set_allow_recv_any_version(true);
                let c = Arc::new(c);
                *shared.lock().unwrap_or_else(PoisonError::into_inner) = Some(Arc::clone(&c));
                if events.send(Event::Open).is_err() {
                    return;
                }
                loop {
                    let read = if serial { c.try_recv() } else { c.recv() };
                    let event = match read {
                        Ok((h, m)) => Event::Message(h, Box::new(m), monotonic_now_ns()),
                        Err(MessageReadError::Parse(e)) => Event::Garbage(e.to_string()),
                        Err(MessageReadError::Io(e))
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock
                                    | std::io::ErrorKind::TimedOut
                                    | std::io::ErrorKind::Interrupted
                            ) =>
                        {
                            continue;
                        }
                        Err(MessageReadError::Io(e)) => Event::Failed(format!("{address}: {e}")),
                    };
                    let failed = matches!(event, Event::Failed(_));
                    if events.send(event).is_err() {
                        return;
                    }
                    if failed {
                        break;
                    }
                }
                *shared.lock().unwrap_or_else(PoisonError::into_inner) = None;
            }
            Err(e) => {
                if events
                    .send(Event::Failed(format!("cannot open {address}: {e}")))
                    .is_err()
                {
                    return;
                }
            }
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}
