//! Guest-side SocketCAN checks, run inside the qemu guest by tests/vcan_guest.rs (it also
//! runs on any Linux host with a vcan interface: `vcan_check vcan0`).
//!
//! Prints one `VCAN-CHECK <name> PASS|FAIL <detail>` line per check and a final
//! `VCAN-CHECK-DONE pass=N fail=M`; exits non-zero when a check failed.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use io_can::candump::parse_line;
use io_can::sim::PlantMessage;
use io_can::*;

const MS: u64 = 1_000_000;

type Check = fn(&Ctx) -> Result<String, String>;

struct Ctx {
    iface: String,
    db: Database,
}

impl Ctx {
    fn bridge(&self) -> Bridge {
        Bridge::new(&self.db, &BridgeConfig::default()).expect("bridge")
    }
    fn plant(&self, b: &Bridge) -> Result<SocketCanTransport, String> {
        let ids: Vec<(u32, bool)> = b.inbound_ids().into_iter().flatten().collect();
        SocketCanTransport::open(&self.iface, RxFilter::Exact(&ids)).map_err(|e| e.to_string())
    }
    fn sim(&self, b: &Bridge) -> Result<SocketCanTransport, String> {
        let ids: Vec<(u32, bool)> = b
            .layout()
            .outbound()
            .map(|(_, m)| (m.id, m.extended))
            .collect();
        SocketCanTransport::open(&self.iface, RxFilter::Exact(&ids)).map_err(|e| e.to_string())
    }
}

fn hex(f: &Frame) -> String {
    let mut s = format!("{:03X}#", f.id);
    for b in f.payload() {
        s.push_str(&format!("{b:02X}"));
    }
    s
}

fn e<T: std::fmt::Display>(x: T) -> String {
    x.to_string()
}

fn drain(t: &mut SocketCanTransport, wait: Duration) -> Result<Vec<RxFrame>, String> {
    let mut v = Vec::new();
    while let Some(f) = t.recv_timeout(wait).map_err(e)? {
        v.push(f);
    }
    Ok(v)
}

/// 100 DRIVER_TORQUE frames from one socket arrive through the kernel at the plant's socket,
/// in order, all accepted.
fn roundtrip(c: &Ctx) -> Result<String, String> {
    let mut b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut sim = c.sim(&b)?;
    let mut enc = DriverEncoder::new(&c.db).map_err(e)?;
    let t0 = monotonic_ns();
    for k in 0..100 {
        sim.send(&enc.driver_torque(f64::from(k) * 0.1))
            .map_err(e)?;
    }
    let got = drain(&mut plant, Duration::from_millis(200))?;
    let t1 = monotonic_ns();
    if got.len() != 100 {
        return Err(format!("received {} of 100 frames", got.len()));
    }
    let mut last_ts = 0;
    for rx in &got {
        if rx.timestamp_ns < last_ts
            || rx.timestamp_ns + 5 * MS < t0
            || rx.timestamp_ns > t1 + 5 * MS
        {
            return Err(format!(
                "timestamp {} outside [{t0}, {t1}] or decreasing",
                rx.timestamp_ns
            ));
        }
        last_ts = rx.timestamp_ns;
        b.on_frame(&rx.frame, rx.timestamp_ns);
    }
    let s = *b.stats();
    let torque = b.poll(last_ts).driver_torque_nm;
    if s.rx_accepted != 100
        || s.dropped != 0
        || s.counter_errors != 0
        || (torque - 9.9).abs() > 1e-9
    {
        return Err(format!("bridge: {s:?}, torque {torque}"));
    }
    Ok(format!(
        "100/100 frames accepted in {:.1} ms",
        (t1 - t0) as f64 / 1e6
    ))
}

