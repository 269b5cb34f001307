//! Phase lock of the EPAS grid to the simulator's DRIVER_TORQUE frames (`runtime.sync = "can"`).
//!
//! For every frame the link learns, from the EPAS payload that used it, how long before that
//! tick's grid instant it arrived (its *lead*). The lock wants every lead to be the configured
//! margin: a frame that waits longer costs delay, one that arrives later than the tick waits a
//! whole period. It collects the error `lead - margin` (wrapped into half a period either way)
//! over a window of frames taken while the grid stood still, and asks the EPAS to move its
//! grid by the window's median: the median ignores the odd frame a jittery simulator sent
//! late. The EPAS moves towards the target by a bounded slew per period
//! ([`rt_core::runtime::TickSync`]); the grid's total offset stays within three quarters of
//! a period of where it started (a target beyond that is taken the other way round, a whole
//! period less: the same phase), so a simulator that stops, jitters or drifts never takes it
//! further. The quarter period of overlap is hysteresis: a phase near the half-period point
//! does not flip the grid from one end to the other on every window.
//! Pure: no clock, no I/O, no allocation.

/// Frames per measurement window.
pub const WINDOW: usize = 32;

/// The lock's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PhaseLockConfig {
    /// EPAS period, ns.
    pub period_ns: u64,
    /// Wanted lead of a frame before its tick, ns.
    pub margin_ns: u64,
    /// A window median within this acquires the lock (no move), ns.
    pub deadband_ns: u64,
    /// Once locked, a window median within this keeps the lock and does not move the grid,
    /// ns: hysteresis against the window-to-window wander of a simulator's send times.
    pub hold_ns: u64,
    /// No frame for this long: searching again, ns.
    pub lost_after_ns: u64,
}

impl PhaseLockConfig {
    /// The defaults around a period and a margin: locked within 10 us, held within 30 us (the
    /// medians of 32-frame windows from the loopback emulator on this VM wander by more than
    /// 10 us: with one band the lock was lost and retaken 11-23 times in 5-10 s runs), lost
    /// after 100 ms without frames.
    pub fn new(period_ns: u64, margin_ns: u64) -> Self {
        Self {
            period_ns,
            margin_ns,
            deadband_ns: 10_000,
            hold_ns: 30_000,
            lost_after_ns: 100_000_000,
        }
    }
}

/// Where the lock is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum LockState {
    /// No frames (yet, or for `lost_after_ns`): the grid holds its phase.
    #[default]
    Searching,
    /// The grid is moving to a new phase.
    Slewing,
    /// The last window's median was within the deadband.
    Locked,
}

impl LockState {
    /// For reports.
    pub fn name(self) -> &'static str {
        match self {
            LockState::Searching => "searching",
            LockState::Slewing => "slewing",
            LockState::Locked => "locked",
        }
    }
}

/// The lock's state machine.
#[derive(Debug, Clone)]
pub struct PhaseLock {
    cfg: PhaseLockConfig,
    window: [i64; WINDOW],
    n: usize,
    state: LockState,
    last_sample_ns: u64,
    median_error_ns: i64,
    acquisitions: u64,
    losses: u64,
    first_lock_ns: Option<u64>,
    first_sample_ns: Option<u64>,
}

impl PhaseLock {
    /// A lock that has seen nothing.
    pub fn new(cfg: PhaseLockConfig) -> Self {
        Self {
            cfg,
            window: [0; WINDOW],
            n: 0,
            state: LockState::Searching,
            last_sample_ns: 0,
            median_error_ns: 0,
            acquisitions: 0,
            losses: 0,
            first_lock_ns: None,
            first_sample_ns: None,
        }
    }

    /// `lead - margin` wrapped into (-P/2, P/2], ns.
    pub fn error_of(&self, lead_ns: i64) -> i64 {
        let p = self.cfg.period_ns as i64;
        let e = (lead_ns - self.cfg.margin_ns as i64).rem_euclid(p);
        if e > p / 2 {
            e - p
        } else {
            e
        }
    }

