//! What the EPAS loop shares with a consumer of its ticks in the same process (the CAN link):
//! when a tick has published, so the answer to a frame leaves as soon as the tick that used
//! it has published, and the grid phase that consumer asks for, so that frames from a
//! simulator arrive a fixed margin before the tick that uses them.
//!
//! # Waking the consumer without a system call on the EPAS thread
//! The EPAS counts its published ticks in an atomic and stores the instant of its next tick.
//! A consumer with nothing left to answer sleeps until that instant on a [`TimerFd`]: the
//! kernel's timer interrupt wakes both threads at once, and on the EPAS's core the
//! lower-priority consumer runs only once the EPAS has published and gone back to sleep. Only
//! a consumer that finds the tick due but not yet published (on another core, or the EPAS
//! late) announces that it waits ([`TickSync::arm_wake`]); then, and only then, the EPAS
//! writes the `eventfd`. Measured on this VM: an `eventfd` write that wakes a thread blocked
//! on the same core costs the writer 3.0-3.4 us (p50) and 10-30 us (p99.9), 1.5 us with no
//! thread to wake; the counter and the flag cost two atomic operations.
//!
//! The phase is an offset of the whole grid from where it started. The consumer sets a
//! target; the EPAS loop moves towards it by at most `max_slew_per_period_ns` per period
//! (never a jump, never a skipped period) and publishes what it applied. The model does not
//! see the phase, so a slewed run stays bit-exact with the offline run.

use super::fd_event::EventFd;
use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};

/// The EPAS loop's tick event and grid phase, shared with one same-process consumer.
#[derive(Debug)]
pub struct TickSync {
    /// Written only while the consumer waits for a due tick.
    wake: EventFd,
    /// Ticks published (EPAS) and taken (consumer).
    published: AtomicU64,
    taken: AtomicU64,
    consumer_waiting: AtomicBool,
    /// The EPAS's next deadline, monotonic ns (0: not known yet).
    next_tick_ns: AtomicU64,
    /// Ticks whose publication had to write the `eventfd`.
    wakes_sent: AtomicU64,
    target_offset_ns: AtomicI64,
    applied_offset_ns: AtomicI64,
    max_slew_per_period_ns: i64,
    slewed_periods: AtomicU64,
    slewed_total_ns: AtomicU64,
}

impl TickSync {
    /// A sync whose grid moves by at most `max_slew_per_period_ns` per period.
    pub fn new(max_slew_per_period_ns: u64) -> io::Result<TickSync> {
        Ok(TickSync {
            wake: EventFd::new()?,
            published: AtomicU64::new(0),
            taken: AtomicU64::new(0),
            consumer_waiting: AtomicBool::new(false),
            next_tick_ns: AtomicU64::new(0),
            wakes_sent: AtomicU64::new(0),
            target_offset_ns: AtomicI64::new(0),
            applied_offset_ns: AtomicI64::new(0),
            max_slew_per_period_ns: max_slew_per_period_ns.min(i64::MAX as u64) as i64,
            slewed_periods: AtomicU64::new(0),
            slewed_total_ns: AtomicU64::new(0),
        })
    }

    /// EPAS side: the tick's state and status are on the bus. Writes the `eventfd` only when
    /// the consumer announced that it waits for this tick (SeqCst on both sides: either it
    /// sees this count or this sees its flag).
    #[inline]
    pub fn notify_published(&self) {
        self.published.fetch_add(1, Ordering::SeqCst);
        if self.consumer_waiting.load(Ordering::SeqCst) {
            self.wakes_sent.fetch_add(1, Ordering::Relaxed);
            self.wake.notify();
        }
    }

    /// EPAS side, before it sleeps: the monotonic instant of its next tick.
    #[inline]
    pub fn set_next_tick_ns(&self, ns: u64) {
        self.next_tick_ns.store(ns, Ordering::Release);
    }

    /// Consumer side: the EPAS's next tick instant (0 before its first tick). It may be in the
    /// past: the EPAS is computing that tick, or late.
    #[inline]
    pub fn next_tick_ns(&self) -> u64 {
        self.next_tick_ns.load(Ordering::Acquire)
    }

    /// Consumer side: the descriptor that becomes readable when the EPAS signals a tick the
    /// consumer waits for (see [`arm_wake`](Self::arm_wake)).
    pub fn event_fd(&self) -> RawFd {
        self.wake.as_raw_fd()
    }

    /// Consumer side: the number of ticks published since the last call.
    #[inline]
    pub fn take_published(&self) -> u64 {
        let published = self.published.load(Ordering::SeqCst);
        let taken = self.taken.swap(published, Ordering::Relaxed);
        published.wrapping_sub(taken)
    }

    /// Consumer side: ticks published and not yet taken.
    #[inline]
    pub fn pending(&self) -> u64 {
        let taken = self.taken.load(Ordering::Relaxed);
        self.published.load(Ordering::SeqCst).wrapping_sub(taken)
    }

    /// Consumer side, before blocking on [`event_fd`](Self::event_fd): announces the wait.
    /// `false`: a tick was published meanwhile, do not block (the announcement is withdrawn).
    /// After the wait, call [`disarm_wake`](Self::disarm_wake).
    #[inline]
    pub fn arm_wake(&self) -> bool {
        // A signal the EPAS sent as the last wait ended would end this one at once.
        self.wake.drain();
        self.consumer_waiting.store(true, Ordering::SeqCst);
        if self.pending() > 0 {
            self.consumer_waiting.store(false, Ordering::SeqCst);
            return false;
        }
        true
    }

