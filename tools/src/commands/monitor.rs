//! `steerplant monitor`: watch a running plant from outside. A reader of its blackboards
//! only (readers never disturb the RT writers, see `rt_core::bus`), at normal priority, off the
//! EPAS core: steering state, faults, the loops' live latency (published by the plant's non-RT
//! reporter), the CAN link and the live-tuned parameters, refreshed in the terminal with plain
//! ANSI, or as JSON lines for scripts.

use anyhow::{bail, Result};
use rt_core::bus::{
    Bus, BusReader, CanLinkStatsPayload, ChassisStatePayload, DriverCommand, EpasStatePayload,
    LoopStatsPayload, LoopWindowStats, PlantStatusPayload, TuningStatePayload,
};
use rt_core::config::PlantConfig;
use rt_core::runtime::plant::{fault, live_plant_on};
use rt_core::runtime::thread::keep_off_core;
use rt_core::runtime::timer::monotonic_now_ns;
use rt_core::runtime::tuning::TUNABLES;
use serde_json::{json, Value};
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
#[command(after_long_help = MONITOR_HELP)]
pub struct MonitorArgs {
    /// Bus service-name prefix of the running plant (default: runtime.bus_prefix).
    #[arg(long)]
    pub bus_prefix: Option<String>,
    /// Refresh interval (`1s`, `500ms`).
    #[arg(long, default_value = "1s", value_parser = crate::duration::positive)]
    pub interval: Duration,
    /// One JSON object per interval on stdout instead of the terminal view.
    #[arg(long)]
    pub json_lines: bool,
    /// Stop after N refreshes (default: until the plant stops or Ctrl-C).
    #[arg(long)]
    pub count: Option<u64>,
}

const MONITOR_HELP: &str = "\
--json-lines keys (one object per interval; null when not known):
  time_s              monitor time since attach, s
  step                EPAS step of the plant status
  mode, mode_code     INIT 0, RUN 1, DEGRADED 2, FAULT 3 (PS_Mode)
  fault_bits, faults  plant fault bits and their names
  swa_rad, swa_deg    steering-wheel angle
  swa_rate_rad_s      steering-wheel rate, rad/s
  torsion_bar_torque_nm  torsion-bar torque, N m
  rack_force_n        assist force on the rack, N
  tie_rod_force_n     chassis tie-rod force, N
  driver_torque_nm    driver torque in (bus driver: the newest DriverCommand), N m
  vehicle_speed_m_s   vehicle speed the EPAS uses, m/s
  epas, chassis       live latency over window_s (the plant reporter's last intervals):
                      wakeup_p50_us, wakeup_p99_us, wakeup_max_us, compute_p50_us,
                      compute_p99_us, compute_p999_us, compute_max_us, overruns_window,
                      overruns_total, skipped_total, ticks_total
  window_s            span of those figures, s
  can                 link (none | up | lost), faults (PS_CanFaults bits), frame_age_ms (age of
                      the newest DriverCommand); from the link's last 1 s latency interval:
                      e2e_us_p50/_p99/_max (DRIVER_TORQUE received -> answering frame sent),
                      tick_to_wire_us_p50/_p99/_max, e2e_samples; counters frames_in,
                      frames_out, link_lost_events, crc_errors, dropped; locked (phase lock)
  tuning              every live-tunable key: its value in use (see `steerplant set --help`)
Exit status: 0 after --count refreshes or Ctrl-C; 2 when no plant runs on the prefix or it
stopped.";

struct Readers {
    status: BusReader<PlantStatusPayload>,
    epas: BusReader<EpasStatePayload>,
    chassis: BusReader<ChassisStatePayload>,
    driver: BusReader<DriverCommand>,
    loops: BusReader<LoopStatsPayload>,
    tuning: BusReader<TuningStatePayload>,
    can: BusReader<CanLinkStatsPayload>,
}

fn mode_name(m: u32) -> &'static str {
    match m {
        0 => "INIT",
        1 => "RUN",
        2 => "DEGRADED",
        3 => "FAULT",
        _ => "?",
    }
}

fn fault_names(bits: u32) -> Vec<&'static str> {
    [
        (fault::CHASSIS_STALE, "CHASSIS_STALE"),
        (fault::EPAS_CLAMPED, "EPAS_CLAMPED"),
        (fault::CHASSIS_CLAMPED, "CHASSIS_CLAMPED"),
        (fault::DRIVER_STALE, "DRIVER_STALE"),
        (fault::MODEL_LAG, "MODEL_LAG"),
    ]
    .into_iter()
    .filter(|(b, _)| bits & b != 0)
    .map(|(_, n)| n)
    .collect()
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn loop_json(s: &LoopWindowStats) -> Value {
    if s.valid == 0 {
        return Value::Null;
    }
    json!({
        "wakeup_p50_us": us(s.wakeup_p50_ns),
        "wakeup_p99_us": us(s.wakeup_p99_ns),
        "wakeup_max_us": us(s.wakeup_max_ns),
        "compute_p50_us": us(s.compute_p50_ns),
        "compute_p99_us": us(s.compute_p99_ns),
        "compute_p999_us": us(s.compute_p999_ns),
        "compute_max_us": us(s.compute_max_ns),
        "overruns_window": s.overruns_window,
        "overruns_total": s.overruns_total,
        "skipped_total": s.skipped_total,
        "ticks_total": s.ticks_total,
    })
}