/// Receive timestamps are the kernel's (taken at arrival), not the time of the read.
fn timestamps(c: &Ctx) -> Result<String, String> {
    let b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut sim = c.sim(&b)?;
    let mut enc = DriverEncoder::new(&c.db).map_err(e)?;
    // The stamp must fall between the send's start and (a little after) its return: vcan loops
    // the frame back inside the send. Bracketing it, rather than bounding its lag from the
    // start, keeps the check true when a TCG guest stalls this thread inside the send.
    let sent = monotonic_ns();
    sim.send(&enc.driver_torque(1.0)).map_err(e)?;
    let returned = monotonic_ns();
    std::thread::sleep(Duration::from_millis(30));
    let read_at = monotonic_ns();
    let rx = plant
        .recv_timeout(Duration::from_secs(1))
        .map_err(e)?
        .ok_or("no frame")?;
    let age = read_at.saturating_sub(rx.timestamp_ns);
    let lag = rx.timestamp_ns.saturating_sub(sent);
    // 5 ms of slack below: the stamp is converted from CLOCK_REALTIME at read time, between
    // two clock reads a guest can stall.
    if age < 25 * MS || rx.timestamp_ns + 5 * MS < sent || rx.timestamp_ns > returned + 5 * MS {
        return Err(format!(
            "timestamp {} ns after send, read {} ns after the timestamp: not a kernel arrival stamp",
            lag, age
        ));
    }
    Ok(format!(
        "stamped {:.3} ms after send, read {:.1} ms later",
        lag as f64 / 1e6,
        age as f64 / 1e6
    ))
}

/// The kernel filter passes exactly the configured inbound ids.
fn filter(c: &Ctx) -> Result<String, String> {
    let b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut monitor = SocketCanTransport::open(&c.iface, RxFilter::All).map_err(e)?;
    let mut tx = SocketCanTransport::open(&c.iface, RxFilter::None).map_err(e)?;
    let mut enc = DriverEncoder::new(&c.db).map_err(e)?;
    let noise = [
        Frame::new(0x333, &[1, 2, 3]).unwrap(),
        Frame::new(0x200, &[0; 6]).unwrap(),
        Frame::with_format(0x100, true, &[0; 4]).unwrap(),
        Frame::new(0x101, &[0; 4]).unwrap(),
    ];
    for f in &noise {
        tx.send(f).map_err(e)?;
    }
    let good = [
        enc.driver_torque(1.0),
        enc.adas_request(0.5, true).unwrap(),
        enc.vehicle_speed(Some(10.0)).unwrap(),
    ];
    for f in &good {
        tx.send(f).map_err(e)?;
    }
    let seen = drain(&mut monitor, Duration::from_millis(100))?;
    let got = drain(&mut plant, Duration::from_millis(100))?;
    if seen.len() != noise.len() + good.len() {
        return Err(format!(
            "monitor saw {} frames, expected {}",
            seen.len(),
            noise.len() + good.len()
        ));
    }
    let got_frames: Vec<Frame> = got.iter().map(|r| r.frame).collect();
    if got_frames != good {
        return Err(format!("plant socket received {got_frames:?}"));
    }
    Ok(format!(
        "{} of {} frames on the bus passed the filter",
        got.len(),
        seen.len()
    ))
}

fn run(cmd: &str, args: &[&str]) -> Result<(), String> {
    let st = Command::new(cmd)
        .args(args)
        .status()
        .map_err(|x| format!("{cmd}: {x}"))?;
    if st.success() {
        Ok(())
    } else {
        Err(format!("{cmd} {args:?}: {st}"))
    }
}

/// can-utils' cansend frames reach the bridge; one with a broken CRC is counted.
fn cansend(c: &Ctx) -> Result<String, String> {
    let mut b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut enc = DriverEncoder::new(&c.db).map_err(e)?;
    let f = enc.driver_torque(-4.321);
    run("cansend", &[&c.iface, &hex(&f)])?;
    let rx = plant
        .recv_timeout(Duration::from_secs(2))
        .map_err(e)?
        .ok_or("no frame from cansend")?;
    if rx.frame != f {
        return Err(format!("received {:?}, sent {f:?}", rx.frame));
    }
    match b.on_frame(&rx.frame, rx.timestamp_ns) {
        Some(InboundUpdate::DriverTorque { torque_nm }) if (torque_nm + 4.321).abs() < 1e-9 => {}
        u => return Err(format!("bridge update {u:?}")),
    }
    let mut bad = enc.driver_torque(1.0);
    enc.corrupt_crc(&mut bad);
    run("cansend", &[&c.iface, &hex(&bad)])?;
    let rx = plant
        .recv_timeout(Duration::from_secs(2))
        .map_err(e)?
        .ok_or("no bad frame from cansend")?;
    if b.on_frame_verdict(&rx.frame, rx.timestamp_ns) != Err(Reject::Crc)
        || b.stats().crc_errors != 1
    {
        return Err(format!("bad CRC not counted: {:?}", b.stats()));
    }
    Ok(format!("cansend {} accepted; bad CRC counted", hex(&f)))
}

