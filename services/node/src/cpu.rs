//! The CPUs a process runs on: which it may use and pinning a thread to one (the transport
//! benches, the detector's worker threads), and the kernel's CPU latency QoS request (the
//! supervisor holds one while a graph that asks for it runs; the benches hold one around a
//! measurement). Process utilities, not part of the contract between processes.
//!
//! ```
//! use breadcrumb_node::cpu::{CpuLatencyRequest, allowed_cpus};
//!
//! assert!(!allowed_cpus()?.is_empty());
//! // Where the device cannot be written (not root), the request says why.
//! if let Err(e) = CpuLatencyRequest::hold(0) {
//!     assert!(e.to_string().contains("/dev/cpu_dma_latency"));
//! }
//! # Ok::<(), std::io::Error>(())
//! ```

use std::io::Write as _;

/// The CPUs the calling thread may run on, ascending.
///
/// # Errors
/// The `sched_getaffinity` error.
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    let set = rustix::thread::sched_getaffinity(None)?;
    Ok((0..rustix::thread::CpuSet::MAX_CPU)
        .filter(|&c| set.is_set(c))
        .collect())
}

/// Pins the calling thread to `cpu`.
///
/// # Errors
/// The `sched_setaffinity` error (for example, a CPU this process may not use).
pub fn pin_current_thread(cpu: usize) -> std::io::Result<()> {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    Ok(rustix::thread::sched_setaffinity(None, &set)?)
}

/// The CPU the calling thread is running on.
#[must_use]
pub fn current_cpu() -> usize {
    rustix::thread::sched_getcpu()
}

/// The kernel's CPU latency QoS device (`Documentation/power/pm_qos_interface.rst`).
pub const CPU_LATENCY_DEVICE: &str = "/dev/cpu_dma_latency";

/// Why a CPU latency request could not be held.
#[derive(Debug, thiserror::Error)]
pub enum CpuLatencyError {
    /// The kernel takes a signed 32-bit value.
    #[error("a CPU latency of {0} µs is more than the kernel takes (at most {max} µs)", max = i32::MAX)]
    TooLarge(u32),
    /// The device cannot be opened or written.
    #[error(
        "cannot hold a CPU latency request on {device}: {source} (it needs root, or write access to the device)"
    )]
    Device {
        /// The device.
        device: String,
        /// The error.
        source: std::io::Error,
    },
}

/// A CPU latency QoS request, held while this value lives: no CPU enters an idle state that
/// takes longer than the requested time to wake from (0: idle CPUs poll rather than halt).
///
/// A wake-up on a halted CPU (a publisher on one CPU waking a subscriber's WaitSet on the
/// other) costs that idle state's exit: on a virtual machine whose vCPUs halt into the host, a
/// few tens of microseconds; on the vehicle's own CPU, a deep C-state's exit. Holding a request
/// trades idle power for those microseconds, as `cyclictest` and real-time ROS 2 set-ups do.
/// The request is system-wide and ends when the value is dropped (the kernel drops it when
/// the file closes, so also when the process dies).
#[derive(Debug)]
#[must_use = "the request ends when this value is dropped"]
pub struct CpuLatencyRequest {
    _file: std::fs::File,
    us: u32,
}

impl CpuLatencyRequest {
    /// Holds a request of `us` microseconds on [`CPU_LATENCY_DEVICE`].
    ///
    /// # Errors
    /// [`CpuLatencyError`]: a value the kernel does not take, or a device this process may not
    /// write.
    pub fn hold(us: u32) -> Result<Self, CpuLatencyError> {
        Self::hold_on(std::path::Path::new(CPU_LATENCY_DEVICE), us)
    }

    /// Holds a request of `us` microseconds on `device` (the kernel's, or a stand-in in tests):
    /// the value is written as the native-endian 32-bit integer the device reads.
    ///
    /// # Errors
    /// As [`Self::hold`].
    pub fn hold_on(device: &std::path::Path, us: u32) -> Result<Self, CpuLatencyError> {
        let value = i32::try_from(us).map_err(|_| CpuLatencyError::TooLarge(us))?;
        let failed = |source| CpuLatencyError::Device {
            device: device.display().to_string(),
            source,
        };
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(device)
            .map_err(failed)?;
        file.write_all(&value.to_ne_bytes()).map_err(failed)?;
        Ok(Self { _file: file, us })
    }

    /// The requested latency, microseconds.
    #[must_use]
    pub fn us(&self) -> u32 {
        self.us
    }
}

/// The latency the kernel currently allows all CPUs, microseconds: the strictest request held
/// by any process (2 000 000 000 when there is none).
///
/// # Errors
/// The device cannot be read (it is readable by root only).
pub fn cpu_latency_in_force_us() -> std::io::Result<i32> {
    use std::io::Read;
    let mut value = [0u8; 4];
    std::fs::File::open(CPU_LATENCY_DEVICE)?.read_exact(&mut value)?;
    Ok(i32::from_ne_bytes(value))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pinned_thread_runs_on_its_cpu() {
        let allowed = allowed_cpus().expect("the mask");
        let cpu = allowed[0];
        std::thread::spawn(move || {
            pin_current_thread(cpu).expect("pinned");
            assert_eq!(allowed_cpus().expect("the mask"), [cpu]);
            assert_eq!(current_cpu(), cpu);
        })
        .join()
        .expect("the thread");
    }
}