    /// One frame's lead before the tick that used it, with the grid's applied and target
    /// offsets now. Returns a new target offset when the grid should move.
    pub fn observe(&mut self, now_ns: u64, lead_ns: i64, applied: i64, target: i64) -> Option<i64> {
        self.last_sample_ns = now_ns;
        self.first_sample_ns.get_or_insert(now_ns);
        if applied != target {
            // Frames measured while the grid moves mix two phases.
            self.state = LockState::Slewing;
            self.n = 0;
            return None;
        }
        self.window[self.n] = self.error_of(lead_ns);
        self.n += 1;
        if self.n < WINDOW {
            if self.state == LockState::Slewing {
                self.state = LockState::Searching;
            }
            return None;
        }
        self.n = 0;
        let mut sorted = self.window;
        sorted.sort_unstable();
        let median = sorted[WINDOW / 2];
        self.median_error_ns = median;
        let band = if self.state == LockState::Locked {
            self.cfg.hold_ns
        } else {
            self.cfg.deadband_ns
        };
        if median.unsigned_abs() <= band {
            if self.state != LockState::Locked {
                self.acquisitions += 1;
                self.first_lock_ns.get_or_insert(now_ns);
            }
            self.state = LockState::Locked;
            return None;
        }
        if self.state == LockState::Locked {
            self.losses += 1;
        }
        self.state = LockState::Slewing;
        // A frame that waits too long (error > 0) wants the tick earlier.
        let p = self.cfg.period_ns as i64;
        let mut next = applied - median;
        if next > Self::max_offset(p) {
            next -= p;
        } else if next < -Self::max_offset(p) {
            next += p;
        }
        Some(next)
    }

    /// The most the grid moves from its start, ns: three quarters of a period.
    pub fn max_offset(period_ns: i64) -> i64 {
        period_ns / 4 * 3
    }

    /// Called when no frame came: after `lost_after_ns` the lock searches again (the grid
    /// keeps the phase it has).
    pub fn on_idle(&mut self, now_ns: u64) {
        if self.state != LockState::Searching
            && now_ns.saturating_sub(self.last_sample_ns) > self.cfg.lost_after_ns
        {
            if self.state == LockState::Locked {
                self.losses += 1;
            }
            self.state = LockState::Searching;
            self.n = 0;
        }
    }