/// candump sees the plant's output frames, and they decode with valid CRCs.
fn candump(c: &Ctx) -> Result<String, String> {
    let mut b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut sim = c.sim(&b)?;
    let dec = PlantDecoder::new(&c.db).map_err(e)?;
    let mut child = Command::new("candump")
        .args(["-L", "-n", "4", &c.iface])
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|x| format!("candump: {x}"))?;
    std::thread::sleep(Duration::from_millis(500));
    let o = PlantOutputs {
        swa_rad: 0.25,
        swa_rate_rad_s: 0.5,
        rack_position_m: 0.01,
        rack_force_n: 1234.0,
        rack_velocity_mps: 0.05,
        macro_step: 3,
        mode: 1,
        plant_faults: 0,
        overruns: 3,
    };
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let n = b.encode_outputs(&o, monotonic_ns(), &mut out);
    for f in &out[..n] {
        plant.send(f).map_err(e)?;
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if child.try_wait().map_err(e)?.is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return Err("candump did not see 4 frames within 5 s".into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut text = String::new();
    child
        .stdout
        .take()
        .ok_or("no stdout")?
        .read_to_string(&mut text)
        .map_err(e)?;
    let mut ids = Vec::new();
    for line in text.lines() {
        let r = parse_line(line)
            .map_err(|x| format!("{x}: {line:?}"))?
            .ok_or("blank line")?;
        let d = dec
            .decode(&r.frame)
            .ok_or_else(|| format!("not a plant frame: {line}"))?;
        if !d.crc_ok {
            return Err(format!("bad CRC in {line}"));
        }
        if let PlantMessage::SteeringState { swa_rad, .. } = d.msg {
            if (swa_rad - 0.25).abs() > 0.05f64.to_radians() {
                return Err(format!("SWA {swa_rad} in {line}"));
            }
        }
        // RACK_STATE's 8 bytes (RS_Velocity, RS_MacroStep) through the kernel and candump.
        if let PlantMessage::RackState {
            velocity_mps,
            macro_step,
            ..
        } = d.msg
        {
            if r.frame.dlc != 8 || (velocity_mps - 0.05).abs() > 1e-4 || macro_step != Some(3) {
                return Err(format!("RACK_STATE {:?} in {line}", d.msg));
            }
        }
        ids.push(r.frame.id);
    }
    if ids != [0x200, 0x210, 0x220, 0x221] {
        return Err(format!("candump ids {ids:x?}:\n{text}"));
    }
    let got = drain(&mut sim, Duration::from_millis(100))?;
    if got.len() != 4 {
        return Err(format!(
            "simulator socket received {} of 4 outputs",
            got.len()
        ));
    }
    Ok(format!("candump -L: {}", text.lines().next().unwrap_or("")))
}

/// Cutting the torque stream raises link-lost after the timeout (real time in the guest);
/// it clears when frames return.
fn link_lost(c: &Ctx) -> Result<String, String> {
    const TIMEOUT_NS: u64 = 50 * MS;
    let mut b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut sim = c.sim(&b)?;
    let mut enc = DriverEncoder::new(&c.db).map_err(e)?;
    // Reads what arrived, polls the bridge; returns its inputs, the poll's time and the age of
    // the last accepted frame at that time. The checks judge the bridge against the ages it
    // saw, not against this thread's sleeps: a TCG guest can stall this thread for longer than
    // the timeout, and link-lost is then right.
    let pump = |b: &mut Bridge,
                plant: &mut SocketCanTransport|
     -> Result<(PlantInputs, u64, Option<u64>), String> {
        while let Some(rx) = plant.try_recv().map_err(e)? {
            b.on_frame(&rx.frame, rx.timestamp_ns);
        }
        let now = monotonic_ns();
        let age = b.last_driver_rx_ns().map(|t| now.saturating_sub(t));
        Ok((b.poll(now), now, age))
    };
    let mut stalled = 0;
    for _ in 0..50 {
        sim.send(&enc.driver_torque(5.0)).map_err(e)?;
        std::thread::sleep(Duration::from_millis(1));
        let (i, _, age) = pump(&mut b, &mut plant)?;
        match (i.link_lost, age) {
            (false, _) => {}
            (true, Some(a)) if a > TIMEOUT_NS => stalled += 1,
            (true, _) => {
                return Err(format!(
                    "link-lost while frames flow (last frame {age:?} ns old, timeout 50 ms)"
                ))
            }
        }
    }
    if stalled > 25 {
        return Err(format!(
            "the guest stalled past the timeout in {stalled} of 50 iterations: nothing judged"
        ));
    }
    // Cut: the first poll that reports link-lost must be past the timeout, the one before it
    // within it (else the bridge raised late); how long after the timeout that first poll came
    // is this thread's polling, reported.
    let mut previous_age = None;
    let detected_age = loop {
        let (i, _, age) = pump(&mut b, &mut plant)?;
        let age = age.ok_or("no frame accepted")?;
        if i.link_lost {
            if age <= TIMEOUT_NS {
                return Err(format!(
                    "link-lost {:.1} ms after the last frame, before the 50 ms timeout",
                    age as f64 / 1e6
                ));
            }
            break age;
        }
        if age > TIMEOUT_NS {
            return Err(format!(
                "no link-lost {:.1} ms after the last frame (timeout 50 ms)",
                age as f64 / 1e6
            ));
        }
        previous_age = Some(age);
        std::thread::sleep(Duration::from_micros(500));
    };
    let after = detected_age as f64 / 1e6;
    let before = previous_age.map_or(f64::NAN, |a| a as f64 / 1e6);
    std::thread::sleep(Duration::from_millis(200));
    if pump(&mut b, &mut plant)?.0.driver_torque_nm != 0.0 {
        return Err("torque did not fade to zero".into());
    }
    // Frames return: link-lost clears on the first one (unless the guest stalled past the
    // timeout again before the poll; then the next frame is tried).
    let mut cleared = None;
    for attempt in 0..5 {
        sim.send(&enc.driver_torque(2.0)).map_err(e)?;
        std::thread::sleep(Duration::from_millis(5));
        let (i, _, age) = pump(&mut b, &mut plant)?;
        if !i.link_lost && i.driver_torque_nm == 2.0 {
            cleared = Some(attempt);
            break;
        }
        if !matches!(age, Some(a) if a > TIMEOUT_NS) {
            return Err(format!(
                "link-lost did not clear on a frame {age:?} ns old: {i:?}"
            ));
        }
    }
    let attempt = cleared.ok_or("the guest stalled past the timeout on 5 returning frames")?;
    Ok(format!(
        "raised at the first poll {after:.1} ms after the last frame (the poll before: {before:.1} ms), \
         cleared on returning frame {}; {stalled} of 50 flowing iterations stalled past the timeout",
        attempt + 1
    ))
}

// ------------------------------------------------------------------ plant log analysis

/// One frame of a candump log, decoded.
struct Logged {
    t: u64,
    frame: Frame,
}

fn torque_of(db: &Database, f: &Frame) -> Option<f64> {
    let m = db.message("DRIVER_TORQUE")?;
    if f.id != m.id || f.extended != m.extended || f.dlc != m.dlc {
        return None;
    }
    Some(m.signal("DT_Torque")?.decode(&f.data).value)
}

fn crc_ok(db: &Database, f: &Frame) -> bool {
    db.messages
        .iter()
        .find(|m| m.id == f.id && m.extended == f.extended)
        .and_then(|m| io_can::e2e::E2e::of(m).ok().flatten())
        .is_none_or(|e| matches!(e.check(f), io_can::e2e::E2eCheck::Ok(_)))
}

/// Checks a candump log (`candump -L`) of `steerplant run --can` driven by
/// `steerplant drive --scenario step --cut-at ...`, plus one DRIVER_TORQUE with a bad CRC sent
/// with cansend at the end: the plant's behaviour seen purely from the bus.
fn plant_log(path: &str, db: &Database) -> Vec<(&'static str, Result<String, String>)> {
    let recs = match io_can::candump::read_file(path) {
        Ok(r) => r,
        Err(err) => return vec![("plant_log", Err(format!("reading {path}: {err}")))],
    };
    let dec = PlantDecoder::new(db).expect("decoder");
    let log: Vec<Logged> = recs
        .iter()
        .map(|r| Logged {
            t: r.timestamp_ns,
            frame: r.frame,
        })
        .collect();
    let mut out = Vec::new();
    let torque: Vec<(u64, f64, bool)> = log
        .iter()
        .filter_map(|l| torque_of(db, &l.frame).map(|tq| (l.t, tq, crc_ok(db, &l.frame))))
        .collect();
    let plant: Vec<(u64, PlantMessage, bool)> = log
        .iter()
        .filter_map(|l| dec.decode(&l.frame).map(|d| (l.t, d.msg, d.crc_ok)))
        .collect();
    let bad_plant = plant.iter().filter(|p| !p.2).count();
    let n_swa = plant
        .iter()
        .filter(|p| matches!(p.1, PlantMessage::SteeringState { .. }))
        .count();
    out.push((
        "plant_frames",
        if n_swa > 100 && bad_plant == 0 {
            Ok(format!(
                "{} frames logged: {} DRIVER_TORQUE, {} plant frames ({n_swa} STEERING_STATE), all plant CRCs good",
                log.len(),
                torque.len(),
                plant.len()
            ))
        } else {
            Err(format!(
                "{} plant frames, {n_swa} STEERING_STATE, {bad_plant} with a bad CRC",
                plant.len()
            ))
        },
    ));
    let swa_at = |from: u64, to: u64| -> Vec<f64> {
        plant
            .iter()
            .filter(|p| p.0 >= from && p.0 < to)
            .filter_map(|p| match p.1 {
                PlantMessage::SteeringState { swa_rad, .. } => Some(swa_rad.to_degrees()),
                _ => None,
            })
            .collect()
    };
    // The longest gap in the valid torque stream: the drive's --cut-at (a slow guest may
    // leave shorter gaps too; the end of the drive is not a gap).
    let good: Vec<&(u64, f64, bool)> = torque.iter().filter(|t| t.2).collect();
    let cut: Option<(u64, u64)> = good
        .windows(2)
        .map(|w| (w[0].0, w[1].0))
        .filter(|g| g.1 - g.0 > 100 * MS)
        .max_by_key(|g| g.1 - g.0);
    // Torque step: positive torque must move SWA positive (left).
    let step = good.iter().find(|t| t.1 > 1.0).map(|t| t.0);
    out.push((
        "plant_steer",
        match step {
            None => Err("no DRIVER_TORQUE above 1 Nm in the log".into()),
            Some(t_step) => {
                let end = cut.map_or(t_step + 2000 * MS, |g| g.0);
                let before = swa_at(t_step.saturating_sub(300 * MS), t_step);
                let after = swa_at(t_step, end);
                let b = before.iter().sum::<f64>() / before.len().max(1) as f64;
                let max = after.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let min = after.iter().cloned().fold(f64::INFINITY, f64::min);
                let last = after.last().copied().unwrap_or(f64::NAN);
                let detail = format!(
                    "torque step at {:.3} s: SWA {b:+.2} deg before, {last:+.2} deg after {:.0} ms (range {min:+.2}..{max:+.2}, {} samples)",
                    t_step as f64 / 1e9 % 1000.0,
                    (end - t_step) as f64 / 1e6,
                    after.len()
                );
                if after.len() > 50 && last - b > 1.0 && max > 0.5 && min > b - 0.5 {
                    Ok(detail)
                } else {
                    Err(detail)
                }
            }
        },
    ));
    // Link-lost: the first gap (the drive's --cut-at) must raise PS_CanFaults bit 0 in
    // PLANT_STATUS after the 50 ms timeout, not before (no flag before 45 ms), and no status
    // sent later than 80 ms (timeout + a 10 ms status period + 20 ms for a TCG guest that
    // delays a frame between the bridge's poll and the send) may lack it; once the frames
    // return, no status sent later than 50 ms may still carry it. Judged on the frames the
    // plant sent, so a guest that holds the plant for a while (no status at all) is no
    // failure; the delays are reported.
    let status: Vec<(u64, u16)> = plant
        .iter()
        .filter_map(|p| match p.1 {
            PlantMessage::PlantStatus { can_faults, .. } => Some((p.0, can_faults)),
            _ => None,
        })
        .collect();
    out.push((
        "plant_link_lost",
        match cut {
            None => Err("no gap over 100 ms in the torque stream (was --cut-at given?)".into()),
            Some((last, resumed)) => {
                let raised = status
                    .iter()
                    .find(|s| s.0 > last && s.1 & fault::LINK_LOST != 0)
                    .map(|s| s.0);
                let early = status
                    .iter()
                    .any(|s| s.0 > last && s.0 < last + 45 * MS && s.1 & fault::LINK_LOST != 0);
                let cleared = status
                    .iter()
                    .find(|s| s.0 > resumed && s.1 & fault::LINK_LOST == 0)
                    .map(|s| s.0);
                match (raised, cleared) {
                    (Some(r), Some(c)) => {
                        let d = (r - last) as f64 / 1e6;
                        let rc = (c - resumed) as f64 / 1e6;
                        let detail = format!(
                            "gap of {:.0} ms: PLANT_STATUS link-lost {d:.1} ms after the last frame (timeout 50 ms), cleared {rc:.1} ms after the frames returned",
                            (resumed - last) as f64 / 1e6
                        );
                        let late_clean = status
                            .iter()
                            .any(|s| s.0 > last + 80 * MS && s.0 < r);
                        let late_flagged = status
                            .iter()
                            .any(|s| s.0 > resumed + 50 * MS && s.0 < c);
                        if !early && !late_clean && !late_flagged {
                            Ok(detail)
                        } else {
                            Err(detail)
                        }
                    }
                    (r, c) => Err(format!("link-lost raised {r:?}, cleared {c:?}")),
                }
            }
        },
    ));
    // The bad-CRC frame sent with cansend: counted once in PLANT_DIAG (the log's last PLANT_DIAG
    // is one up on the last before it), and flagged in PLANT_STATUS no later than the first
    // status sent with or after the first PLANT_DIAG that counted it (the bridge reports an
    // event in the next status after it saw it). Judged by the order of the plant's frames, not
    // by a wall-clock window, which a TCG guest holding the plant would stretch.
    let bad = torque.iter().find(|t| !t.2).map(|t| t.0);
    out.push((
        "plant_bad_crc",
        match bad {
            None => Err("no DRIVER_TORQUE with a bad CRC in the log (cansend?)".into()),
            Some(tb) => {
                let diags: Vec<(u64, u8)> = plant
                    .iter()
                    .filter_map(|p| match p.1 {
                        PlantMessage::PlantDiag { crc_errors, .. } => Some((p.0, crc_errors)),
                        _ => None,
                    })
                    .collect();
                let before = diags.iter().rev().find(|d| d.0 < tb).map(|d| d.1);
                let last = diags.last().filter(|d| d.0 > tb).map(|d| d.1);
                let counted_at = diags
                    .iter()
                    .find(|d| d.0 > tb && Some(d.1) != before)
                    .map(|d| d.0);
                let limit = counted_at.and_then(|c| status.iter().find(|s| s.0 >= c).map(|s| s.0));
                let flagged_at = status
                    .iter()
                    .find(|s| s.0 > tb && s.1 & fault::CRC_ERROR != 0)
                    .map(|s| s.0);
                let in_time = matches!((flagged_at, limit), (Some(f), Some(l)) if f <= l);
                let ms = |t: Option<u64>| {
                    t.map_or("never".to_string(), |t| {
                        format!("{:.1} ms", (t as f64 - tb as f64) / 1e6)
                    })
                };
                let detail = format!(
                    "PD_CrcErrors {before:?} -> {last:?} (counted {} after the frame), PS_CanFaults CRC_ERROR flagged {} after it (limit {})",
                    ms(counted_at),
                    ms(flagged_at),
                    ms(limit)
                );
                match (before, last) {
                    (Some(b), Some(a)) if a.wrapping_sub(b) == 1 && in_time => Ok(detail),
                    _ => Err(detail),
                }
            }
        },
    ));
    out
}

/// Checks a candump log of `steerplant drive --ecu PROFILE --scenario lane_keep` against a
/// plant with that `can.profile`, from the bus alone: the ECU's request frames valid at the
/// car's rate; every EPS frame valid (length, checksum, counter) and each message at its rate;
/// the EPS reporting the requested torque and its angle following it. The latency from the
/// first request of at least 0.1 Nm to the first EPS frame reporting torque, and to the
/// angle moved 0.5 deg, are reported. Judged up to the ECU's last request.
fn profile_log(path: &str, name: &str) -> Vec<(&'static str, Result<String, String>)> {
    use io_can::profile::{by_name, EpsReader, EpsState, RequestEncoder};
    let Some(p) = by_name(name) else {
        return vec![("profile_log", Err(format!("no car profile {name:?}")))];
    };
    let recs = match io_can::candump::read_file(path) {
        Ok(r) => r,
        Err(err) => return vec![("profile_log", Err(format!("reading {path}: {err}")))],
    };
    let req = RequestEncoder::new(p).expect("request layout");
    let mut eps = EpsReader::new(p).expect("EPS layout");
    let (mut requests, mut bad_requests, mut req_max) = (0u64, 0u64, 0.0f64);
    let mut first = [None::<u64>; 8];
    let mut last = [0u64; 8];
    let mut step: Option<(u64, f64)> = None;
    let (mut to_torque, mut to_angle) = (None, None);
    let mut active_frames = 0u64;
    // The ECU's session: up to its last request (the inactive one it ends with; after it the
    // EPS's frames go on, ready).
    let end = recs
        .iter()
        .filter(|r| !r.frame.extended && r.frame.id == p.request.id)
        .map(|r| r.timestamp_ns)
        .max()
        .unwrap_or(0);
    for r in recs.iter().filter(|r| r.timestamp_ns <= end) {
        let f = &r.frame;
        if !f.extended && f.id == p.request.id {
            match req.read(f) {
                Some((nm, active)) => {
                    requests += 1;
                    req_max = req_max.max(nm.abs());
                    if step.is_none() && active && nm.abs() >= 0.1 {
                        step = Some((r.timestamp_ns, eps.report().angle_deg));
                    }
                }
                None => bad_requests += 1,
            }
            continue;
        }
        if !eps.on_frame(f) {
            continue;
        }
        if let Some(i) = p.outputs.iter().position(|m| m.id == f.id) {
            first[i].get_or_insert(r.timestamp_ns);
            last[i] = r.timestamp_ns;
        }
        let e = eps.report();
        active_frames += u64::from(e.state == Some(EpsState::Active));
        if let Some((t0, a0)) = step {
            let dt = (r.timestamp_ns - t0) as f64 / 1e6;
            if to_torque.is_none() && e.eps_torque_nm >= 0.02 {
                to_torque = Some(dt);
            }
            if to_angle.is_none() && e.angle_deg - a0 >= 0.5 {
                to_angle = Some(dt);
            }
        }
    }
    let e = *eps.report();
    let mut out = Vec::new();
    let span_s = |i: usize| first[i].map_or(0.0, |f0| (last[i] - f0) as f64 / 1e9);
    let req_span = recs
        .iter()
        .filter(|r| r.frame.id == p.request.id)
        .map(|r| r.timestamp_ns)
        .fold((u64::MAX, 0), |(a, b), t| (a.min(t), b.max(t)));
    let req_rate = requests as f64 / ((req_span.1.saturating_sub(req_span.0)) as f64 / 1e9);
    out.push((
        "profile_request",
        if requests > 100 && bad_requests == 0 && (req_rate - 100.0).abs() < 20.0 {
            Ok(format!(
                "{requests} {} frames at {req_rate:.1} Hz, up to {req_max:.2} Nm",
                p.request.name
            ))
        } else {
            Err(format!(
                "{requests} {} frames ({bad_requests} invalid) at {req_rate:.1} Hz",
                p.request.name
            ))
        },
    ));
    let mut rates = String::new();
    let mut rates_ok = true;
    for (i, m) in p.outputs.iter().enumerate() {
        let hz = (e.per_message[i].saturating_sub(1)) as f64 / span_s(i).max(1e-9);
        let want = 1000.0 / m.period_ms;
        rates_ok &= (hz - want).abs() < 0.2 * want && e.per_message[i] > 20;
        rates.push_str(&format!("{} {hz:.1} Hz (want {want:.1}); ", m.name));
    }
    let valid = e.dlc_errors + e.checksum_errors + e.counter_errors == 0;
    out.push((
        "profile_eps_frames",
        if valid && rates_ok {
            Ok(format!("{} EPS frames, all valid: {rates}", e.frames))
        } else {
            Err(format!(
                "{} EPS frames: dlc {} checksum {} counter {} errors; {rates}",
                e.frames, e.dlc_errors, e.checksum_errors, e.counter_errors
            ))
        },
    ));
    let ms = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.1} ms"));
    let detail = format!(
        "EPS torque up to {:+.2} Nm for a request up to {req_max:.2} Nm, {active_frames} frames \
         active, states seen {:#06b}; angle {:+.2}..{:+.2} deg; request -> EPS frame {}, -> angle \
         moved 0.5 deg {}",
        e.eps_torque_max_nm,
        e.states_seen,
        e.angle_min_deg,
        e.angle_max_deg,
        ms(to_torque),
        ms(to_angle)
    );
    let follows = req_max > 2.9
        && e.eps_torque_max_nm > 0.95 * req_max
        && e.states_seen & 0b1100 == 0
        && active_frames > 0
        && to_torque.is_some()
        && to_angle.is_some();
    out.push((
        "profile_steer",
        if follows { Ok(detail) } else { Err(detail) },
    ));
    out
}

