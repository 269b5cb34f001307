//! The soak's sampling loop, every 2 ms until the end: the start-up state just before the
//! warm-up ends, each fault injected when due (a chassis kill restarted after its duration),
//! each fault judged once its check window has passed, VmRSS once a second, a status line.

use super::roles::Roles;
use super::setup::Plan;
use super::words::fmt_t;
use crate::soak::invariants::{self, EventData, EventResult, StreamGaps};
use crate::soak::monitor::{DiagSample, Monitor};
use crate::soak::run::files::write_event_files;
use crate::soak::schedule::{FaultEvent, FaultKind, RANGE_RAW, UNKNOWN_ID};
use anyhow::{anyhow, Result};
use rt_core::runtime::plant::ChassisStart;
use rt_core::runtime::signal;
use rt_core::runtime::timer::monotonic_now_ns;
use std::io::Write as _;
use std::sync::MutexGuard;
use std::time::Duration;

/// What the sampling loop gathered.
pub(super) struct Progress {
    pub(super) injected: Vec<FaultEvent>,
    pub(super) judged: Vec<EventResult>,
    /// The next scheduled fault's index.
    next: usize,
    /// When the killed chassis restarts, monotonic ns.
    restart_at: Option<u64>,
    /// (s since t0, KiB).
    pub(super) rss: Vec<(f64, u64)>,
    next_rss: u64,
    next_status: u64,
    /// PLANT_STATUS mode just before the warm-up ended.
    pub(super) run_mode: Option<u8>,
    /// PLANT_DIAG just before the warm-up ended.
    pub(super) startup_diag: Option<DiagSample>,
    /// RSS growth counts from here (s since t0): after the first fault was judged.
    pub(super) rss_from: Option<f64>,
    pub(super) interrupted: bool,
    /// A role ended early: the soak reports this error once everything stopped.
    pub(super) setup_error: Option<anyhow::Error>,
}

/// Samples until the end of the soak (and its last faults judged), SIGINT/SIGTERM, or the
/// EPAS loop ending.
pub(super) fn sample_until_end(plan: &Plan, roles: &mut Roles) -> Result<Progress> {
    let t0 = roles.t0;
    let mut p = Progress {
        injected: Vec::new(),
        judged: Vec::new(),
        next: 0,
        restart_at: None,
        rss: Vec::with_capacity(plan.opts.duration.as_secs() as usize + 16),
        next_rss: t0,
        next_status: t0 + plan.opts.status_every.as_nanos() as u64,
        run_mode: None,
        startup_diag: None,
        rss_from: None,
        interrupted: false,
        setup_error: None,
    };
    let s = Sampler { plan, t0 };
    loop {
        let now = monotonic_now_ns();
        if s.ended(&mut p, roles, now) {
            return Ok(p);
        }
        s.note_startup(&mut p, now)?;
        s.inject_due(&mut p, roles, now)?;
        s.restart_chassis_due(&mut p, roles, now)?;
        s.judge_due(&mut p, now)?;
        s.sample_rss(&mut p, now);
        s.status_due(&mut p, roles, now)?;
        std::thread::sleep(Duration::from_millis(2));
    }
}

struct Sampler<'p, 'a> {
    plan: &'p Plan<'a>,
    t0: u64,
}

