//! The link thread's loop (see the module documentation of [`super`]).

use super::chassis::{CanChassis, CanChassisStats};
use super::latency::{LatencyRecorder, Series};
use super::phase_lock::{LockState, PhaseLock};
use super::record::RecordSink;
use super::{mode, us3, LinkLive, SyncReport};
use crate::candump::{Direction, Replay};
use crate::profile::{CarEps, CarEpsSummary, EpsInputs, MAX_PROFILE_OUTPUTS};
use crate::{
    monotonic_ns, poll_readable, Bridge, BridgeStats, BusLoad, Frame, InboundUpdate, PlantOutputs,
    SignalDesc, Transport, TransportError, MAX_OUTPUT_FRAMES,
};
use hdrhistogram::Histogram;
use rt_core::bus::{
    Bus, BusReader, BusWriter, ChassisStatePayload, DriverCommand, EpasStatePayload,
    PlantStatusPayload, RackLoadPayload,
};
use rt_core::runtime::stats::new_histogram;
use rt_core::runtime::timer::{Clock, MonotonicClock};
use rt_core::runtime::{alloc, TickSync, TimerFd};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Iterations before the allocation count starts.
const WARMUP_ITERATIONS: u64 = 500;
/// Without a tick event: how often the EPAS topic is looked at, ns.
const POLL_NS: u64 = 100_000;
/// Plant status older than this turns PS_Mode into FAULT, ns.
const PLANT_STALE_NS: u64 = 100_000_000;
/// An EPAS silent for this many periods is not running (stopped, or not started).
const EPAS_GONE_PERIODS: u64 = 20;
/// Frames handled per wake-up before the outputs get a look again.
const RX_BATCH: usize = 64;

pub(crate) struct Ports {
    cmd: BusWriter<DriverCommand>,
    epas: BusReader<EpasStatePayload>,
    status: BusReader<PlantStatusPayload>,
    chassis: BusReader<ChassisStatePayload>,
    rack_load: BusWriter<RackLoadPayload>,
    /// `runtime.chassis = "can"`: the chassis-state writer (no chassis loop runs).
    chassis_writer: Option<BusWriter<ChassisStatePayload>>,
    _bus: Bus,
}

impl Ports {
    /// `chassis_over_can`: also take the chassis-state topic's writer.
    pub(crate) fn open(prefix: &str, node: &str, chassis_over_can: bool) -> anyhow::Result<Ports> {
        let bus = Bus::with_node_name(prefix, node)?;
        Ok(Ports {
            cmd: bus.writer::<DriverCommand>()?,
            epas: bus.reader::<EpasStatePayload>()?,
            status: bus.reader::<PlantStatusPayload>()?,
            chassis: bus.reader::<ChassisStatePayload>()?,
            rack_load: bus.writer::<RackLoadPayload>()?,
            chassis_writer: if chassis_over_can {
                Some(bus.writer::<ChassisStatePayload>()?)
            } else {
                None
            },
            _bus: bus,
        })
    }
}

/// What `start_with` prepares for the thread (all `Send`).
pub(crate) struct Parts {
    pub bridge: Bridge,
    /// The car EPS of `can.profile`, beside the plant's own dialect.
    pub car: Option<CarEps>,
    pub port: Option<Box<dyn Transport + Send>>,
    pub replay: Option<Replay>,
    pub record: Option<RecordSink>,
    pub period_ns: u64,
    pub live: Arc<LinkLive>,
    pub latency: LatencyRecorder,
    pub sync: Option<Arc<TickSync>>,
    /// With `sync`: readable at the EPAS's next tick (see [`Link::wait_until`]).
    pub tick_timer: Option<TimerFd>,
    pub lock: Option<PhaseLock>,
    pub sync_report: SyncReport,
    /// EPAS steps per chassis step (`runtime.chassis_ratio()`, at least 1).
    pub chassis_ratio: u64,
    /// `runtime.chassis = "can"`: the link publishes the chassis state.
    pub chassis_over_can: bool,
}

pub(crate) struct LinkSummary {
    pub bridge: BridgeStats,
    pub bus_load: BusLoad,
    pub frames_out: u64,
    pub rx_errors: u64,
    pub epas_gaps: u64,
    pub stale_outputs: u64,
    pub idle_outputs: u64,
    pub ticks_answered: u64,
    pub ticks_coalesced: u64,
    pub replayed: u64,
    pub allocations: u64,
    pub sync: SyncReport,
    pub chassis: Option<CanChassisStats>,
    pub car: Option<CarEpsSummary>,
}