fn report(checks: impl IntoIterator<Item = (&'static str, Result<String, String>)>) -> ! {
    let (mut pass, mut fail) = (0, 0);
    for (name, r) in checks {
        match r {
            Ok(d) => {
                pass += 1;
                println!("VCAN-CHECK {name} PASS {d}");
            }
            Err(d) => {
                fail += 1;
                println!("VCAN-CHECK {name} FAIL {}", d.replace('\n', " | "));
            }
        }
    }
    println!("VCAN-CHECK-DONE pass={pass} fail={fail}");
    std::process::exit(if fail == 0 { 0 } else { 1 });
}

fn main() {
    let db = Database::parse(DEFAULT_DBC).expect("default DBC");
    if std::env::args().nth(1).as_deref() == Some("profile-log") {
        let arg = |i: usize, d: &str| std::env::args().nth(i).unwrap_or_else(|| d.into());
        report(profile_log(&arg(2, "/tmp/ecu.log"), &arg(3, "toyota_tss2")));
    }
    if std::env::args().nth(1).as_deref() == Some("plant-log") {
        let path = std::env::args()
            .nth(2)
            .unwrap_or_else(|| "/tmp/can.log".into());
        report(plant_log(&path, &db));
    }
    let iface = std::env::args().nth(1).unwrap_or_else(|| "vcan0".into());
    let ctx = Ctx { iface, db };
    let checks: [(&str, Check); 6] = [
        ("roundtrip", roundtrip),
        ("timestamps", timestamps),
        ("filter", filter),
        ("cansend", cansend),
        ("candump", candump),
        ("link_lost", link_lost),
    ];
    // Lazily: each check runs, then prints, in turn.
    report(checks.iter().map(|(name, f)| (*name, f(&ctx))));
}
