//! Real-time plumbing for the loop thread: absolute-deadline sleep, SCHED_FIFO, CPU affinity, mlockall.
//!
//! The binary (and the bench) call these; the library's tick never does. Each setup function returns an
//! [`RtError`] instead of failing the process, so the caller can warn and continue where it is not permitted.

/// A real-time setting that could not be applied (usually: not permitted). Plain and `Copy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtError {
    /// SCHED_FIFO refused.
    Fifo {
        /// Priority asked for.
        priority: i32,
        /// errno.
        errno: i32,
    },
    /// The CPU index is not below CPU_SETSIZE.
    CpuOutOfRange {
        /// CPU asked for.
        cpu: usize,
    },
    /// sched_setaffinity refused.
    Affinity {
        /// CPU asked for.
        cpu: usize,
        /// errno.
        errno: i32,
    },
    /// mlockall refused.
    LockMemory {
        /// errno.
        errno: i32,
    },
}

impl core::fmt::Display for RtError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let os = |e: i32| std::io::Error::from_raw_os_error(e);
        match *self {
            Self::Fifo { priority, errno } => {
                write!(f, "SCHED_FIFO priority {priority}: {}", os(errno))
            }
            Self::CpuOutOfRange { cpu } => write!(f, "CPU {cpu} is out of range"),
            Self::Affinity { cpu, errno } => write!(f, "CPU affinity {cpu}: {}", os(errno)),
            Self::LockMemory { errno } => write!(f, "mlockall: {}", os(errno)),
        }
    }
}

impl std::error::Error for RtError {}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute): the one clock's timer, [`shm_types::clock::sleep_until`].
pub use shm_types::clock::sleep_until;

/// Sets SCHED_FIFO with `priority` (1–99) for the calling thread.
pub fn set_fifo(priority: i32) -> Result<(), RtError> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread; `param` is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Fifo {
            priority,
            errno: rc,
        })
    }
}

/// Returns the calling thread to SCHED_OTHER (for helper threads spawned from a FIFO thread).
pub fn set_normal() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as in `set_fifo`; failure leaves the policy unchanged, which is harmless here.
    unsafe {
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
    }
}

/// Pins the calling thread to `cpu`.
pub fn pin_cpu(cpu: usize) -> Result<(), RtError> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(RtError::CpuOutOfRange { cpu });
    }
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes within it (cpu < CPU_SETSIZE checked above);
    // sched_setaffinity(0, ..) applies to the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Affinity {
            cpu,
            errno: errno(),
        })
    }
}

/// Locks all current and future memory of the process.
pub fn lock_memory() -> Result<(), RtError> {
    // SAFETY: mlockall has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::LockMemory { errno: errno() })
    }
}

/// Applies the `[realtime]` config to the calling thread, warning (not failing) where not permitted.
/// Returns what was applied, for the start-up log and the bench report.
pub fn apply(rt: &crate::config::RealtimeConfig) -> Applied {
    let mut applied = Applied::default();
    if rt.mlockall {
        match lock_memory() {
            Ok(()) => applied.mlockall = true,
            Err(e) => tracing::warn!("{e}; continuing without locked memory"),
        }
    }
    if let Some(cpu) = rt.cpu {
        match pin_cpu(cpu) {
            Ok(()) => applied.cpu = Some(cpu),
            Err(e) => tracing::warn!("{e}; continuing unpinned"),
        }
    }
    if rt.fifo_priority > 0 {
        match set_fifo(rt.fifo_priority) {
            Ok(()) => applied.fifo_priority = rt.fifo_priority,
            Err(e) => tracing::warn!("{e}; continuing with the default scheduler"),
        }
    }
    applied
}

/// What [`apply`] managed to set.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Applied {
    /// SCHED_FIFO priority in effect (0: default scheduler).
    pub fifo_priority: i32,
    /// CPU pinned to.
    pub cpu: Option<usize>,
    /// Whether memory is locked.
    pub mlockall: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::clock::monotonic_ns;

    #[test]
    fn sleep_until_does_not_return_early() {
        let t0 = monotonic_ns();
        let deadline = t0 + 2_000_000;
        sleep_until(deadline);
        assert!(monotonic_ns() >= deadline);
        // A deadline in the past returns at once (behaviour, not timing: it returns at all).
        sleep_until(t0);
    }
}
