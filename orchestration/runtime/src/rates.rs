//! The rate of every topic of a running graph, counted through a subscriber each
//! (`breadcrumb status`).

use core::fmt::Debug;
use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{
    ATTITUDE, COVARIANCES, Delivery, FRAME_TRUTH, FRAMES, JOURNAL, MARKER_MAP, MISSION_CONTROL,
    MISSION_STATUS, OBSERVATIONS, PLAN, POSE, SETPOINT, SIM_WORLD, SliceHeader, Topic,
    VEHICLE_STATUS,
};
use breadcrumb_interfaces::wire::Validate;
use breadcrumb_interfaces::{Namespace, TransportError, monotonic_now_ns};
use iceoryx2::node::Node;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::Service;

/// How often the topic counters drain their subscribers: well inside the smallest subscriber
/// buffer (2 samples) at the graph's rates.
const DRAIN_PERIOD: Duration = Duration::from_millis(10);

/// SIGINT or SIGTERM during a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("interrupted")]
pub struct Interrupted;

/// Samples received on one topic during a measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicRate {
    /// The topic's name inside the namespace.
    pub name: &'static str,
    /// Samples published during the window and received.
    pub samples: u64,
    /// Why the topic could not be watched, if it could not.
    pub error: Option<String>,
}

type Drain = Box<dyn FnMut() -> Result<u64, TransportError>>;

struct Probe {
    name: &'static str,
    drain: Option<Drain>,
    samples: u64,
    error: Option<String>,
}

impl Probe {
    fn failed(name: &'static str, error: &TransportError) -> Self {
        Self {
            name,
            drain: None,
            samples: 0,
            error: Some(error.to_string()),
        }
    }

    fn watching(name: &'static str, drain: Drain) -> Self {
        Self {
            name,
            drain: Some(drain),
            samples: 0,
            error: None,
        }
    }
}

/// Counts the samples of every topic of [`ALL_TOPIC_NAMES`](breadcrumb_interfaces::topics::ALL_TOPIC_NAMES)
/// through one subscriber each (opened, or created with the topic's own QoS if no service has it
/// yet).
///
/// A topic with history hands a new subscriber its last samples; those were published before
/// the window, so the first `history_size` samples count only if their stamp is not older than
/// the moment the counter was opened.
pub struct RateCounter {
    probes: Vec<Probe>,
}

impl Debug for RateCounter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RateCounter")
            .field(
                "topics",
                &self.probes.iter().map(|p| p.name).collect::<Vec<_>>(),
            )
            .finish()
    }
}

fn sized_probe<S: Service + 'static, P: Debug + ZeroCopySend + Validate + 'static>(
    topic: Topic<P>,
    node: &Node<S>,
    ns: &Namespace,
    since_ns: u64,
    stamp_ns: fn(&P) -> u64,
) -> Probe {
    match topic.subscriber(node, ns) {
        Ok(sub) => {
            let mut maybe_history = topic.qos.history_size;
            Probe::watching(
                topic.name,
                Box::new(move || {
                    sub.drain_notifications()?;
                    let mut n = 0;
                    while let Some(d) = sub.receive()? {
                        // A refused sample is no rate (the consumers' health counts it).
                        let Delivery::Valid(sample) = d else { continue };
                        if maybe_history > 0 {
                            maybe_history -= 1;
                            if stamp_ns(&sample) < since_ns {
                                continue;
                            }
                        }
                        n += 1;
                    }
                    Ok(n)
                }),
            )
        }
        Err(e) => Probe::failed(topic.name, &e),
    }
}

fn slice_probe<
    S: Service + 'static,
    T: Debug + ZeroCopySend + Validate + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Default + Copy + 'static,
>(
    topic: Topic<[T], H>,
    node: &Node<S>,
    ns: &Namespace,
    since_ns: u64,
    stamp_ns: fn(&H) -> u64,
) -> Probe {
    match topic.subscriber(node, ns) {
        Ok(sub) => {
            let mut maybe_history = topic.qos.history_size;
            Probe::watching(
                topic.name,
                Box::new(move || {
                    sub.drain_notifications()?;
                    let mut n = 0;
                    while let Some(d) = sub.receive()? {
                        let Delivery::Valid(sample) = d else { continue };
                        if maybe_history > 0 {
                            maybe_history -= 1;
                            if stamp_ns(sample.user_header()) < since_ns {
                                continue;
                            }
                        }
                        n += 1;
                    }
                    Ok(n)
                }),
            )
        }
        Err(e) => Probe::failed(topic.name, &e),
    }
}