    /// Consumer side: the wait is over; resets the event.
    #[inline]
    pub fn disarm_wake(&self) {
        self.consumer_waiting.store(false, Ordering::SeqCst);
        self.wake.drain();
    }

    /// Publications that had to write the `eventfd` (the rest cost the EPAS no system call).
    pub fn wakes_sent(&self) -> u64 {
        self.wakes_sent.load(Ordering::Relaxed)
    }

    /// Consumer side: where the grid should be, ns from its start (positive: later).
    #[inline]
    pub fn request_offset(&self, target_ns: i64) {
        self.target_offset_ns.store(target_ns, Ordering::Release);
    }

    /// The offset the consumer last asked for, ns.
    #[inline]
    pub fn target_offset(&self) -> i64 {
        self.target_offset_ns.load(Ordering::Acquire)
    }

    /// The offset the EPAS grid has reached, ns.
    #[inline]
    pub fn applied_offset(&self) -> i64 {
        self.applied_offset_ns.load(Ordering::Acquire)
    }

    /// Periods in which the grid moved.
    pub fn slewed_periods(&self) -> u64 {
        self.slewed_periods.load(Ordering::Relaxed)
    }

    /// Sum of the absolute moves, ns.
    pub fn slewed_total_ns(&self) -> u64 {
        self.slewed_total_ns.load(Ordering::Relaxed)
    }

    /// EPAS side, once per period: the shift of the next deadline towards the target, bounded
    /// by the slew limit; records it as applied.
    #[inline]
    pub fn next_slew(&self) -> i64 {
        let applied = self.applied_offset_ns.load(Ordering::Relaxed);
        let target = self.target_offset_ns.load(Ordering::Acquire);
        let max = self.max_slew_per_period_ns;
        let d = target.saturating_sub(applied).clamp(-max, max);
        if d != 0 {
            self.applied_offset_ns
                .store(applied.saturating_add(d), Ordering::Release);
            self.slewed_periods.fetch_add(1, Ordering::Relaxed);
            self.slewed_total_ns
                .fetch_add(d.unsigned_abs(), Ordering::Relaxed);
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_signals_only_a_consumer_that_waits_for_it() {
        let s = TickSync::new(20_000).unwrap();
        // Nobody waits: counted, no eventfd write.
        s.notify_published();
        s.notify_published();
        assert_eq!(s.wakes_sent(), 0);
        assert_eq!(s.pending(), 2);
        // A consumer with ticks to take must not block.
        assert!(!s.arm_wake());
        assert_eq!(s.take_published(), 2);
        assert_eq!(s.take_published(), 0);
        // Now it waits: the next tick writes the eventfd once and the descriptor is readable.
        assert!(s.arm_wake());
        s.notify_published();
        assert_eq!(s.wakes_sent(), 1);
        assert!(crate::runtime::fd_event::readable(s.event_fd()).unwrap());
        s.disarm_wake();
        assert!(!crate::runtime::fd_event::readable(s.event_fd()).unwrap());
        assert_eq!(s.take_published(), 1);
        // After the wait: no write.
        s.notify_published();
        assert_eq!(s.wakes_sent(), 1);
        s.set_next_tick_ns(123);
        assert_eq!(s.next_tick_ns(), 123);
    }

    #[test]
    fn a_consumer_never_sleeps_through_a_tick_published_while_it_arms() {
        // The two sides race on separate threads; after every round the consumer either saw
        // the tick (arm_wake false / pending) or was signalled (the eventfd readable).
        let s = std::sync::Arc::new(TickSync::new(20_000).unwrap());
        let producer = {
            let s = s.clone();
            std::thread::spawn(move || {
                for _ in 0..20_000 {
                    s.notify_published();
                    std::hint::spin_loop();
                }
            })
        };
        let mut taken = 0;
        while taken < 20_000 {
            if s.arm_wake() {
                // Blocking is allowed only if a later tick will signal it, or one did.
                let signalled = loop {
                    if crate::runtime::fd_event::readable(s.event_fd()).unwrap() {
                        break true;
                    }
                    if producer.is_finished() {
                        break false;
                    }
                };
                s.disarm_wake();
                taken += s.take_published();
                assert!(
                    signalled || taken == 20_000,
                    "slept through a tick at {taken}"
                );
            } else {
                taken += s.take_published();
            }
        }
        producer.join().unwrap();
    }

    #[test]
    fn slew_is_bounded_per_period_and_reaches_the_target() {
        let s = TickSync::new(20_000).unwrap();
        s.request_offset(-50_000);
        assert_eq!(s.next_slew(), -20_000);
        assert_eq!(s.next_slew(), -20_000);
        assert_eq!(s.next_slew(), -10_000);
        assert_eq!(s.next_slew(), 0);
        assert_eq!(s.applied_offset(), -50_000);
        assert_eq!(s.slewed_periods(), 3);
        assert_eq!(s.slewed_total_ns(), 50_000);
        s.request_offset(5_000);
        assert_eq!(s.next_slew(), 20_000);
        assert_eq!(s.next_slew(), 20_000);
        assert_eq!(s.next_slew(), 15_000);
        assert_eq!(s.applied_offset(), 5_000);
    }
}
