//! One hop, publisher to subscriber, over iceoryx2 shared memory (woken through a WaitSet, as the
//! services are) and over a Unix domain socket carrying the same bytes, for payloads from 64 B
//! to 4 MB. The time is one way: stamped before sending, taken when the receiver has the bytes.
//! Each is measured with both ends on one CPU (`hop_same_core`) and on two (`hop_cross_core`);
//! see `breadcrumb_benches::placement` for why the placement is pinned. Two CPUs are measured
//! once more holding a CPU latency request of 0 µs (`hop_cross_core_cpu_latency_0`: idle CPUs
//! poll, so waking the other CPU costs no idle exit), where this process may hold one (root).
//!
//! `cargo bench -p breadcrumb-benches --bench transport`

use std::time::Duration;

use breadcrumb_benches::transport::{PAYLOAD_SIZES, Placement, iceoryx2_hops, socket_hops};
use breadcrumb_node::cpu::CpuLatencyRequest;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

fn hops(c: &mut Criterion) {
    for placement in Placement::ALL {
        if placement.cpus().is_err() {
            eprintln!("hop_{}: skipped, one CPU allowed", placement.name());
            continue;
        }
        hops_placed(c, placement, &format!("hop_{}", placement.name()));
    }
    if Placement::CrossCore.cpus().is_ok() {
        match CpuLatencyRequest::hold(0) {
            Ok(_held) => hops_placed(c, Placement::CrossCore, "hop_cross_core_cpu_latency_0"),
            Err(e) => eprintln!("hop_cross_core_cpu_latency_0: skipped: {e}"),
        }
    }
}

fn hops_placed(c: &mut Criterion, placement: Placement, group: &str) {
    let mut group = c.benchmark_group(group);
    for size in PAYLOAD_SIZES {
        group.bench_with_input(BenchmarkId::new("iceoryx2", size), &size, |b, &size| {
            b.iter_custom(|iters| {
                let n = usize::try_from(iters).unwrap_or(usize::MAX);
                let lat = iceoryx2_hops(size, n, 2, placement).expect("iceoryx2 hop");
                Duration::from_nanos(lat.iter().sum())
            });
        });
        group.bench_with_input(BenchmarkId::new("unix_socket", size), &size, |b, &size| {
            b.iter_custom(|iters| {
                let n = usize::try_from(iters).unwrap_or(usize::MAX);
                let lat = socket_hops(size, n, 2, placement).expect("socket hop");
                Duration::from_nanos(lat.iter().sum())
            });
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3));
    targets = hops
}
criterion_main!(benches);