impl Sampler<'_, '_> {
    /// `d` after t0, monotonic ns.
    fn ns(&self, d: Duration) -> u64 {
        self.t0 + d.as_nanos() as u64
    }
    fn since_t0(&self, now: u64) -> Duration {
        Duration::from_nanos(now - self.t0)
    }
    fn monitor(&self) -> Result<MutexGuard<'_, Monitor>> {
        self.plan
            .mon
            .lock()
            .map_err(|_| anyhow!("monitor poisoned"))
    }

    /// After the end, only until the last faults are judged (their windows end by then).
    fn ended(&self, p: &mut Progress, roles: &Roles, now: u64) -> bool {
        let end = self.ns(self.plan.opts.duration);
        if now >= end && (p.judged.len() == p.injected.len() || now >= end + 1_000_000_000) {
            return true;
        }
        if signal::stop_requested() {
            p.interrupted = true;
            return true;
        }
        if roles.epas.handle.is_finished() {
            p.setup_error = Some(anyhow!("the EPAS loop ended early"));
            return true;
        }
        false
    }

    /// The mode and diagnostics the plant settled in, just before the warm-up ends.
    fn note_startup(&self, p: &mut Progress, now: u64) -> Result<()> {
        let warmup = self.plan.opts.timing.warmup;
        if p.run_mode.is_none() && now >= self.ns(warmup.saturating_sub(Duration::from_millis(200)))
        {
            let m = self.monitor()?;
            p.run_mode = Some(m.last_status.mode);
            p.startup_diag = m.diag_at(now);
        }
        Ok(())
    }

    /// Injects the next scheduled fault once it is due (none after the end).
    fn inject_due(&self, p: &mut Progress, roles: &mut Roles, now: u64) -> Result<()> {
        let o = self.plan.opts;
        let Some(ev) = o.schedule.events.get(p.next) else {
            return Ok(());
        };
        if now >= self.ns(o.duration) || now < self.ns(ev.at) {
            return Ok(());
        }
        let actual = FaultEvent {
            at: self.since_t0(now),
            kind: ev.kind,
        };
        let faults = &roles.sim.faults;
        match ev.kind {
            FaultKind::Cut(d) => faults.cut_torque(d),
            FaultKind::Crc(n) => faults.corrupt_crc(n),
            FaultKind::Counter(k) => faults.jump_counter(k),
            FaultKind::Dlc(n) => faults.wrong_dlc(n),
            FaultKind::Unknown(n) => faults.burst_unknown(n, UNKNOWN_ID),
            FaultKind::Range(n) => faults.out_of_range_torque(n, RANGE_RAW),
            FaultKind::Load(d) => roles.load.load(d),
            FaultKind::RackLoad(d) => faults.pause_rack_load(d),
            FaultKind::EcuCut(d) => faults.cut_ecu(d),
            FaultKind::EcuChecksum(n) => faults.corrupt_ecu_checksum(n),
            FaultKind::EcuCounter(k) => faults.jump_ecu_counter(k),
            FaultKind::Chassis(d) => {
                roles.chassis.kill()?;
                p.restart_at = Some(now + d.as_nanos() as u64);
            }
        }
        println!("soak: {} injected {}", fmt_t(actual.at), actual.kind);
        p.injected.push(actual);
        p.next += 1;
        Ok(())
    }

    /// Restarts a killed chassis loop once its outage is over; it joins the EPAS's grid.
    fn restart_chassis_due(&self, p: &mut Progress, roles: &mut Roles, now: u64) -> Result<()> {
        if p.restart_at.is_none_or(|r| now < r) {
            return Ok(());
        }
        // 50 ms: the new loop's thread and bus set-up, with margin; the fault's outage is its
        // duration plus this.
        let period = self.plan.config.runtime.chassis_period_ns();
        let start = ChassisStart::join_grid(roles.grid, period, Duration::from_millis(50));
        roles.chassis.restart(self.plan, start)?;
        p.restart_at = None;
        println!(
            "soak: {} chassis restarted (incarnation {}, step {})",
            fmt_t(self.since_t0(now)),
            roles.chassis.started,
            start.first_step
        );
        Ok(())
    }

    /// Judges every fault whose check window has passed.
    fn judge_due(&self, p: &mut Progress, now: u64) -> Result<()> {
        let (o, t) = (self.plan.opts, &self.plan.opts.timing);
        while p.judged.len() < p.injected.len() {
            let i = p.judged.len();
            let ev = p.injected[i];
            let w = ev.windows(t);
            // The check may slide up to two periods later, while clear of the next fault's
            // reference period and of the end of the soak.
            let mut slide_to = (w.check_end + 2 * t.period).min(o.duration);
            if let Some(n) = o.schedule.events.get(i + 1) {
                slide_to = slide_to.min(n.at.saturating_sub(t.margin)).max(w.check_end);
            }
            if now < self.ns(slide_to) + 150_000_000 {
                break;
            }
            let r = self.judge_one(p, ev, slide_to)?;
            println!(
                "soak: {} judged {}",
                fmt_t(self.since_t0(now)),
                judged_words(&r)
            );
            p.judged.push(r);
            p.rss_from
                .get_or_insert((now - self.t0) as f64 * 1e-9 + 0.5);
        }
        Ok(())
    }

    /// One fault against its reference period, its plot written beside soak.json.
    fn judge_one(&self, p: &Progress, ev: FaultEvent, slide_to: Duration) -> Result<EventResult> {
        let (plan, t) = (self.plan, &self.plan.opts.timing);
        let w = ev.windows(t);
        // Copied out at once: the simulator's thread (SCHED_FIFO) records every frame into
        // the monitor, so this thread must not hold it while it writes files and judges.
        let (swa, status, diag_before, diag_after, long_gaps, eps, ecu_gaps, dropout) = {
            let m = self.monitor()?;
            (
                m.swa_between(self.ns(w.ref_start), self.ns(slide_to)),
                m.status_between(self.ns(w.start), self.ns(slide_to)),
                m.diag_at(self.ns(w.start).saturating_sub(1)),
                m.diag_at(self.ns(w.check_end)),
                m.long_gaps.clone(),
                m.car
                    .is_some()
                    .then(|| m.eps_between(self.ns(w.ref_start), self.ns(slide_to))),
                m.ecu_long_gaps.clone(),
                m.ecu_dropout(),
            )
        };
        let data = EventData {
            event: ev,
            t0_ns: self.t0,
            swa: &swa,
            status: &status,
            diag_before,
            diag_after,
            slide_to: Some(slide_to),
            eps: eps.as_deref(),
        };
        if let Err(e) = write_event_files(&plan.opts.out, p.judged.len(), &ev, t, self.t0, &swa) {
            eprintln!("soak: writing the plot of {}: {e:#}", ev.kind);
        }
        let (tol, env) = (&plan.opts.tolerance, &plan.env);
        let mut r = invariants::judge_event(&data, t, tol, env, p.run_mode.unwrap_or(0));
        let span = (w.ref_start.as_secs_f64(), slide_to.as_secs_f64());
        r.disturbed_by = StreamGaps::classify(&long_gaps, env.link_timeout, self.t0, &p.injected)
            .within(span)
            .or_else(|| {
                StreamGaps::classify_ecu(&ecu_gaps, dropout, self.t0, &p.injected)
                    .within(span)
                    .map(|d| format!("the car ECU's requests: {d}"))
            });
        Ok(r)
    }

    fn sample_rss(&self, p: &mut Progress, now: u64) {
        if now >= p.next_rss {
            if let Some(k) = vm_rss_kib() {
                p.rss.push(((now - self.t0) as f64 * 1e-9, k));
            }
            p.next_rss += 1_000_000_000;
        }
    }

    /// The status line, every `status_every`.
    fn status_due(&self, p: &mut Progress, roles: &Roles, now: u64) -> Result<()> {
        if now < p.next_status {
            return Ok(());
        }
        let o = self.plan.opts;
        p.next_status += o.status_every.as_nanos() as u64;
        let live = roles.epas.reporter.live();
        let e = live.iter().find(|l| l.name == "epas");
        // Copied out: not held while printing (a full pipe blocks the print).
        let (last_swa, last_status) = {
            let m = self.monitor()?;
            (m.last_swa, m.last_status)
        };
        let el = self.since_t0(now);
        println!(
            "soak {:>8} / {} ({} left) | EPAS wake-up p99 {:.1} us, compute p99 {:.1} us (last \
             interval), overruns {} | faults {}/{} injected, {} judged ({} failed) | SWA {:+.1} \
             deg, mode {}, fault bits CAN {:#06x} plant {:#06x} | RSS {:.1} MiB",
            fmt_t(el),
            fmt_t(o.duration),
            fmt_t(o.duration.saturating_sub(el)),
            e.map_or(0.0, |l| l.last_wakeup.p99 as f64 / 1e3),
            e.map_or(0.0, |l| l.last_compute.p99 as f64 / 1e3),
            e.map_or(0, |l| l.counters.overruns),
            p.injected.len(),
            o.schedule.events.len(),
            p.judged.len(),
            p.judged.iter().filter(|r| r.failed()).count(),
            last_swa.to_degrees(),
            last_status.mode,
            last_status.can_faults,
            last_status.plant_faults,
            p.rss.last().map_or(0.0, |r| r.1 as f64 / 1024.0)
        );
        let _ = std::io::stdout().flush();
        Ok(())
    }
}

