//! Kernel event descriptors the RT threads signal and wait on: an `eventfd(2)` (a counter
//! another thread makes readable) and a `timerfd(2)` (readable at an absolute monotonic
//! instant), both polled together with a CAN socket. Neither call allocates, blocks or takes a
//! lock a lower-priority thread could hold.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

/// A non-blocking `eventfd` (EFD_NONBLOCK | EFD_CLOEXEC).
#[derive(Debug)]
pub struct EventFd {
    fd: OwnedFd,
}

impl EventFd {
    /// A new event with its counter at zero.
    pub fn new() -> io::Result<EventFd> {
        // SAFETY: plain syscall; the returned descriptor is owned below.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `fd` is a fresh descriptor nobody else owns.
        Ok(EventFd {
            fd: unsafe { OwnedFd::from_raw_fd(fd) },
        })
    }

    /// Adds one to the counter and makes the descriptor readable. Never blocks, never
    /// allocates.
    #[inline]
    pub fn notify(&self) {
        let one: u64 = 1;
        // SAFETY: writes 8 bytes from a valid u64 to our own descriptor. EAGAIN (counter
        // saturated) loses nothing: the descriptor is readable already.
        unsafe {
            libc::write(
                self.fd.as_raw_fd(),
                (&one as *const u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
    }

    /// Reads and resets the counter: the notifications since the last drain (0 if none).
    #[inline]
    pub fn drain(&self) -> u64 {
        let mut v: u64 = 0;
        // SAFETY: reads 8 bytes into a valid u64 from our own descriptor.
        let n = unsafe {
            libc::read(
                self.fd.as_raw_fd(),
                (&mut v as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
        if n == std::mem::size_of::<u64>() as isize {
            v
        } else {
            0
        }
    }
}

impl AsRawFd for EventFd {
    fn as_raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}

/// A non-blocking `timerfd` on `CLOCK_MONOTONIC` (TFD_NONBLOCK | TFD_CLOEXEC).
#[derive(Debug)]
pub struct TimerFd {
    fd: OwnedFd,
}

impl TimerFd {
    /// A disarmed timer.
    pub fn new() -> io::Result<TimerFd> {
        // SAFETY: plain syscall; the returned descriptor is owned below.
        let fd = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        if fd < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `fd` is a fresh descriptor nobody else owns.
        Ok(TimerFd {
            fd: unsafe { OwnedFd::from_raw_fd(fd) },
        })
    }

    /// Makes the descriptor readable at the monotonic instant `ns` (at once if it has passed);
    /// replaces any earlier setting and clears an expiry not yet read. Never blocks.
    #[inline]
    pub fn set_at(&self, ns: u64) -> io::Result<()> {
        // it_value 0 would disarm: the earliest real instant instead.
        let ns = ns.max(1);
        let spec = libc::itimerspec {
            it_interval: libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            it_value: libc::timespec {
                tv_sec: (ns / 1_000_000_000) as libc::time_t,
                tv_nsec: (ns % 1_000_000_000) as libc::c_long,
            },
        };
        // SAFETY: our own descriptor, a valid itimerspec, no old value wanted.
        let rc = unsafe {
            libc::timerfd_settime(
                self.fd.as_raw_fd(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if rc < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }
}

impl AsRawFd for TimerFd {
    fn as_raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}

/// Whether `fd` is readable now (a zero-timeout `poll`).
pub fn readable(fd: RawFd) -> io::Result<bool> {
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd, zero timeout.
    let rc = unsafe { libc::poll(&mut p, 1, 0) };
    if rc < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(rc > 0 && p.revents & libc::POLLIN != 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_counts_notifications_and_resets() {
        let e = EventFd::new().unwrap();
        assert_eq!(e.drain(), 0);
        e.notify();
        e.notify();
        assert!(readable(e.as_raw_fd()).unwrap());
        assert_eq!(e.drain(), 2);
        assert_eq!(e.drain(), 0);
        assert!(!readable(e.as_raw_fd()).unwrap());
    }

    #[test]
    fn timer_is_readable_from_its_instant_and_a_new_setting_clears_it() {
        let now = crate::runtime::timer::monotonic_now_ns();
        let t = TimerFd::new().unwrap();
        assert!(!readable(t.as_raw_fd()).unwrap());
        t.set_at(now + 3_600_000_000_000).unwrap();
        assert!(!readable(t.as_raw_fd()).unwrap());
        t.set_at(now).unwrap(); // passed: at once
        assert!(readable(t.as_raw_fd()).unwrap());
        t.set_at(now + 3_600_000_000_000).unwrap();
        assert!(!readable(t.as_raw_fd()).unwrap());
    }
}