pub(crate) struct Link {
    p: Parts,
    ports: Ports,
    port_closed: bool,
    replay_t0: u64,
    out: [Frame; MAX_OUTPUT_FRAMES + MAX_PROFILE_OUTPUTS],
    /// The newest driver torque the bridge gave, Nm (the car EPS reports it).
    driver_torque_nm: f64,
    counter_sig: Option<SignalDesc>,
    alive: u8,
    phase_error: Box<Histogram<u64>>,
    last_epas_seq: u64,
    last_epas_step: u64,
    last_fresh_ns: u64,
    last_output_ns: u64,
    last_e2e_rx: u64,
    last_lock_rx: u64,
    last_status_seq: u64,
    last_status_ns: u64,
    gap_rounds: u64,
    frames_out: u64,
    rx_errors: u64,
    epas_gaps: u64,
    stale_outputs: u64,
    idle_outputs: u64,
    ticks_answered: u64,
    ticks_coalesced: u64,
    replayed: u64,
    clock: MonotonicClock,
    can_chassis: Option<CanChassis>,
}

impl Link {
    pub(crate) fn new(p: Parts, mut ports: Ports) -> Link {
        let counter_sig = p.bridge.layout().driver.msg.e2e.map(|e| e.counter);
        let now = monotonic_ns();
        let can_chassis = match ports.chassis_writer.take() {
            Some(w) if p.chassis_over_can => Some(CanChassis::new(p.chassis_ratio, w)),
            _ => None,
        };
        Link {
            p,
            ports,
            port_closed: false,
            replay_t0: now,
            out: [Frame::default(); MAX_OUTPUT_FRAMES + MAX_PROFILE_OUTPUTS],
            driver_torque_nm: 0.0,
            counter_sig,
            alive: 0,
            phase_error: Box::new(new_histogram()),
            last_epas_seq: 0,
            last_epas_step: 0,
            last_fresh_ns: 0,
            last_output_ns: now,
            last_e2e_rx: 0,
            last_lock_rx: 0,
            last_status_seq: 0,
            last_status_ns: 0,
            gap_rounds: 0,
            frames_out: 0,
            rx_errors: 0,
            epas_gaps: 0,
            stale_outputs: 0,
            idle_outputs: 0,
            ticks_answered: 0,
            ticks_coalesced: 0,
            replayed: 0,
            clock: MonotonicClock,
            can_chassis,
        }
    }

    pub(crate) fn run(mut self, stop: &AtomicBool) -> LinkSummary {
        let mut iterations = 0u64;
        let mut alloc_base = None;
        while !stop.load(Ordering::Acquire) {
            let now = monotonic_ns();
            let wake = self.next_wake(now);
            self.wait_until(now, wake);
            let now = monotonic_ns();
            // The tick first: the answer to the last frame is waiting.
            let ticked = match &self.p.sync {
                Some(s) => {
                    let n = s.take_published();
                    // Ticks published while the link was still busy: answered once, newest.
                    self.ticks_coalesced += n.saturating_sub(1);
                    n > 0
                }
                None => true,
            };
            if ticked {
                if self.take_epas(now) {
                    self.send_outputs(now, true);
                } else if self.p.sync.is_some() {
                    // Its state was already read and answered with the previous event's.
                    self.ticks_coalesced += 1;
                }
            }
            self.receive_frames();
            self.play_replay(monotonic_ns());
            let now = monotonic_ns();
            self.publish_command(now);
            // After the frames: the newest RACK_LOAD for the boundary the EPAS reads next tick.
            if let Some(c) = &mut self.can_chassis {
                c.update(
                    &self.ports.epas.read(),
                    self.p.bridge.rack_load_at(now),
                    now,
                );
            }
            if now >= self.last_output_ns + 2 * self.p.period_ns {
                self.send_outputs(now, false);
            }
            if let Some(lock) = &mut self.p.lock {
                lock.on_idle(now);
            }
            self.p.latency.maybe_handoff(now);
            self.update_live();
            iterations += 1;
            if iterations == WARMUP_ITERATIONS {
                alloc_base = Some(alloc::thread_allocations());
            }
        }
        let allocations = alloc_base.map_or(0, |b| alloc::thread_allocations() - b);
        // The frames already waiting at the stop (a peer's last ones, such as a car ECU's
        // closing inactive request) are read and counted; nothing answers them.
        self.receive_frames();
        self.update_live();
        self.idle_outputs += self.gap_rounds;
        let mut sync = self.p.sync_report.clone();
        if let Some(lock) = &self.p.lock {
            sync.state = lock.state().name();
            sync.acquisitions = lock.acquisitions();
            sync.losses = lock.losses();
            sync.time_to_lock_ms = lock.time_to_lock_ns().map(|t| t as f64 / 1e6);
            sync.last_phase_error_us = lock.median_error_ns() as f64 / 1e3;
            sync.locked_phase_error_us = us3(&self.phase_error);
        } else {
            sync.state = "off";
        }
        let summary = LinkSummary {
            bridge: *self.p.bridge.stats(),
            bus_load: self.p.bridge.bus_load().clone(),
            frames_out: self.frames_out,
            rx_errors: self.rx_errors,
            epas_gaps: self.epas_gaps,
            stale_outputs: self.stale_outputs,
            idle_outputs: self.idle_outputs,
            ticks_answered: self.ticks_answered,
            ticks_coalesced: self.ticks_coalesced,
            replayed: self.replayed,
            allocations,
            sync,
            chassis: self.can_chassis.as_ref().map(CanChassis::stats),
            car: self.p.car.as_ref().map(CarEps::summary),
        };
        self.p.latency.finish(monotonic_ns());
        summary
    }

