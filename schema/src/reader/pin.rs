//! Keeping a pass and its chunk decoder on two CPUs.
//!
//! The decoder thread and the pass that reads its output wake each other once
//! per batch. On a virtual machine a halted vCPU counts as preempted, so the
//! scheduler puts a woken thread on the CPU of the thread that woke it rather
//! than on the idle one: both then share one CPU and the pipeline runs
//! serially (measured: each chunk's decompression started only when the
//! pass finished handing on the one before). Pinning the pass to its CPU and
//! the decoder to the others for the length of the pass keeps them apart.
//! Where affinity cannot be read or set, nothing is pinned.

/// The pass's thread, pinned to its CPU until this is dropped.
pub(super) struct Pinned {
    /// The CPUs the thread was allowed before, and those left for the decoder.
    #[cfg(target_os = "linux")]
    cpus: (nix::sched::CpuSet, nix::sched::CpuSet),
}

#[cfg(target_os = "linux")]
mod imp {
    use nix::sched::{CpuSet, sched_getaffinity, sched_getcpu, sched_setaffinity};
    use nix::unistd::Pid;

    fn allowed_other_than(cpu: usize, allowed: &CpuSet) -> Option<CpuSet> {
        let mut others = CpuSet::new();
        let mut any = false;
        for c in (0..CpuSet::count()).filter(|&c| c != cpu) {
            if allowed.is_set(c).unwrap_or(false) && others.set(c).is_ok() {
                any = true;
            }
        }
        any.then_some(others)
    }

    impl super::Pinned {
        /// Pins this thread to the CPU it runs on, if another CPU is left for
        /// the decoder; `None` if not (then a decoder thread would only share
        /// this CPU).
        pub(in crate::reader) fn here() -> Option<super::Pinned> {
            let cpu = sched_getcpu().ok()?;
            let allowed = sched_getaffinity(Pid::from_raw(0)).ok()?;
            let others = allowed_other_than(cpu, &allowed)?;
            let mut one = CpuSet::new();
            one.set(cpu).ok()?;
            sched_setaffinity(Pid::from_raw(0), &one).ok()?;
            Some(super::Pinned {
                cpus: (allowed, others),
            })
        }

        /// Keeps the calling thread (the decoder) off the pinned CPU.
        pub(in crate::reader) fn keep_off(&self) {
            let _ = sched_setaffinity(Pid::from_raw(0), &self.cpus.1);
        }
    }

    impl Drop for super::Pinned {
        fn drop(&mut self) {
            let _ = sched_setaffinity(Pid::from_raw(0), &self.cpus.0);
        }
    }
}

#[cfg(not(target_os = "linux"))]
impl Pinned {
    /// Where affinity is not set, a decoder thread runs where the scheduler puts it.
    pub(super) fn here() -> Option<Pinned> {
        (std::thread::available_parallelism().map_or(1, |n| n.get()) > 1).then_some(Pinned {})
    }

    pub(super) fn keep_off(&self) {}
}
