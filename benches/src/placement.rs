//! Where the two ends of a hop run: on one CPU, or on two.
//!
//! On this machine (a Firecracker VM whose guest halt-polling is off) the placement, not the
//! payload, decides a hop's latency: a wake-up that has to reach another vCPU costs about 30 µs
//! (the halted vCPU is woken through the hypervisor), one on the same vCPU about 3 µs. Left to
//! the scheduler, a run lands in one mode or the other depending on what ran before it, so the
//! benches pin both ends and report each placement on its own.

use std::mem::MaybeUninit;

use crate::transport::TransportBenchError;

/// The CPUs of a hop's sender and receiver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placement {
    /// Sender and receiver on the same CPU: the wake-up is a context switch.
    SameCore,
    /// Sender and receiver on two CPUs: the wake-up crosses to the other (possibly idle) CPU.
    CrossCore,
}

impl Placement {
    /// Both placements, in the order they are reported.
    pub const ALL: [Placement; 2] = [Placement::SameCore, Placement::CrossCore];

    /// The name used in JSON keys and benchmark ids.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Placement::SameCore => "same_core",
            Placement::CrossCore => "cross_core",
        }
    }

    /// The (sender, receiver) CPUs among those this process may run on.
    ///
    /// # Errors
    /// [`TransportBenchError`] if the affinity mask cannot be read, or cross-core is asked for
    /// with a single CPU allowed.
    pub fn cpus(self) -> Result<(usize, usize), TransportBenchError> {
        let allowed = allowed_cpus()?;
        let first = *allowed
            .first()
            .ok_or_else(|| TransportBenchError("no CPU in the affinity mask".to_owned()))?;
        match self {
            Placement::SameCore => Ok((first, first)),
            Placement::CrossCore => {
                allowed
                    .get(1)
                    .map(|&second| (first, second))
                    .ok_or_else(|| {
                        TransportBenchError(
                            "a cross-core hop needs two CPUs; one is allowed".to_owned(),
                        )
                    })
            }
        }
    }
}

fn current_mask() -> Result<libc::cpu_set_t, TransportBenchError> {
    let mut set = MaybeUninit::<libc::cpu_set_t>::zeroed();
    // SAFETY: `set` is a properly sized, zeroed cpu_set_t; pid 0 is the calling thread.
    let rc = unsafe {
        libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set.as_mut_ptr())
    };
    if rc != 0 {
        return Err(TransportBenchError(format!(
            "sched_getaffinity: {}",
            std::io::Error::last_os_error()
        )));
    }
    // SAFETY: zero-initialised, then filled by the kernel.
    Ok(unsafe { set.assume_init() })
}

fn set_mask(set: &libc::cpu_set_t) -> Result<(), TransportBenchError> {
    // SAFETY: `set` is a valid cpu_set_t; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) };
    if rc != 0 {
        return Err(TransportBenchError(format!(
            "sched_setaffinity: {}",
            std::io::Error::last_os_error()
        )));
    }
    Ok(())
}

/// The CPUs the calling thread may run on, ascending.
///
/// # Errors
/// [`TransportBenchError`] if the mask cannot be read.
pub fn allowed_cpus() -> Result<Vec<usize>, TransportBenchError> {
    let set = current_mask()?;
    let bits = 8 * std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: CPU_ISSET reads a bit of a valid set, for indices below its size.
    Ok((0..bits)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect())
}

/// Pins the calling thread to `cpu` until the guard is dropped, which restores its mask.
#[derive(Debug)]
pub struct Pinned {
    saved: libc::cpu_set_t,
}

impl Pinned {
    /// Pins the calling thread to `cpu`.
    ///
    /// # Errors
    /// [`TransportBenchError`] if the mask cannot be read or set.
    pub fn to(cpu: usize) -> Result<Self, TransportBenchError> {
        let saved = current_mask()?;
        // SAFETY: an all-zero cpu_set_t is the empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        // SAFETY: CPU_SET writes one bit of a valid set (the kernel rejects an index it lacks).
        unsafe { libc::CPU_SET(cpu, &mut set) };
        set_mask(&set)?;
        Ok(Self { saved })
    }
}

impl Drop for Pinned {
    fn drop(&mut self) {
        let _ = set_mask(&self.saved);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pinning_restores_the_mask() {
        let before = allowed_cpus().expect("mask");
        let (cpu, _) = Placement::SameCore.cpus().expect("cpus");
        {
            let _pin = Pinned::to(cpu).expect("pin");
            assert_eq!(allowed_cpus().expect("mask"), vec![cpu]);
        }
        assert_eq!(allowed_cpus().expect("mask"), before);
    }
}
