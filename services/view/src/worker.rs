//! [`Views`] on a thread of their own: the recorder's (or the live view's) thread hands each
//! message a view is made of to it and writes what comes back, so encoding a camera image (tens
//! of milliseconds on a small computer) never holds up the draining of the topics, whose buffers
//! are short (a subscriber holds two frames).
//!
//! Nothing here blocks the caller: a frame is handed over at most once an image period, and a
//! message the worker has no room for is left out of the views (counted), never waited for.

use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::FRAMES;

use crate::{ImageCost, Settings, ViewMessage, Views};

/// Messages waiting for the worker at most.
const QUEUE: usize = 256;

enum Job {
    Message {
        topic: &'static str,
        bytes: Vec<u8>,
        received: u64,
    },
    Redraw,
}

/// What the worker made of one message: its view messages and when the message was received.
/// A message no view could be made of is logged by the worker (the first, then every
/// thousandth) and makes nothing.
pub type Made = (Vec<ViewMessage>, u64);

/// The worker thread and its queues.
pub struct ViewWorker {
    jobs: Option<SyncSender<Job>>,
    made: Receiver<Made>,
    thread: Option<JoinHandle<()>>,
    cost: Arc<Mutex<ImageCost>>,
    image_period: Duration,
    last_frame: Option<Instant>,
    /// Messages left out of the views because the worker was behind.
    pub behind: u64,
}

impl ViewWorker {
    /// Starts the worker, making views with `settings`.
    ///
    /// # Errors
    /// The thread cannot be started.
    pub fn start(settings: Settings) -> std::io::Result<Self> {
        let (jobs, inbox) = sync_channel::<Job>(QUEUE);
        let (outbox, made) = sync_channel::<Made>(QUEUE);
        let cost = Arc::new(Mutex::new(ImageCost::default()));
        let shared = Arc::clone(&cost);
        let thread = std::thread::Builder::new()
            .name("views".to_owned())
            .spawn(move || {
                // Frames come no more often than their period (`offer`): the worker makes an
                // image of each, whenever it gets to it.
                let mut views = Views::new(Settings {
                    image_period_ns: 0,
                    ..settings
                });
                let mut failed = 0_u64;
                for job in inbox {
                    match job {
                        Job::Redraw => views.redraw(),
                        Job::Message {
                            topic,
                            bytes,
                            received,
                        } => {
                            let out = views.take(topic, &bytes).unwrap_or_else(|e| {
                                failed += 1;
                                if failed % 1000 == 1 {
                                    tracing::warn!("no view of a message: {e} ({failed} so far)");
                                }
                                Vec::new()
                            });
                            if let Ok(mut c) = shared.lock() {
                                *c = views.image_cost();
                            }
                            if outbox.send((out, received)).is_err() {
                                return; // the recording is gone
                            }
                        }
                    }
                }
            })?;
        Ok(Self {
            jobs: Some(jobs),
            made,
            thread: Some(thread),
            cost,
            image_period: Duration::from_nanos(settings.image_period_ns),
            last_frame: None,
            behind: 0,
        })
    }

    /// Hands the message `bytes` of `topic`, received at `received`, to the worker: a frame
    /// only once its image period is up (the others would be left out anyway, and are not
    /// copied).
    pub fn offer(&mut self, topic: &'static str, bytes: &[u8], received: u64) {
        if !Views::sources().contains(&topic) {
            return; // no view is made of it: not copied
        }
        if topic == FRAMES.name {
            let now = Instant::now();
            if self
                .last_frame
                .is_some_and(|t| now.duration_since(t) < self.image_period)
            {
                return;
            }
            self.last_frame = Some(now);
        }
        let job = Job::Message {
            topic,
            bytes: bytes.to_vec(),
            received,
        };
        if let Some(jobs) = &self.jobs {
            match jobs.try_send(job) {
                Ok(()) => {}
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => self.behind += 1,
            }
        }
    }

    /// Asks for the whole scene again with the next message (a new part).
    pub fn redraw(&self) {
        if let Some(jobs) = &self.jobs {
            let _ = jobs.try_send(Job::Redraw);
        }
    }

    /// What the worker has made so far, without waiting.
    pub fn ready(&self) -> Vec<Made> {
        let mut out = Vec::new();
        loop {
            match self.made.try_recv() {
                Ok(m) => out.push(m),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return out,
            }
        }
    }

    /// Lets the worker finish what it holds; everything it made that was not taken yet.
    pub fn finish(&mut self) -> Vec<Made> {
        self.jobs = None; // the worker's loop ends once its queue is empty
        let mut out = Vec::new();
        if let Some(thread) = self.thread.take() {
            // Taken while it works, so that a full outbox never stalls it.
            while !thread.is_finished() {
                out.extend(self.ready());
                std::thread::sleep(Duration::from_millis(5));
            }
            if thread.join().is_err() {
                tracing::warn!("the views' thread panicked; the recording has no more views");
            }
        }
        out.extend(self.ready());
        out
    }

    /// What the camera's images have cost so far.
    pub fn cost(&self) -> ImageCost {
        self.cost.lock().map(|c| *c).unwrap_or_default()
    }
}