    /// The next time something is due without any event: an idle output round, a replay
    /// record, or (without a tick event) the next look at the EPAS topic.
    fn next_wake(&mut self, now: u64) -> u64 {
        let mut wake = self.last_output_ns + 2 * self.p.period_ns;
        if self.p.sync.is_none() {
            wake = wake.min(now + POLL_NS);
        }
        if let Some(r) = &mut self.p.replay {
            if let Some(off) = r.next_offset_ns() {
                wake = wake.min(self.replay_t0 + off);
            }
        }
        wake.max(now)
    }

    /// Sleeps until a frame, a published tick or `wake`.
    ///
    /// With nothing left to answer, the link sleeps until the EPAS's next tick instant on its
    /// own timer: the same timer interrupt wakes both, and on the EPAS's core this thread
    /// runs once the tick has published, at no system call to the EPAS. When that instant has
    /// passed without a publication (the link on another core, the EPAS late), it asks the
    /// EPAS to signal the tick ([`TickSync::arm_wake`]).
    fn wait_until(&mut self, now: u64, wake: u64) {
        let mut fds = [0; 3];
        let mut n = 0;
        if let Some(port) = self.p.port.as_ref().filter(|_| !self.port_closed) {
            if let Some(fd) = port.wait_fd() {
                fds[n] = fd;
                n += 1;
            }
        }
        let mut wait_for_signal = None;
        let mut deadline = wake;
        let mut backstop = 0;
        if let (Some(s), Some(timer)) = (&self.p.sync, &self.p.tick_timer) {
            // The instant first: the EPAS stores its next one after counting the tick it
            // published (Release/Acquire), so a new instant comes with its tick counted.
            let next_tick = s.next_tick_ns();
            if s.pending() > 0 {
                return;
            }
            if next_tick > now && timer.set_at(deadline.min(next_tick)).is_ok() {
                deadline = deadline.min(next_tick);
                fds[n] = timer.as_raw_fd();
                n += 1;
                // The timer carries the exact instant; the relative timeout is a backstop.
                backstop = self.p.period_ns;
            } else if s.arm_wake() {
                fds[n] = s.event_fd();
                n += 1;
                wait_for_signal = Some(s);
            } else {
                return;
            }
        }
        if n == 0 {
            self.clock.sleep_until_ns(deadline);
        } else if deadline > now {
            // An error here (EBADF, ENOMEM) leaves nothing to wait on: the loop goes on at
            // its own deadlines.
            let timeout = Duration::from_nanos(deadline - now + backstop);
            if poll_readable(&fds[..n], timeout).is_err() {
                self.clock.sleep_until_ns(deadline);
            }
        }
        if let Some(s) = wait_for_signal {
            s.disarm_wake();
        }
    }

    /// Hands every waiting frame to the bridge.
    fn receive_frames(&mut self) {
        for _ in 0..RX_BATCH {
            let Some(port) = self.p.port.as_mut().filter(|_| !self.port_closed) else {
                return;
            };
            match port.try_recv() {
                Ok(Some(rx)) => self.on_rx(&rx.frame, rx.timestamp_ns),
                Ok(None) => return,
                // The loopback's simulator has ended: the end of the stream, not an error.
                Err(TransportError::Closed) => {
                    self.port_closed = true;
                    return;
                }
                Err(_) => {
                    self.rx_errors += 1;
                    return;
                }
            }
        }
    }