/// One refresh's worth of what the plant shows.
fn snapshot(r: &mut Readers, started: Instant) -> Value {
    let s = r.status.read();
    let e = r.epas.read();
    let c = r.chassis.read();
    let d = r.driver.read();
    let l = r.loops.read();
    let t = r.tuning.read();
    let k = r.can.read();
    let link = if d.seq == 0 && k.seq == 0 {
        "none"
    } else if d.link_lost != 0 || k.link_lost != 0 {
        "lost"
    } else {
        "up"
    };
    let age_ms = (d.seq != 0 && d.rx_time_ns != 0)
        .then(|| monotonic_now_ns().saturating_sub(d.rx_time_ns) as f64 * 1e-6);
    // Latencies only from an interval that had samples.
    let lat = |n: u64, v: u64| (k.seq != 0 && n > 0).then(|| us(v));
    let count = |v: u64| (k.seq != 0).then_some(v);
    let tuning: serde_json::Map<String, Value> = TUNABLES
        .iter()
        .enumerate()
        .filter(|_| t.seq != 0)
        .map(|(i, k)| (k.key.to_string(), json!(t.values[i])))
        .collect();
    let v = json!({
        "time_s": started.elapsed().as_secs_f64(),
        "step": s.step,
        "mode": mode_name(s.mode),
        "mode_code": s.mode,
        "fault_bits": s.fault_bits,
        "faults": fault_names(s.fault_bits),
        "swa_rad": e.swa,
        "swa_deg": e.swa.to_degrees(),
        "swa_rate_rad_s": e.swa_rate,
        "torsion_bar_torque_nm": e.torsion_bar_torque,
        "rack_force_n": e.rack_force,
        "tie_rod_force_n": (c.seq != 0).then_some(c.tie_rod_force),
        "driver_torque_nm": (d.seq != 0).then_some(d.steering_torque),
        "vehicle_speed_m_s": e.vehicle_speed,
        "epas": loop_json(&l.epas),
        "chassis": loop_json(&l.chassis),
        "window_s": (l.seq != 0).then_some(l.window_ns as f64 * 1e-9),
        "can": {
            "link": link,
            "faults": (d.seq != 0).then_some(d.can_faults),
            "frame_age_ms": age_ms,
            "e2e_us_p50": lat(k.e2e_samples, k.e2e_p50_ns),
            "e2e_us_p99": lat(k.e2e_samples, k.e2e_p99_ns),
            "e2e_us_max": lat(k.e2e_samples, k.e2e_max_ns),
            "e2e_samples": count(k.e2e_samples),
            "tick_to_wire_us_p50": lat(k.tick_to_wire_samples, k.tick_to_wire_p50_ns),
            "tick_to_wire_us_p99": lat(k.tick_to_wire_samples, k.tick_to_wire_p99_ns),
            "tick_to_wire_us_max": lat(k.tick_to_wire_samples, k.tick_to_wire_max_ns),
            "frames_in": count(k.frames_in),
            "frames_out": count(k.frames_out),
            "link_lost_events": count(k.link_lost_events),
            "crc_errors": count(k.crc_errors),
            "dropped": count(k.dropped),
            "locked": count(k.locked),
        },
        "tuning": if t.seq != 0 { Value::Object(tuning) } else { Value::Null },
    });
    v
}

fn num(v: &Value, k: &str) -> String {
    match v.get(k).and_then(Value::as_f64) {
        Some(x) => format!("{x:.1}"),
        None => "-".into(),
    }
}

