//! How fast the default plant comes back after the soak's faults, offline: for a 100 ms and a
//! 1 s torque cut and a 500 ms chassis outage at 8 phases of the sine, the SWA RMS against the
//! fault-free run over one period (2 s) starting 2.5 to 10 s after the fault's end. The soak's
//! settle time (tools/src/soak/schedule.rs) is chosen from this table.
//!
//! cargo run --release -p rt-core --example fault_recovery

use rt_core::config::PlantConfig;
use rt_core::cosim::faults::*;
use rt_core::scenario::Scenario;
fn main() {
    let cfg = PlantConfig::embedded_default();
    let sc = Scenario::resolve("sine").unwrap();
    let clean: Vec<f64> = run_with_faults(&cfg, &sc, 40.0, &OfflineFaults::default())
        .iter()
        .map(|o| o.swa)
        .collect();
    for kind in ["cut100ms", "cut1s", "chassis"] {
        for p in 0..8 {
            let start = 14.0 + 0.25 * p as f64;
            let (f, end) = match kind {
                "cut100ms" => (
                    OfflineFaults {
                        torque_cut: Some(TorqueCut {
                            start,
                            duration: 0.1,
                            link_timeout: 0.05,
                            fade: 0.1,
                        }),
                        ..Default::default()
                    },
                    start + 0.1,
                ),
                "cut1s" => (
                    OfflineFaults {
                        torque_cut: Some(TorqueCut {
                            start,
                            duration: 1.0,
                            link_timeout: 0.05,
                            fade: 0.1,
                        }),
                        ..Default::default()
                    },
                    start + 1.0,
                ),
                _ => (
                    OfflineFaults {
                        chassis_outage: Some(ChassisOutage {
                            start,
                            duration: 0.5,
                            stand_in: true,
                            stale_steps: cfg.runtime.chassis_stale_steps,
                        }),
                        ..Default::default()
                    },
                    start + 0.5,
                ),
            };
            let r: Vec<f64> = run_with_faults(&cfg, &sc, 40.0, &f)
                .iter()
                .map(|o| o.swa)
                .collect();
            let mut line = format!("{kind:9} @{start:5.2}");
            for h in [2.5, 4.0, 5.0, 6.0, 7.0, 10.0] {
                let i0 = ((end + h) * 1000.0) as usize;
                let n = 2000;
                let rms = ((i0..i0 + n).map(|i| (r[i] - clean[i]).powi(2)).sum::<f64>() / n as f64)
                    .sqrt();
                line += &format!("  +{h}s {:5.2}", rms.to_degrees());
            }
            println!("{line}");
        }
    }
}