/// A judged fault in one line: detection, fault bits, SWA against its tolerance, counts.
fn judged_words(r: &EventResult) -> String {
    format!(
        "{}: detected {}, moved SWA by up to {:.2} deg, fault bits cleared {}, SWA rms {:.3} deg \
         (tolerance {:.2}, window {:.2}-{:.2} s{}), counts {}{}",
        r.spec,
        match r.detected {
            Some(true) => format!("yes ({:.1} ms)", r.detect_ms.unwrap_or(0.0)),
            Some(false) => "NO".into(),
            None => "n/a".into(),
        },
        r.during_max_deg,
        if r.cleared { "yes" } else { "NO" },
        r.rms_deg,
        r.tol_deg,
        r.window_s.0,
        r.window_s.1,
        match r.recovery_delay_s {
            Some(d) if d > 0.0 => format!(", {d:.2} s later than planned"),
            Some(_) => String::new(),
            None => ", NOT recovered".into(),
        },
        match (r.counts_ok, r.eps_faults) {
            (Some(true), _) => "exact".to_string(),
            (Some(false), Some(n)) if n != r.eps_faults_expected => format!(
                "WRONG (EPS steering faults {n}, expected {})",
                r.eps_faults_expected
            ),
            (Some(false), _) => "WRONG".to_string(),
            (None, _) => "no PLANT_DIAG".to_string(),
        },
        match &r.disturbed_by {
            Some(d) => format!(" - NOT JUDGED: {d}"),
            None => String::new(),
        }
    )
}

/// VmRSS of this process, KiB.
fn vm_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    l.split_whitespace().nth(1)?.parse().ok()
}
