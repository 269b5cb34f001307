//! The CAN link of `steerplant run --can IFACE` against a fake plant: a 1 kHz thread that
//! turns the bus's DriverCommand into a first-order steering-wheel response (10 deg/Nm,
//! 100 ms) and publishes it as the EPAS state, with no model and no real-time setup.
//!
//! For testing the CAN path (SocketCAN, vcan guest, candump) without the RT plant:
//! `can_fake_plant --can vcan0 --duration 10 [--record FILE]`. Prints the link's report.

use rt_core::bus::{Bus, DriverCommand, EpasStatePayload, PlantStatusPayload};
use rt_core::config::PlantConfig;
use rt_core::runtime::timer::PeriodicTimer;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use steerplant::can_link::{self, CanOptions};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let mut opts = CanOptions::default();
    let mut duration = 10.0;
    while let Some(a) = args.next() {
        let mut val = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{a} needs a value"))
        };
        match a.as_str() {
            "--can" => opts.iface = Some(val()?),
            "--duration" => duration = val()?.parse()?,
            "--record" => opts.record = Some(val()?.into()),
            "--replay" => opts.replay = Some(val()?.into()),
            _ => anyhow::bail!("usage: can_fake_plant --can IFACE [--duration S] [--record FILE]"),
        }
    }
    let stop = rt_core::runtime::signal::install_stop_handler()?;
    let mut config = PlantConfig::embedded_default();
    config.runtime.lock_memory = false;
    let prefix = format!("fakeplant-{}", std::process::id());
    let stop_all = Arc::new(AtomicBool::new(false));
    let s2 = stop_all.clone();
    let p2 = prefix.clone();
    let sync = can_link::tick_sync_for(&config)?;
    let sync2 = sync.clone();
    let plant = std::thread::spawn(move || -> anyhow::Result<()> {
        let bus = Bus::with_node_name(&p2, "fake-epas")?;
        let mut cmd = bus.reader::<DriverCommand>()?;
        let mut epas = bus.writer::<EpasStatePayload>()?;
        let mut status = bus.writer::<PlantStatusPayload>()?;
        let mut timer = PeriodicTimer::monotonic(1_000_000);
        let (mut swa, dt, tau, gain) = (0.0f64, 1e-3, 0.1, 10f64.to_radians());
        while !s2.load(Ordering::Acquire) {
            let tick = timer.wait();
            let c = cmd.read();
            let rate = (gain * c.steering_torque - swa) / tau;
            swa += rate * dt * (1 + tick.skipped) as f64;
            epas.publish(EpasStatePayload {
                step: tick.step,
                swa,
                swa_rate: rate,
                rack_position: swa / 16.0 * 0.008,
                rack_force: 1000.0 * c.steering_torque,
                source_rx_time_ns: c.rx_time_ns,
                tick_scheduled_ns: tick.scheduled_ns,
                ..Default::default()
            });
            status.publish(PlantStatusPayload {
                step: tick.step,
                mode: if c.link_lost != 0 { 2 } else { 1 },
                epas_ticks: tick.step,
                ..Default::default()
            });
            sync2.notify_published();
            timer.shift(sync2.next_slew());
        }
        Ok(())
    });
    let link = can_link::start(&config, &prefix, &opts, Some(sync), stop_all.clone())?;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs_f64(duration) && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
    }
    stop_all.store(true, Ordering::Release);
    let report = link.join()?;
    plant
        .join()
        .map_err(|_| anyhow::anyhow!("fake plant panicked"))??;
    print!("{}", report.link.table());
    Ok(())
}
