//! Where the two ends of a hop run: on one CPU, or on two.
//!
//! On this machine (a Firecracker VM whose guest halt-polling is off) the placement, not the
//! payload, decides a hop's latency: a wake-up that has to reach another vCPU costs about 30 µs
//! (the halted vCPU is woken through the hypervisor), one on the same vCPU about 3 µs. Left to
//! the scheduler, a run lands in one mode or the other depending on what ran before it, so the
//! benches pin both ends and report each placement on its own.

/// Why the CPUs of a hop cannot be had.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PlacementError(pub String);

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
    /// [`PlacementError`] if the affinity mask cannot be read, or cross-core is asked for
    /// with a single CPU allowed.
    pub fn cpus(self) -> Result<(usize, usize), PlacementError> {
        let allowed = allowed_cpus()?;
        let first = *allowed
            .first()
            .ok_or_else(|| PlacementError("no CPU in the affinity mask".to_owned()))?;
        match self {
            Placement::SameCore => Ok((first, first)),
            Placement::CrossCore => {
                allowed
                    .get(1)
                    .map(|&second| (first, second))
                    .ok_or_else(|| {
                        PlacementError("a cross-core hop needs two CPUs; one is allowed".to_owned())
                    })
            }
        }
    }
}

/// The CPUs the calling thread may run on, ascending.
///
/// # Errors
/// [`PlacementError`] if the mask cannot be read.
pub fn allowed_cpus() -> Result<Vec<usize>, PlacementError> {
    breadcrumb_node::cpu::allowed_cpus()
        .map_err(|e| PlacementError(format!("sched_getaffinity: {e}")))
}

/// Pins the calling thread to `cpu` until the guard is dropped, which restores its mask.
#[derive(Debug)]
pub struct Pinned {
    saved: Vec<usize>,
}

impl Pinned {
    /// Pins the calling thread to `cpu`.
    ///
    /// # Errors
    /// [`PlacementError`] if the mask cannot be read or set.
    pub fn to(cpu: usize) -> Result<Self, PlacementError> {
        let saved = allowed_cpus()?;
        breadcrumb_node::cpu::pin_current_thread(cpu)
            .map_err(|e| PlacementError(format!("sched_setaffinity to CPU {cpu}: {e}")))?;
        Ok(Self { saved })
    }
}

impl Drop for Pinned {
    fn drop(&mut self) {
        let mut set = rustix::thread::CpuSet::new();
        for &c in &self.saved {
            set.set(c);
        }
        let _ = rustix::thread::sched_setaffinity(None, &set);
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