/// The terminal view of a snapshot (plain text; the caller adds the ANSI refresh).
fn render(prefix: &str, v: &Value) -> String {
    let f = |k: &str, digits: usize| {
        v.get(k)
            .and_then(Value::as_f64)
            .map_or("-".to_string(), |x| format!("{x:.digits$}"))
    };
    let mut s = format!(
        "steerplant monitor  bus `{prefix}`  step {}  mode {}  faults {}\n\n",
        v["step"],
        v["mode"].as_str().unwrap_or("?"),
        match v["faults"].as_array() {
            Some(a) if !a.is_empty() => a
                .iter()
                .filter_map(Value::as_str)
                .collect::<Vec<_>>()
                .join(" "),
            _ => "none".into(),
        }
    );
    s.push_str(&format!(
        "SWA {} deg   rate {} rad/s   torsion bar {} N m   driver in {} N m\n",
        f("swa_deg", 1),
        f("swa_rate_rad_s", 2),
        f("torsion_bar_torque_nm", 2),
        f("driver_torque_nm", 2)
    ));
    s.push_str(&format!(
        "rack force {} N   tie rod {} N   speed {} m/s\n\n",
        f("rack_force_n", 0),
        f("tie_rod_force_n", 0),
        f("vehicle_speed_m_s", 1)
    ));
    s.push_str(&format!(
        "latency over the last {} s (us)   wake p50    p99    max | compute p50    p99  p99.9    max | overruns window/total\n",
        f("window_s", 1)
    ));
    for name in ["epas", "chassis"] {
        let l = &v[name];
        if l.is_null() {
            s.push_str(&format!("  {name:<8} (not published)\n"));
            continue;
        }
        s.push_str(&format!(
            "  {name:<31} {:>6} {:>6} {:>6} | {:>11} {:>6} {:>6} {:>6} | {}/{}\n",
            num(l, "wakeup_p50_us"),
            num(l, "wakeup_p99_us"),
            num(l, "wakeup_max_us"),
            num(l, "compute_p50_us"),
            num(l, "compute_p99_us"),
            num(l, "compute_p999_us"),
            num(l, "compute_max_us"),
            l["overruns_window"],
            l["overruns_total"]
        ));
    }
    let can = &v["can"];
    s.push_str(&format!(
        "\nCAN link {}  faults {}  frame age {} ms  frames in/out {}/{}  lost events {}  CRC errors {}\n  \
         e2e p50 {} p99 {} max {} us ({} samples)  tick-to-wire p50 {} p99 {} max {} us\n",
        can["link"].as_str().unwrap_or("?"),
        can["faults"],
        num(can, "frame_age_ms"),
        can["frames_in"],
        can["frames_out"],
        can["link_lost_events"],
        can["crc_errors"],
        num(can, "e2e_us_p50"),
        num(can, "e2e_us_p99"),
        num(can, "e2e_us_max"),
        can["e2e_samples"],
        num(can, "tick_to_wire_us_p50"),
        num(can, "tick_to_wire_us_p99"),
        num(can, "tick_to_wire_us_max"),
    ));
    if let Some(t) = v["tuning"].as_object() {
        s.push_str("\nlive parameters\n");
        for (k, x) in t {
            s.push_str(&format!("  {k:<36} {x}\n"));
        }
    }
    s
}

pub fn run(config: &PlantConfig, args: &MonitorArgs) -> Result<()> {
    let prefix = args
        .bus_prefix
        .clone()
        .unwrap_or_else(|| config.runtime.bus_prefix.clone());
    // Never on the EPAS core, never real-time.
    let _ = keep_off_core(config.runtime.epas_core);
    if live_plant_on(&prefix)
        .map_err(anyhow::Error::msg)?
        .is_none()
    {
        bail!(
            "no plant is running on bus prefix `{prefix}` (start `steerplant run`, or name its \
             prefix with --bus-prefix)"
        );
    }
    let node = format!(
        "{}-monitor-{}",
        prefix.replace('/', "-"),
        std::process::id()
    );
    let bus = Bus::with_node_name(&prefix, &node)?;
    let mut r = Readers {
        status: bus.reader()?,
        epas: bus.reader()?,
        chassis: bus.reader()?,
        driver: bus.reader()?,
        loops: bus.reader()?,
        tuning: bus.reader()?,
        can: bus.reader()?,
    };
    rt_core::runtime::signal::install_stop_handler()?;
    let terminal = !args.json_lines && std::io::stdout().is_terminal();
    let started = Instant::now();
    let mut shown = 0u64;
    let mut last_status = (0u64, Instant::now());
    let mut out = std::io::stdout().lock();
    loop {
        // One read of each topic per interval; wake every 50 ms only to notice Ctrl-C.
        let next = Instant::now() + args.interval;
        while Instant::now() < next {
            if rt_core::runtime::signal::stop_requested() {
                return Ok(());
            }
            let left = next.saturating_duration_since(Instant::now());
            std::thread::sleep(left.min(Duration::from_millis(50)));
        }
        let seq = r.status.read().seq;
        if seq != last_status.0 {
            last_status = (seq, Instant::now());
        } else if last_status.1.elapsed() > Duration::from_secs(1) {
            bail!("the plant on bus prefix `{prefix}` stopped (no new status for 1 s)");
        }
        let v = snapshot(&mut r, started);
        if args.json_lines {
            writeln!(out, "{v}")?;
        } else if terminal {
            // Home, draw, clear what is left of the previous frame.
            write!(
                out,
                "\x1b[H{}\x1b[J",
                render(&prefix, &v).replace('\n', "\x1b[K\n")
            )?;
        } else {
            writeln!(out, "{}", render(&prefix, &v))?;
        }
        out.flush()?;
        shown += 1;
        if args.count.is_some_and(|n| shown >= n) {
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monitor_fault_names_follow_the_bits() {
        assert_eq!(
            fault_names(fault::CHASSIS_STALE | fault::MODEL_LAG),
            vec!["CHASSIS_STALE", "MODEL_LAG"]
        );
        assert!(fault_names(0).is_empty());
    }
}