    /// Injects the replay records due now.
    fn play_replay(&mut self, now: u64) {
        let Some(r) = self.p.replay.as_mut() else {
            return;
        };
        let elapsed = now.saturating_sub(self.replay_t0);
        let mut buf = [Frame::default(); 16];
        let mut n = 0;
        while n < buf.len() {
            match r.due(elapsed) {
                Some(rec) => {
                    buf[n] = rec.frame;
                    n += 1;
                }
                None => break,
            }
        }
        if r.is_done() {
            self.p.live.replay_done.store(1, Ordering::Relaxed);
        }
        for f in &buf[..n] {
            self.replayed += 1;
            self.on_rx(f, now);
        }
    }

    #[inline]
    fn on_rx(&mut self, f: &Frame, t: u64) {
        if let Some(r) = &self.p.record {
            r.push(t, f, Direction::Rx);
        }
        if let Some(car) = self.p.car.as_mut().filter(|c| c.handles(f.id, f.extended)) {
            // A rejected request is the EPS's business (it faults); the bridge never sees it.
            let _ = car.on_frame(f, t);
            return;
        }
        match self.p.bridge.on_frame(f, t) {
            Some(InboundUpdate::DriverTorque { .. }) => {
                if let Some(c) = self.counter_sig {
                    self.alive = c.raw_bits(&f.data) as u8;
                }
            }
            Some(InboundUpdate::RackLoad { force_n }) => {
                self.ports.rack_load.publish(RackLoadPayload {
                    step: self.last_epas_step,
                    seq: 0,
                    tie_rod_force: force_n,
                    frames: self.p.bridge.stats().rack_load_frames,
                    rx_time_ns: t,
                    faults: self.p.bridge.can_faults(),
                    _pad: [0; 6],
                });
            }
            _ => {}
        }
    }

    #[inline]
    fn publish_command(&mut self, now: u64) {
        let mut inp = self.p.bridge.poll(now);
        self.driver_torque_nm = inp.driver_torque_nm;
        if let Some(car) = self.p.car.as_mut() {
            // The car's lane-keeping request replaces ADAS_REQUEST on the external path.
            (inp.adas_torque_nm, inp.adas_enabled) = car.torque_request(now);
        }
        self.ports.cmd.publish(DriverCommand {
            // The newest EPAS step seen: never ahead of the step that samples the command.
            step: self.last_epas_step,
            seq: 0,
            steering_torque: inp.driver_torque_nm,
            external_request: inp.adas_torque_nm,
            vehicle_speed_override: inp.speed_override_mps.unwrap_or(0.0),
            external_enable: u8::from(inp.adas_enabled),
            speed_override_valid: u8::from(inp.speed_override_mps.is_some()),
            alive: self.alive,
            link_lost: u8::from(inp.link_lost),
            can_faults: inp.can_faults,
            road_friction_valid: u8::from(inp.road_friction.is_some()),
            _pad: 0,
            rx_time_ns: self.p.bridge.last_driver_rx_ns().unwrap_or(0),
            // ROAD_FRICTION when valid and fresh, else the configured road.
            road_friction: inp.road_friction.unwrap_or(1.0),
        });
    }

    /// True when a tick's new EPAS payload is on the bus (the set-up payload, published
    /// before the first tick, does not count).
    fn take_epas(&mut self, now: u64) -> bool {
        let e = self.ports.epas.read();
        if e.seq == 0 || e.seq == self.last_epas_seq || e.tick_scheduled_ns == 0 {
            return false;
        }
        self.last_epas_seq = e.seq;
        self.last_epas_step = e.step;
        self.last_fresh_ns = now;
        self.ticks_answered += 1;
        if self.gap_rounds > 0 {
            self.epas_gaps += 1;
            self.stale_outputs += self.gap_rounds;
            self.gap_rounds = 0;
        }
        if e.source_rx_time_ns != 0 && e.source_rx_time_ns > self.last_lock_rx {
            self.last_lock_rx = e.source_rx_time_ns;
            let lead = e.tick_scheduled_ns as i64 - e.source_rx_time_ns as i64;
            if let (Some(lock), Some(sync)) = (&mut self.p.lock, &self.p.sync) {
                let was_locked = lock.state() == LockState::Locked;
                if let Some(target) =
                    lock.observe(now, lead, sync.applied_offset(), sync.target_offset())
                {
                    sync.request_offset(target);
                }
                if was_locked && lock.state() == LockState::Locked {
                    self.phase_error
                        .saturating_record(lock.error_of(lead).unsigned_abs().max(1));
                }
            }
        }
        true
    }