impl RateCounter {
    /// Subscribes to every topic of namespace `ns`. A topic that cannot be opened (a service of
    /// that name with another type or QoS) is reported with its error, not counted.
    pub fn open<S: Service + 'static>(node: &Node<S>, ns: &Namespace) -> Self {
        let since = monotonic_now_ns();
        // In the order of ALL_TOPIC_NAMES (a unit test holds the two together).
        let probes = vec![
            slice_probe(FRAMES, node, ns, since, |h| h.stamp_ns),
            sized_probe(FRAME_TRUTH, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(OBSERVATIONS, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(COVARIANCES, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(POSE, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(MARKER_MAP, node, ns, since, |p| p.stamp_ns),
            sized_probe(ATTITUDE, node, ns, since, |p| p.stamp_ns),
            sized_probe(SIM_WORLD, node, ns, since, |p| p.stamp_ns),
            slice_probe(PLAN, node, ns, since, |h| h.stamp_ns),
            sized_probe(MISSION_STATUS, node, ns, since, |p| p.stamp_ns),
            sized_probe(MISSION_CONTROL, node, ns, since, |p| p.stamp_ns),
            sized_probe(SETPOINT, node, ns, since, |p| p.stamp_ns),
            sized_probe(VEHICLE_STATUS, node, ns, since, |p| p.stamp_ns),
            slice_probe(JOURNAL, node, ns, since, |h| h.stamp_ns),
        ];
        Self { probes }
    }

    /// Receives everything buffered; a topic whose receive fails stops being counted.
    pub fn drain(&mut self) {
        for p in &mut self.probes {
            if let Some(drain) = &mut p.drain {
                match drain() {
                    Ok(n) => p.samples += n,
                    Err(e) => {
                        p.error = Some(e.to_string());
                        p.drain = None;
                    }
                }
            }
        }
    }

    /// The counts so far.
    #[must_use]
    pub fn rates(&self) -> Vec<TopicRate> {
        self.probes
            .iter()
            .map(|p| TopicRate {
                name: p.name,
                samples: p.samples,
                error: p.error.clone(),
            })
            .collect()
    }

    /// Counts for `window`, sleeping between drains in `node.wait`, which returns early on
    /// SIGINT and SIGTERM.
    ///
    /// # Errors
    /// [`Interrupted`].
    pub fn measure<S: Service>(
        &mut self,
        node: &Node<S>,
        window: Duration,
    ) -> Result<Duration, Interrupted> {
        let start = Instant::now();
        loop {
            self.drain();
            let elapsed = start.elapsed();
            if elapsed >= window {
                return Ok(elapsed);
            }
            node.wait(DRAIN_PERIOD.min(window - elapsed))
                .map_err(|_| Interrupted)?;
        }
    }
}

#[cfg(test)]
mod tests {
    use breadcrumb_interfaces::PoseEstimate;
    use breadcrumb_interfaces::topics::ALL_TOPIC_NAMES;
    use iceoryx2::prelude::{NodeBuilder, local};

    use super::*;

    fn local_node() -> Node<local::Service> {
        NodeBuilder::new().create::<local::Service>().unwrap()
    }

    fn unique_ns(test: &str) -> Namespace {
        Namespace::new(&format!("status-test-{test}-{}", std::process::id())).unwrap()
    }

    #[test]
    fn every_topic_is_counted_in_the_order_of_the_topic_list() {
        let node = local_node();
        let counter = RateCounter::open(&node, &unique_ns("all"));
        let rates = counter.rates();
        let names: Vec<&str> = rates.iter().map(|r| r.name).collect();
        assert_eq!(names, ALL_TOPIC_NAMES);
        assert!(rates.iter().all(|r| r.error.is_none()), "{rates:?}");
    }

    #[test]
    fn samples_are_counted_and_old_history_is_not() {
        let node = local_node();
        let ns = unique_ns("pose");
        let publisher = POSE.publisher(&node, &ns).unwrap();
        // Published before the counter opened: history the counter must not count.
        publisher
            .publish(PoseEstimate {
                source_stamp_ns: monotonic_now_ns(),
                ..PoseEstimate::default()
            })
            .unwrap();
        let mut counter = RateCounter::open(&node, &ns);
        for _ in 0..3 {
            publisher
                .publish(PoseEstimate {
                    source_stamp_ns: monotonic_now_ns(),
                    ..PoseEstimate::default()
                })
                .unwrap();
        }
        counter.drain();
        let pose = counter
            .rates()
            .into_iter()
            .find(|r| r.name == POSE.name)
            .unwrap();
        assert_eq!(pose.samples, 3);
    }
}
