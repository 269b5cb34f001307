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
    let sent = monotonic_ns();
    sim.send(&enc.driver_torque(1.0)).map_err(e)?;
    std::thread::sleep(Duration::from_millis(30));
    let read_at = monotonic_ns();
    let rx = plant
        .recv_timeout(Duration::from_secs(1))
        .map_err(e)?
        .ok_or("no frame")?;
    let age = read_at.saturating_sub(rx.timestamp_ns);
    let lag = rx.timestamp_ns.saturating_sub(sent);
    if age < 25 * MS || lag > 5 * MS {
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
    let mut b = c.bridge();
    let mut plant = c.plant(&b)?;
    let mut sim = c.sim(&b)?;
    let mut enc = DriverEncoder::new(&c.db).map_err(e)?;
    let pump = |b: &mut Bridge, plant: &mut SocketCanTransport| -> Result<PlantInputs, String> {
        while let Some(rx) = plant.try_recv().map_err(e)? {
            b.on_frame(&rx.frame, rx.timestamp_ns);
        }
        Ok(b.poll(monotonic_ns()))
    };
    for _ in 0..50 {
        sim.send(&enc.driver_torque(5.0)).map_err(e)?;
        std::thread::sleep(Duration::from_millis(1));
        if pump(&mut b, &mut plant)?.link_lost {
            return Err("link-lost while frames flow".into());
        }
    }
    let last = b.last_driver_rx_ns().ok_or("no frame accepted")?;
    let detected = loop {
        let i = pump(&mut b, &mut plant)?;
        let now = monotonic_ns();
        if i.link_lost {
            break now;
        }
        if now - last > 1000 * MS {
            return Err("no link-lost within 1 s".into());
        }
        std::thread::sleep(Duration::from_micros(500));
    };
    let after = (detected - last) as f64 / 1e6;
    // TCG guests are slow and jittery: allow 50 ms of detection lag beyond the timeout.
    if !(50.0..=100.0).contains(&after) {
        return Err(format!(
            "link-lost {after:.1} ms after the last frame (timeout 50 ms)"
        ));
    }
    std::thread::sleep(Duration::from_millis(200));
    if pump(&mut b, &mut plant)?.driver_torque_nm != 0.0 {
        return Err("torque did not fade to zero".into());
    }
    sim.send(&enc.driver_torque(2.0)).map_err(e)?;
    std::thread::sleep(Duration::from_millis(5));
    let i = pump(&mut b, &mut plant)?;
    if i.link_lost || i.driver_torque_nm != 2.0 {
        return Err(format!("link-lost did not clear: {i:?}"));
    }
    Ok(format!(
        "raised {after:.1} ms after the last frame, cleared on the next frame"
    ))
}

fn main() {
    let iface = std::env::args().nth(1).unwrap_or_else(|| "vcan0".into());
    let db = Database::parse(DEFAULT_DBC).expect("default DBC");
    let ctx = Ctx { iface, db };
    let checks: [(&str, Check); 6] = [
        ("roundtrip", roundtrip),
        ("timestamps", timestamps),
        ("filter", filter),
        ("cansend", cansend),
        ("candump", candump),
        ("link_lost", link_lost),
    ];
    let (mut pass, mut fail) = (0, 0);
    for (name, f) in checks {
        match f(&ctx) {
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
