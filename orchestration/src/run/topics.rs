//! `breadcrumb topics`: every topic of the graph, from the registry
//! ([`breadcrumb_interfaces::registry`]).

/// The registry as `breadcrumb topics` prints it: one object per topic with `name`, `kind`,
/// `type_name`, (publish-subscribe) `qos` and `layouts`, the field layout of each of its types
/// ([`breadcrumb_interfaces::layout`]: the value; a slice's element and header; a request's
/// request and reply).
pub(crate) fn run() -> serde_json::Value {
    let topics = breadcrumb_interfaces::registry::registry()
        .into_iter()
        .map(|t| {
            let qos = t.qos.map(|q| {
                serde_json::json!({
                    "history_size": q.history_size,
                    "subscriber_max_buffer_size": q.subscriber_max_buffer_size,
                    "safe_overflow": q.safe_overflow,
                    "max_publishers": q.max_publishers,
                    "max_subscribers": q.max_subscribers,
                    "expected_period_ms": q.expected_period.map(|d| d.as_millis() as u64),
                })
            });
            serde_json::json!({
                "name": t.name,
                "kind": t.kind.name(),
                "type_name": t.type_name,
                "qos": qos,
                "layouts": serde_json::to_value((t.layouts)()).unwrap_or_default(),
            })
        })
        .collect();
    serde_json::Value::Array(topics)
}
