//! One hop of a payload between two threads, timed one way: over iceoryx2 shared memory
//! (publisher to a subscriber woken through its WaitSet, as the services do it) and over a Unix
//! domain socket carrying the same bytes (a copying transport).
//!
//! Both ends are pinned ([`Placement`]): on this machine where they run, not the payload, sets
//! the latency, and a run left to the scheduler lands in either mode.
//!
//! The sender stamps `CLOCK_MONOTONIC` into the first 8 bytes just before sending; the receiver
//! takes the difference when it has the payload (for the socket: every byte read), adds it to
//! the tally and answers with an 8-byte pong, so the next ping never queues behind the last.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use breadcrumb_interfaces::monotonic_now_ns;

pub use crate::placement::Placement;
use crate::placement::{Pinned, PlacementError};
use iceoryx2::prelude::{CallbackProgression, NodeBuilder, ServiceName, WaitSetBuilder, ipc};

/// The payload sizes of the issue: 64 B, 4 KiB, 64 KiB, one 1440 x 1080 frame, 4 MB.
pub const PAYLOAD_SIZES: [usize; 5] = [64, 4096, 65_536, 1_555_200, 4_194_304];

/// Why a measurement failed.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct TransportBenchError(pub String);

impl From<PlacementError> for TransportBenchError {
    fn from(e: PlacementError) -> Self {
        Self(e.0)
    }
}

fn err(what: &str) -> impl Fn(String) -> TransportBenchError + '_ {
    move |e| TransportBenchError(format!("{what}: {e}"))
}

/// One-way latencies, nanoseconds, of `samples` hops of `size` bytes over iceoryx2 (after
/// `warmup` untimed hops), the two ends placed by `placement`.
///
/// # Errors
/// [`TransportBenchError`] if the services cannot be opened or the threads pinned.
pub fn iceoryx2_hops(
    size: usize,
    samples: usize,
    warmup: usize,
    placement: Placement,
) -> Result<Vec<u64>, TransportBenchError> {
    let size = size.max(8);
    let (sender_cpu, receiver_cpu) = placement.cpus()?;
    let tag = format!("bench-{}-{size}-{}", std::process::id(), monotonic_now_ns());
    let name = |s: &str| {
        ServiceName::new(&format!("{tag}/{s}")).map_err(|e| TransportBenchError(format!("{e:?}")))
    };
    let (ping_name, pong_name) = (name("ping")?, name("pong")?);
    let (ready_tx, ready_rx) = mpsc::channel();
    let (lat_tx, lat_rx) = mpsc::channel::<u64>();
    let stop = Arc::new(AtomicBool::new(false));
    let echo_stop = Arc::clone(&stop);
    let (pn, qn) = (ping_name, pong_name);
    let echo = std::thread::spawn(move || -> Result<(), String> {
        let _pin = Pinned::to(receiver_cpu).map_err(|e| e.to_string())?;
        let node = NodeBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| format!("{e:?}"))?;
        let ping = node
            .service_builder(&pn)
            .publish_subscribe::<[u8]>()
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .open_or_create()
            .map_err(|e| format!("{e:?}"))?;
        let sub = ping
            .subscriber_builder()
            .create()
            .map_err(|e| format!("{e:?}"))?;
        let ping_event = node
            .service_builder(&pn)
            .event()
            .open_or_create()
            .map_err(|e| format!("{e:?}"))?;
        let listener = ping_event
            .listener_builder()
            .create()
            .map_err(|e| format!("{e:?}"))?;
        let pong_event = node
            .service_builder(&qn)
            .event()
            .open_or_create()
            .map_err(|e| format!("{e:?}"))?;
        let notifier = pong_event
            .notifier_builder()
            .create()
            .map_err(|e| format!("{e:?}"))?;
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| format!("{e:?}"))?;
        let guard = waitset
            .attach_notification(&listener)
            .map_err(|e| format!("{e:?}"))?;
        let _ = ready_tx.send(());
        while !echo_stop.load(Ordering::Relaxed) {
            let mut failure = None;
            waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&guard) {
                            let _ = listener.try_wait(|_| {});
                            loop {
                                match sub.receive() {
                                    Ok(Some(s)) => {
                                        let now = monotonic_now_ns();
                                        let mut stamp = [0u8; 8];
                                        stamp.copy_from_slice(&s.payload()[..8]);
                                        let _ = lat_tx
                                            .send(now.saturating_sub(u64::from_le_bytes(stamp)));
                                        drop(s);
                                        if let Err(e) = notifier.notify() {
                                            failure = Some(format!("{e:?}"));
                                        }
                                    }
                                    Ok(None) => break,
                                    Err(e) => {
                                        failure = Some(format!("{e:?}"));
                                        break;
                                    }
                                }
                            }
                        }
                        CallbackProgression::Stop
                    },
                    Duration::from_millis(100),
                )
                .map_err(|e| format!("{e:?}"))?;
            if let Some(f) = failure {
                return Err(f);
            }
        }
        Ok(())
    });
    ready_rx
        .recv_timeout(Duration::from_secs(10))
        .map_err(|e| TransportBenchError(format!("the echo thread did not start: {e}")))?;
    let node = NodeBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let ping = node
        .service_builder(&ping_name)
        .publish_subscribe::<[u8]>()
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .open_or_create()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let publisher = ping
        .publisher_builder()
        .initial_max_slice_len(size)
        .create()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let ping_event = node
        .service_builder(&ping_name)
        .event()
        .open_or_create()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let notifier = ping_event
        .notifier_builder()
        .create()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let pong_event = node
        .service_builder(&pong_name)
        .event()
        .open_or_create()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let pong = pong_event
        .listener_builder()
        .create()
        .map_err(|e| TransportBenchError(format!("{e:?}")))?;
    let pin = Pinned::to(sender_cpu)?;
    let mut out = Vec::with_capacity(samples);
    for i in 0..warmup + samples {
        // The payload is written once by its producer whatever the transport; the hop itself
        // is what is timed: stamp, send, wake, receive.
        let mut sample = publisher
            .loan_slice_uninit(size)
            .map_err(|e| TransportBenchError(format!("loan: {e:?}")))?;
        for (dst, b) in sample.payload_mut()[..8]
            .iter_mut()
            .zip(monotonic_now_ns().to_le_bytes())
        {
            dst.write(b);
        }
        // SAFETY: only the first 8 bytes are read; the rest of the chunk is shared memory the
        // kernel zero-filled when the segment was created, or an earlier sample wrote, so it is
        // initialized bytes either way (what a producer would overwrite with its frame).
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| TransportBenchError(format!("send: {e:?}")))?;
        notifier
            .notify()
            .map_err(|e| TransportBenchError(format!("notify: {e:?}")))?;
        let mut woken = false;
        while !woken {
            pong.timed_wait(|_| woken = true, Duration::from_secs(5))
                .map_err(|e| TransportBenchError(format!("pong: {e:?}")))?;
            if !woken {
                return Err(TransportBenchError("no pong within 5 s".to_owned()));
            }
        }
        let lat = lat_rx
            .recv_timeout(Duration::from_secs(5))
            .map_err(|e| TransportBenchError(format!("latency: {e}")))?;
        if i >= warmup {
            out.push(lat);
        }
    }
    drop(pin);
    stop.store(true, Ordering::Relaxed);
    echo.join()
        .map_err(|_| TransportBenchError("the echo thread panicked".to_owned()))?
        .map_err(err("echo"))?;
    Ok(out)
}

