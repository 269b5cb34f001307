//! Transports: how frames get on and off a bus.
//!
//! [`SocketCanTransport`] is a raw SocketCAN socket (kernel filters for exactly the
//! configured inbound ids, kernel receive timestamps); [`loopback_pair`] gives two in-memory
//! ends for unit tests and for running plant and simulator in one process.
//!
//! Receive timestamps are CLOCK_MONOTONIC nanoseconds, the same clock as the bridge's
//! `now_ns`. The kernel stamps SocketCAN frames with CLOCK_REALTIME; the transport converts
//! that to the monotonic clock through the current offset between the two clocks.

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, UNIX_EPOCH};

use socketcan::{
    CanFilter, CanFrame, EmbeddedFrame, ExtendedId, Frame as _, Id, Socket, SocketOptions,
    StandardId,
};

use crate::frame::{monotonic_ns, realtime_to_monotonic_ns, Frame};

/// A frame and when it was received (CLOCK_MONOTONIC ns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RxFrame {
    /// The frame.
    pub frame: Frame,
    /// Receive time, CLOCK_MONOTONIC nanoseconds.
    pub timestamp_ns: u64,
}

/// Transport failures.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The operating system refused.
    #[error("CAN I/O on {iface}: {source}")]
    Io {
        /// Interface (or "loopback").
        iface: String,
        /// Cause.
        source: io::Error,
    },
    /// The frame cannot be represented (id or length out of range).
    #[error("invalid frame: {0:?}")]
    InvalidFrame(Frame),
    /// The other end of a loopback is gone.
    #[error("loopback peer closed")]
    Closed,
    /// The peer's receive queue is full; the frame was dropped.
    #[error("loopback queue full")]
    QueueFull,
}

/// Sends and receives classic CAN frames.
pub trait Transport {
    /// Sends one frame (does not wait for the bus beyond the socket's own buffering).
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError>;
    /// A received frame if one is waiting; never blocks.
    fn try_recv(&mut self) -> Result<Option<RxFrame>, TransportError>;
    /// Waits up to `timeout` for a frame.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<RxFrame>, TransportError>;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<RxFrame>, TransportError> {
        (**self).try_recv()
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<RxFrame>, TransportError> {
        (**self).recv_timeout(timeout)
    }
}

// ---------------------------------------------------------------- loopback

struct Queue {
    frames: Mutex<(VecDeque<RxFrame>, bool)>,
    ready: Condvar,
}

/// One end of an in-memory link: what it sends, the other end receives.
///
/// Each direction is a bounded queue preallocated to `capacity`, so sending never allocates;
/// a full queue drops the frame and returns [`TransportError::QueueFull`] (like a bus
/// without a listener would lose it). Dropping an end closes the link.
pub struct LoopbackEnd {
    rx: Arc<Queue>,
    tx: Arc<Queue>,
    capacity: usize,
}

/// Two connected in-memory ends, each direction holding up to `capacity` frames.
pub fn loopback_pair(capacity: usize) -> (LoopbackEnd, LoopbackEnd) {
    let mk = || {
        Arc::new(Queue {
            frames: Mutex::new((VecDeque::with_capacity(capacity), false)),
            ready: Condvar::new(),
        })
    };
    let (a, b) = (mk(), mk());
    (
        LoopbackEnd {
            rx: a.clone(),
            tx: b.clone(),
            capacity,
        },
        LoopbackEnd {
            rx: b,
            tx: a,
            capacity,
        },
    )
}

impl Drop for LoopbackEnd {
    fn drop(&mut self) {
        for q in [&self.rx, &self.tx] {
            if let Ok(mut g) = q.frames.lock() {
                g.1 = true;
            }
            q.ready.notify_all();
        }
    }
}

impl LoopbackEnd {
    /// Sends with an explicit receive timestamp (for deterministic tests and replay).
    pub fn send_at(&mut self, frame: &Frame, timestamp_ns: u64) -> Result<(), TransportError> {
        let mut g = self.tx.frames.lock().map_err(|_| TransportError::Closed)?;
        if g.1 {
            return Err(TransportError::Closed);
        }
        if g.0.len() >= self.capacity {
            return Err(TransportError::QueueFull);
        }
        g.0.push_back(RxFrame {
            frame: *frame,
            timestamp_ns,
        });
        drop(g);
        self.tx.ready.notify_one();
        Ok(())
    }
}

