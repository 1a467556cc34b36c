//! A wake-up timer that an iceoryx2 `WaitSet` can wait on beside its
//! listeners: a `timerfd` armed at an absolute CLOCK_MONOTONIC instant.
//!
//! Why not the WaitSet's own timeout or `attach_deadline`: iceoryx2 waits
//! with `epoll_wait`, whose timeout it rounds up to whole milliseconds, half
//! a 2 ms tick; a timerfd fires on the kernel's high-resolution timer, as
//! precisely as the `clock_nanosleep` a single-loop sampler sleeps in.

use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;

/// A CLOCK_MONOTONIC timerfd, non-blocking.
#[derive(Debug)]
pub(super) struct WakeTimer {
    fd: FileDescriptor,
}

impl WakeTimer {
    pub(super) fn new() -> std::io::Result<Self> {
        // SAFETY: plain syscall; the fd is owned by the FileDescriptor from here on.
        let raw = unsafe { libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_NONBLOCK | libc::TFD_CLOEXEC) };
        if raw < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let fd = FileDescriptor::new(raw).ok_or_else(|| std::io::Error::other("timerfd_create gave an invalid fd"))?;
        Ok(Self { fd })
    }

    /// Fire once at `at_ns` (CLOCK_MONOTONIC); an instant already past fires
    /// at once. `None` disarms it.
    pub(super) fn arm_at(&self, at_ns: Option<u64>) -> std::io::Result<()> {
        let it_value = match at_ns {
            // A zero it_value disarms a timerfd, so the past is 1 ns after boot.
            Some(t) => libc::timespec {
                tv_sec: (t.max(1) / 1_000_000_000) as libc::time_t,
                tv_nsec: (t.max(1) % 1_000_000_000) as libc::c_long,
            },
            None => libc::timespec { tv_sec: 0, tv_nsec: 0 },
        };
        let spec = libc::itimerspec {
            it_interval: libc::timespec { tv_sec: 0, tv_nsec: 0 },
            it_value,
        };
        // SAFETY: valid fd and pointers to locals for the call's duration.
        let r = unsafe {
            libc::timerfd_settime(
                self.fd.native_handle(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if r < 0 {
            Err(std::io::Error::last_os_error())
        } else {
            Ok(())
        }
    }

    /// Clear its readiness after it fired (the WaitSet reports it until then).
    pub(super) fn drain(&self) {
        let mut expirations = 0u64;
        // SAFETY: reads 8 bytes into a local u64; EAGAIN (not fired) is fine.
        unsafe {
            libc::read(
                self.fd.native_handle(),
                (&mut expirations as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            );
        }
    }
}

impl FileDescriptorBased for WakeTimer {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for WakeTimer {}