    /// Encodes and sends the outputs due now. `fresh`: from a tick just published (latency
    /// is measured); else an idle round from the newest state there is.
    fn send_outputs(&mut self, now: u64, fresh: bool) {
        if !fresh {
            let epas_running = self.last_fresh_ns != 0
                && now.saturating_sub(self.last_fresh_ns) < EPAS_GONE_PERIODS * self.p.period_ns;
            if epas_running {
                // Counted as stale only if the EPAS comes back: the last ticks before a stop
                // are not a gap.
                self.gap_rounds += 1;
            } else {
                self.idle_outputs += 1 + self.gap_rounds;
                self.gap_rounds = 0;
            }
        }
        let epas = self.ports.epas.read();
        let status = self.ports.status.read();
        let chassis = self.ports.chassis.read();
        if status.seq != self.last_status_seq {
            self.last_status_seq = status.seq;
            self.last_status_ns = now;
        }
        let mut m = if status.seq == 0 {
            mode::INIT
        } else if now.saturating_sub(self.last_status_ns) > PLANT_STALE_NS {
            mode::FAULT
        } else {
            status.mode.min(15) as u8
        };
        if self.p.replay.is_some() && m == mode::RUN {
            m = mode::REPLAY;
        }
        let outputs = PlantOutputs {
            swa_rad: epas.swa,
            swa_rate_rad_s: epas.swa_rate,
            rack_position_m: epas.rack_position,
            rack_velocity_mps: epas.rack_velocity,
            macro_step: epas.boundary_step / self.p.chassis_ratio.max(1),
            rack_force_n: if chassis.seq != 0 {
                chassis.tie_rod_force
            } else {
                epas.rack_force
            },
            mode: m,
            plant_faults: (status.fault_bits & 0xFFFF) as u16,
            overruns: status.epas_overruns.saturating_add(status.chassis_overruns),
        };
        let mut n = self.p.bridge.encode_outputs(&outputs, now, &mut self.out);
        if let Some(car) = self.p.car.as_mut() {
            let eps = EpsInputs {
                swa_rad: epas.swa,
                swa_rate_rad_s: epas.swa_rate,
                driver_torque_nm: self.driver_torque_nm,
            };
            n += car.encode_outputs(&eps, now, &mut self.out[n..]);
        }
        self.last_output_ns = now;
        let mut wire_recorded = false;
        for i in 0..n {
            let f = self.out[i];
            let sent = match self.p.port.as_mut() {
                Some(_) if self.port_closed => continue, // nobody left to send to
                Some(p) => match p.send(&f) {
                    Ok(()) => true,
                    Err(TransportError::Closed) => {
                        self.port_closed = true;
                        continue;
                    }
                    Err(_) => false,
                },
                None => true, // replay without an interface: the outputs go nowhere
            };
            let t = monotonic_ns();
            if !sent {
                self.p.bridge.note_tx_error();
                continue;
            }
            self.frames_out += 1;
            if let Some(r) = &self.p.record {
                r.push(t, &f, Direction::Tx);
            }
            if !fresh {
                continue;
            }
            if !wire_recorded {
                wire_recorded = true;
                self.p
                    .latency
                    .record(Series::TickToWire, t.saturating_sub(epas.tick_scheduled_ns));
            }
            if epas.source_rx_time_ns != 0 && epas.source_rx_time_ns > self.last_e2e_rx {
                self.last_e2e_rx = epas.source_rx_time_ns;
                self.p
                    .latency
                    .record(Series::E2e, t.saturating_sub(epas.source_rx_time_ns));
                self.p.live.e2e_samples.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn update_live(&self) {
        let s = self.p.bridge.stats();
        let l = &self.p.live;
        l.frames_in.store(s.rx_frames, Ordering::Relaxed);
        l.frames_out.store(self.frames_out, Ordering::Relaxed);
        l.link_lost
            .store(u64::from(self.p.bridge.link_lost()), Ordering::Relaxed);
        l.link_lost_events
            .store(s.link_lost_events, Ordering::Relaxed);
        l.crc_errors.store(s.crc_errors, Ordering::Relaxed);
        l.dropped.store(s.dropped, Ordering::Relaxed);
        let locked = self
            .p
            .lock
            .as_ref()
            .is_some_and(|l| l.state() == LockState::Locked);
        l.locked.store(u64::from(locked), Ordering::Relaxed);
    }
}