impl Transport for LoopbackEnd {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.send_at(frame, monotonic_ns())
    }

    fn try_recv(&mut self) -> Result<Option<RxFrame>, TransportError> {
        let mut g = self.rx.frames.lock().map_err(|_| TransportError::Closed)?;
        match g.0.pop_front() {
            Some(f) => Ok(Some(f)),
            None if g.1 => Err(TransportError::Closed),
            None => Ok(None),
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<RxFrame>, TransportError> {
        let deadline = Instant::now() + timeout;
        let mut g = self.rx.frames.lock().map_err(|_| TransportError::Closed)?;
        loop {
            if let Some(f) = g.0.pop_front() {
                return Ok(Some(f));
            }
            if g.1 {
                return Err(TransportError::Closed);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            g = self
                .rx
                .ready
                .wait_timeout(g, deadline - now)
                .map_err(|_| TransportError::Closed)?
                .0;
        }
    }
}

// ---------------------------------------------------------------- SocketCAN

/// Which frames the kernel passes to the socket.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RxFilter<'a> {
    /// Exactly these (id, extended) data frames: the plant's configured inbound ids.
    Exact(&'a [(u32, bool)]),
    /// Everything (a monitor, or a test that wants to see unknown ids reach the bridge).
    All,
    /// Nothing (a send-only socket).
    None,
}

/// A raw SocketCAN socket bound to one interface.
pub struct SocketCanTransport {
    sock: socketcan::CanSocket,
    iface: String,
}

fn to_can(f: &Frame) -> Option<CanFrame> {
    let id: Id = if f.extended {
        Id::Extended(ExtendedId::new(f.id)?)
    } else {
        Id::Standard(StandardId::new(u16::try_from(f.id).ok()?)?)
    };
    if f.dlc > 8 {
        return None;
    }
    CanFrame::new(id, f.payload())
}

fn from_can(c: &CanFrame) -> Option<Frame> {
    match c {
        CanFrame::Data(d) => Frame::with_format(d.raw_id(), d.is_extended(), d.data()),
        _ => None,
    }
}

impl SocketCanTransport {
    /// Opens `iface` (e.g. "vcan0") with the given kernel filter, non-blocking, with kernel
    /// receive timestamps (SO_TIMESTAMPNS).
    pub fn open(iface: &str, filter: RxFilter<'_>) -> Result<SocketCanTransport, TransportError> {
        let io = |source| TransportError::Io {
            iface: iface.to_owned(),
            source,
        };
        let sock = socketcan::CanSocket::open(iface).map_err(io)?;
        match filter {
            RxFilter::All => sock.set_filter_accept_all().map_err(io)?,
            RxFilter::None => sock.set_filter_drop_all().map_err(io)?,
            RxFilter::Exact(ids) => {
                let filters: Vec<CanFilter> = ids
                    .iter()
                    .map(|&(id, ext)| {
                        // Match id, format (EFF flag) and data frames only (RTR flag clear).
                        let flags_mask = libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG;
                        if ext {
                            CanFilter::new(id | libc::CAN_EFF_FLAG, libc::CAN_EFF_MASK | flags_mask)
                        } else {
                            CanFilter::new(id, libc::CAN_SFF_MASK | flags_mask)
                        }
                    })
                    .collect();
                if filters.is_empty() {
                    sock.set_filter_drop_all().map_err(io)?;
                } else {
                    sock.set_filters(&filters).map_err(io)?;
                }
            }
        }
        sock.set_recv_timestamp(true).map_err(io)?;
        sock.set_nonblocking(true).map_err(io)?;
        Ok(SocketCanTransport {
            sock,
            iface: iface.to_owned(),
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    fn io(&self, source: io::Error) -> TransportError {
        TransportError::Io {
            iface: self.iface.clone(),
            source,
        }
    }

    fn read_one(&mut self) -> Result<Option<RxFrame>, TransportError> {
        loop {
            match self.sock.read_frame_with_timestamps() {
                Ok((cf, ts)) => {
                    let Some(frame) = from_can(&cf) else {
                        continue; // remote or error frame: not ours
                    };
                    let timestamp_ns =
                        match ts.socket.and_then(|t| t.duration_since(UNIX_EPOCH).ok()) {
                            Some(real) => realtime_to_monotonic_ns(
                                u64::try_from(real.as_nanos()).unwrap_or(u64::MAX),
                            ),
                            None => monotonic_ns(),
                        };
                    return Ok(Some(RxFrame {
                        frame,
                        timestamp_ns,
                    }));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.io(e)),
            }
        }
    }
}

impl Transport for SocketCanTransport {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let cf = to_can(frame).ok_or(TransportError::InvalidFrame(*frame))?;
        self.sock.write_frame(&cf).map_err(|e| self.io(e))
    }

    fn try_recv(&mut self) -> Result<Option<RxFrame>, TransportError> {
        self.read_one()
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<RxFrame>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.read_one()? {
                return Ok(Some(f));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // ppoll with a nanosecond timeout: poll's millisecond granularity would make a
            // caller waiting for "a frame or the next 1 ms deadline" oversleep by up to 1 ms.
            let left = deadline - now;
            let ts = libc::timespec {
                tv_sec: left.as_secs().min(i32::MAX as u64) as libc::time_t,
                tv_nsec: left.subsec_nanos() as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd: std::os::fd::AsRawFd::as_raw_fd(&self.sock),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, count 1, a valid timespec, no signal mask.
            let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
            if rc < 0 {
                let e = io::Error::last_os_error();
                if e.kind() != io::ErrorKind::Interrupted {
                    return Err(self.io(e));
                }
            }
        }
    }
}
