//! CLOCK_MONOTONIC in nanoseconds (shared by every process on the box, so a
//! timestamp taken in one node can be compared in another) and absolute sleeps.

/// Now, CLOCK_MONOTONIC, ns.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until CLOCK_MONOTONIC reaches `deadline_ns` (absolute: no drift
/// accumulates across periods).
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: clock_nanosleep reads the timespec we own; remaining time is unused with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// User plus system CPU time of this process and its context switches.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct ProcessUsage {
    /// User plus system CPU time, s.
    pub cpu_s: f64,
    /// User CPU time, s.
    pub user_s: f64,
    /// System CPU time, s.
    pub system_s: f64,
    /// Voluntary context switches (the process waited).
    pub voluntary_ctx_switches: i64,
    /// Involuntary context switches (the process was preempted).
    pub involuntary_ctx_switches: i64,
    /// Peak resident set size, KiB.
    pub max_rss_kib: i64,
}

/// This process's own resource usage.
pub fn process_usage() -> ProcessUsage {
    usage_of(libc::RUSAGE_SELF)
}

/// CPU time, s, of every child this process has reaped so far: the launcher
/// reads it around each reap to learn what a killed node had used.
pub fn reaped_children_cpu_s() -> f64 {
    usage_of(libc::RUSAGE_CHILDREN).cpu_s
}

fn usage_of(who: libc::c_int) -> ProcessUsage {
    // SAFETY: getrusage fills the zeroed struct we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(who, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    let (user_s, system_s) = (tv(ru.ru_utime), tv(ru.ru_stime));
    ProcessUsage {
        cpu_s: user_s + system_s,
        user_s,
        system_s,
        voluntary_ctx_switches: ru.ru_nvcsw,
        involuntary_ctx_switches: ru.ru_nivcsw,
        max_rss_kib: ru.ru_maxrss,
    }
}
