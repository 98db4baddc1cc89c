//! The CPU latency QoS request: what it writes, how it fails, and (where this process may)
//! that the kernel enforces it while it is held and not after.

use breadcrumb_node::cpu::{
    CPU_LATENCY_DEVICE, CpuLatencyError, CpuLatencyRequest, cpu_latency_in_force_us,
};

#[test]
fn the_request_is_written_as_the_native_32_bit_integer_the_kernel_reads() {
    let dir = tempfile::tempdir().unwrap();
    let device = dir.path().join("cpu_dma_latency");
    std::fs::write(&device, b"").unwrap();
    let request = CpuLatencyRequest::hold_on(&device, 25).unwrap();
    assert_eq!(request.us(), 25);
    assert_eq!(std::fs::read(&device).unwrap(), 25i32.to_ne_bytes());
}

#[test]
fn a_device_that_cannot_be_opened_is_named_in_the_error() {
    let err = CpuLatencyRequest::hold_on(std::path::Path::new("/nonexistent/cpu_dma_latency"), 0)
        .unwrap_err();
    assert!(matches!(err, CpuLatencyError::Device { .. }));
    let text = err.to_string();
    assert!(text.contains("/nonexistent/cpu_dma_latency"), "{text}");
    assert!(text.contains("root"), "{text}");
}

#[test]
fn a_latency_beyond_the_kernels_range_is_refused() {
    let err = CpuLatencyRequest::hold(u32::MAX).unwrap_err();
    assert!(matches!(err, CpuLatencyError::TooLarge(u32::MAX)), "{err}");
}

#[test]
fn the_kernel_enforces_the_request_while_it_is_held() {
    // Only where this process may use the device (root on Linux); elsewhere there is nothing
    // to check, and the test says so.
    let Ok(before) = cpu_latency_in_force_us() else {
        eprintln!("{CPU_LATENCY_DEVICE} is not readable here: nothing to check");
        return;
    };
    if before == 0 {
        // Another process (a bench, tuned) holds 0 µs already: ours could not be told apart.
        eprintln!("a 0 µs request is already in force: nothing to check");
        return;
    }
    let request = CpuLatencyRequest::hold(0).unwrap();
    assert_eq!(cpu_latency_in_force_us().unwrap(), 0);
    drop(request);
    // Released: back to what it was.
    assert_eq!(cpu_latency_in_force_us().unwrap(), before);
}