/// One-way latencies, nanoseconds, of `samples` hops of `size` bytes over a Unix domain socket,
/// the two ends placed by `placement`.
///
/// # Errors
/// [`TransportBenchError`] on a socket error or if the threads cannot be pinned.
pub fn socket_hops(
    size: usize,
    samples: usize,
    warmup: usize,
    placement: Placement,
) -> Result<Vec<u64>, TransportBenchError> {
    let size = size.max(8);
    let (sender_cpu, receiver_cpu) = placement.cpus()?;
    let (mut a, mut b) = UnixStream::pair().map_err(|e| TransportBenchError(e.to_string()))?;
    let echo = std::thread::spawn(move || -> Result<Vec<u64>, String> {
        let _pin = Pinned::to(receiver_cpu).map_err(|e| e.to_string())?;
        let mut buf = vec![0u8; size];
        let mut lats = Vec::with_capacity(samples + warmup);
        for _ in 0..warmup + samples {
            b.read_exact(&mut buf).map_err(|e| e.to_string())?;
            let now = monotonic_now_ns();
            let mut stamp = [0u8; 8];
            stamp.copy_from_slice(&buf[..8]);
            lats.push(now.saturating_sub(u64::from_le_bytes(stamp)));
            b.write_all(&[0u8; 8]).map_err(|e| e.to_string())?;
        }
        Ok(lats)
    });
    // The same bytes a frame would carry (written once, as for shared memory).
    let mut payload = vec![0x5Au8; size];
    let mut pong = [0u8; 8];
    let pin = Pinned::to(sender_cpu)?;
    for _ in 0..warmup + samples {
        payload[..8].copy_from_slice(&monotonic_now_ns().to_le_bytes());
        a.write_all(&payload)
            .map_err(|e| TransportBenchError(e.to_string()))?;
        a.read_exact(&mut pong)
            .map_err(|e| TransportBenchError(e.to_string()))?;
    }
    drop(pin);
    let lats = echo
        .join()
        .map_err(|_| TransportBenchError("the echo thread panicked".to_owned()))?
        .map_err(err("socket echo"))?;
    Ok(lats[warmup..].to_vec())
}

/// The median of `v` (sorted in place), or 0 for none.
pub fn median(v: &mut [u64]) -> u64 {
    percentile(v, 0.5)
}

/// The `q` quantile of `v` (sorted in place), nearest rank; 0 for none.
pub fn percentile(v: &mut [u64], q: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    let i = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    v[i]
}
