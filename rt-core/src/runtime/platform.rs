//! Platform facts that every latency figure must be read beside.

/// What the machine offers for real-time work.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PlatformFacts {
    /// `uname -r`.
    pub kernel: String,
    /// `uname -v` (carries PREEMPT_RT / PREEMPT_DYNAMIC).
    pub kernel_version: String,
    /// A PREEMPT_RT kernel (`/sys/kernel/realtime` = 1 or `uname -v` contains PREEMPT_RT).
    pub preempt_rt: bool,
    /// A thread of this process may use SCHED_FIFO (tried on a throw-away thread).
    pub sched_fifo: bool,
    /// Online CPUs.
    pub cpus: usize,
}

fn uname() -> (String, String) {
    // SAFETY: zeroed utsname is valid; uname fills NUL-terminated fields.
    unsafe {
        let mut u: libc::utsname = std::mem::zeroed();
        if libc::uname(&mut u) != 0 {
            return (String::new(), String::new());
        }
        let s = |f: &[libc::c_char]| {
            std::ffi::CStr::from_ptr(f.as_ptr())
                .to_string_lossy()
                .into_owned()
        };
        (s(&u.release), s(&u.version))
    }
}

/// True when the running kernel is PREEMPT_RT.
pub fn is_preempt_rt(kernel_version: &str) -> bool {
    let sys = std::fs::read_to_string("/sys/kernel/realtime")
        .map(|s| s.trim() == "1")
        .unwrap_or(false);
    sys || kernel_version.contains("PREEMPT_RT")
}

/// Tries SCHED_FIFO priority 1 on a short-lived thread (does not touch the caller's policy).
pub fn sched_fifo_permitted() -> bool {
    std::thread::spawn(|| super::thread::set_current_fifo(1).is_ok())
        .join()
        .unwrap_or(false)
}

impl PlatformFacts {
    /// Probes the running machine.
    pub fn detect() -> Self {
        let (kernel, kernel_version) = uname();
        Self {
            preempt_rt: is_preempt_rt(&kernel_version),
            sched_fifo: sched_fifo_permitted(),
            cpus: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            kernel,
            kernel_version,
        }
    }
}
