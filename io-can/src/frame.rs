//! The classic CAN frame the whole crate passes around, and the clock it is stamped with.

/// Highest 11-bit (standard) identifier.
pub const SFF_MAX: u32 = 0x7FF;
/// Highest 29-bit (extended) identifier.
pub const EFF_MAX: u32 = 0x1FFF_FFFF;

/// A classic CAN 2.0 data frame: identifier, data length and up to 8 data bytes.
///
/// Plain `Copy` data, so it moves through queues and the bridge without allocation.
/// `dlc` is the number of valid bytes in `data` (0..=8); bytes past it are kept zero by the
/// constructors. The fields are public so tests and fault injection can craft any frame,
/// including invalid ones (a `dlc` above 8 is treated as 8 by [`Frame::payload`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Frame {
    /// Identifier without flags (11 bits, or 29 when `extended`).
    pub id: u32,
    /// 29-bit identifier format.
    pub extended: bool,
    /// Data length in bytes, 0..=8.
    pub dlc: u8,
    /// Payload; bytes at and after `dlc` are zero.
    pub data: [u8; 8],
}

impl Frame {
    /// A standard (11-bit) frame; `None` when the id exceeds 11 bits or `data` exceeds 8 bytes.
    pub fn new(id: u32, data: &[u8]) -> Option<Frame> {
        if id > SFF_MAX {
            return None;
        }
        Self::with_format(id, false, data)
    }

    /// A standard or extended frame; `None` when the id or the data does not fit.
    pub fn with_format(id: u32, extended: bool, data: &[u8]) -> Option<Frame> {
        let max = if extended { EFF_MAX } else { SFF_MAX };
        if id > max || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Frame {
            id,
            extended,
            dlc: data.len() as u8,
            data: d,
        })
    }

    /// The valid payload bytes (`dlc` clamped to 8).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.dlc.min(8))]
    }
}

/// CLOCK_MONOTONIC in nanoseconds: the time base of every `now_ns` and receive timestamp in
/// this crate (the runtime's `clock_nanosleep(CLOCK_MONOTONIC)` schedule uses the same clock).
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CLOCK_REALTIME in nanoseconds since the Unix epoch (for candump log timestamps).
pub fn realtime_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

/// A CLOCK_REALTIME instant (ns since the epoch, e.g. a kernel receive stamp) on the
/// CLOCK_MONOTONIC axis. The offset between the clocks is read between two monotonic reads;
/// if a stall (preemption, a VM taking the vCPU) stretched them past 20 µs it is read again
/// (at most 3 times), so the conversion's error stays within half the tightest bracket rather
/// than the length of the stall. Allocation-free.
pub fn realtime_to_monotonic_ns(real_ns: u64) -> u64 {
    let mut best: Option<(u64, u64, u64)> = None; // (bracket width, mono midpoint, realtime)
    for _ in 0..3 {
        let m0 = monotonic_ns();
        let r = realtime_ns();
        let m1 = monotonic_ns();
        let width = m1.saturating_sub(m0);
        if best.is_none_or(|b| width < b.0) {
            best = Some((width, m0 + width / 2, r));
        }
        if width <= 20_000 {
            break;
        }
    }
    let (_, mono, real_now) = best.unwrap_or((0, monotonic_ns(), realtime_ns()));
    mono.saturating_sub(real_now.saturating_sub(real_ns))
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes it.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realtime_stamp_maps_to_the_same_age_on_the_monotonic_axis() {
        let age = 5_000_000;
        let stamp = realtime_ns() - age;
        let mono = realtime_to_monotonic_ns(stamp);
        let now = monotonic_ns();
        let seen_age = now - mono;
        // The age is kept to within the time this test takes between its reads (1 ms is
        // generous; a stamp read as "now" would be off by 5 ms).
        assert!(
            (age..age + 1_000_000).contains(&seen_age),
            "age {seen_age} ns, want {age}"
        );
        // A later stamp lands later; a stamp from the future is clamped to now.
        assert!(realtime_to_monotonic_ns(stamp + 1_000_000) > mono);
        assert!(realtime_to_monotonic_ns(u64::MAX) <= monotonic_ns());
    }
}