    /// Where the lock is.
    pub fn state(&self) -> LockState {
        self.state
    }
    /// The last window's median error, ns.
    pub fn median_error_ns(&self) -> i64 {
        self.median_error_ns
    }
    /// Transitions into locked.
    pub fn acquisitions(&self) -> u64 {
        self.acquisitions
    }
    /// Transitions out of locked (a phase jump of the frames, or frames gone).
    pub fn losses(&self) -> u64 {
        self.losses
    }
    /// From the first frame to the first lock, ns.
    pub fn time_to_lock_ns(&self) -> Option<u64> {
        Some(self.first_lock_ns? - self.first_sample_ns?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: i64 = 1_000_000;

    /// A simulator sending at `phase` ns after each grid instant of the free grid, with a
    /// bounded-slew EPAS grid (as TickSync applies it): returns the lead of every frame.
    fn simulate(phase: i64, jitter: impl Fn(u64) -> i64, frames: u64) -> (PhaseLock, Vec<i64>) {
        let mut lock = PhaseLock::new(PhaseLockConfig::new(P as u64, 100_000));
        let (mut applied, mut target) = (0i64, 0i64);
        let mut leads = Vec::new();
        for k in 0..frames {
            let rx = k as i64 * P + phase + jitter(k);
            // The first grid instant at or after rx (grid k*P + applied).
            let tick = (rx - applied + P - 1).div_euclid(P) * P + applied;
            let lead = tick - rx;
            leads.push(lead);
            if let Some(t) = lock.observe(k * P as u64, lead, applied, target) {
                target = t;
            }
            applied += (target - applied).clamp(-20_000, 20_000);
        }
        (lock, leads)
    }

    #[test]
    fn locks_to_the_margin_from_any_phase() {
        for phase in [0, 50_000, 300_000, 499_000, 501_000, 900_000, 999_000] {
            let (lock, leads) = simulate(phase, |_| 0, 400);
            assert_eq!(lock.state(), LockState::Locked, "phase {phase}");
            let tail = &leads[300..];
            assert!(
                tail.iter().all(|l| (l - 100_000).abs() <= 10_000),
                "phase {phase}: leads {:?}",
                &tail[..5]
            );
        }
    }

    #[test]
    fn a_few_late_frames_do_not_move_the_grid() {
        // Every 10th frame 300 us late: the median ignores them.
        let (lock, leads) = simulate(400_000, |k| if k % 10 == 0 { 300_000 } else { 0 }, 600);
        assert_eq!(lock.state(), LockState::Locked);
        let on_time: Vec<_> = leads[400..]
            .iter()
            .enumerate()
            .filter(|(i, _)| (i + 400) % 10 != 0)
            .map(|(_, l)| *l)
            .collect();
        assert!(on_time.iter().all(|l| (l - 100_000).abs() <= 10_000));
    }

    #[test]
    fn the_offset_stays_within_three_quarters_of_a_period() {
        // A simulator clock 200 ppm fast drifts 200 ns per period: the grid follows it and
        // wraps the other way round instead of running away.
        let mut lock = PhaseLock::new(PhaseLockConfig::new(P as u64, 100_000));
        let (mut applied, mut target) = (0i64, 0i64);
        let mut max_abs = 0;
        for k in 0..20_000i64 {
            let rx = k * (P - 200) + 400_000;
            let tick = (rx - applied + P - 1).div_euclid(P) * P + applied;
            if let Some(t) = lock.observe(k as u64 * P as u64, tick - rx, applied, target) {
                target = t;
            }
            applied += (target - applied).clamp(-20_000, 20_000);
            max_abs = max_abs.max(applied.abs());
        }
        assert!(max_abs <= P / 4 * 3, "offset reached {max_abs}");
    }

    #[test]
    fn a_phase_at_the_half_period_point_does_not_flip_the_grid() {
        // Frames whose target offset sits at -P/2, jittering +-30 us: the grid settles once
        // and stays (no full-period slews back and forth).
        let (lock, leads) = simulate(
            600_000,
            |k| ((k * 7919) % 61) as i64 * 1_000 - 30_000,
            3_000,
        );
        assert!(lock.losses() <= 1, "lost the lock {} times", lock.losses());
        let late = leads[500..].iter().filter(|l| **l > 500_000).count();
        assert!(late < 30, "{late} frames waited more than half a period");
    }

    #[test]
    fn a_wandering_median_within_the_hold_band_keeps_the_lock() {
        // The send times wander +-15 us every two windows: locked once, never lost, and the
        // grid does not chase the wander. A step of 50 us then moves it and re-locks.
        let wander = |k: u64| {
            if (k / 64).is_multiple_of(2) {
                15_000
            } else {
                -15_000
            }
        };
        let (lock, _) = simulate(400_000, wander, 2_000);
        assert_eq!(lock.state(), LockState::Locked);
        assert_eq!((lock.acquisitions(), lock.losses()), (1, 0));
        let step = |k: u64| if k < 1_000 { 0 } else { 50_000 };
        let (lock, leads) = simulate(400_000, step, 2_000);
        assert_eq!((lock.acquisitions(), lock.losses()), (2, 1));
        assert!(leads[1_900..].iter().all(|l| (l - 100_000).abs() <= 10_000));
    }

    #[test]
    fn no_frames_means_searching_and_no_move() {
        let mut lock = PhaseLock::new(PhaseLockConfig::new(P as u64, 100_000));
        for k in 0..WINDOW as u64 {
            assert_eq!(lock.observe(k * 1_000_000, 100_000, 0, 0), None);
        }
        assert_eq!(lock.state(), LockState::Locked);
        lock.on_idle(WINDOW as u64 * 1_000_000 + 50_000_000);
        assert_eq!(lock.state(), LockState::Locked);
        lock.on_idle(WINDOW as u64 * 1_000_000 + 150_000_000);
        assert_eq!(lock.state(), LockState::Searching);
        assert_eq!(lock.losses(), 1);
    }

    #[test]
    fn error_wraps_into_half_a_period() {
        let lock = PhaseLock::new(PhaseLockConfig::new(P as u64, 100_000));
        assert_eq!(lock.error_of(100_000), 0);
        assert_eq!(lock.error_of(600_000), 500_000);
        assert_eq!(lock.error_of(700_000), -400_000);
        assert_eq!(lock.error_of(0), -100_000);
        assert_eq!(lock.error_of(1_050_000), -50_000);
    }
}
