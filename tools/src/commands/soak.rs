//! `steerplant soak`: HIL-style soak with fault injection (see [`crate::soak`]).

use crate::duration;
use crate::soak::invariants::Tolerance;
use crate::soak::run::{self, SoakOptions};
use crate::soak::schedule::{FaultKind, FaultSchedule, Timing};
use anyhow::{anyhow, bail, Result};
use io_can::profile::CarProfile;
use rt_core::config::PlantConfig;
use rt_core::runtime::ChassisProvider;
use std::path::PathBuf;
use std::time::Duration;

/// Default length: one round of the default schedule (84.8 s with the default timing, see
/// `default_duration_holds_the_default_schedule`) and some slack. With a car profile the
/// round is longer (the ECU's stream faults): the default is then one round rounded up to
/// whole 10 s ([`default_duration`]).
pub const DEFAULT_DURATION: Duration = Duration::from_secs(90);
/// The driver's sine amplitude, Nm; with a car profile the smaller one (see `--amplitude`).
pub const DEFAULT_AMPLITUDE_NM: f64 = 3.0;
pub const DEFAULT_AMPLITUDE_WITH_PROFILE_NM: f64 = 2.0;
/// With a car profile, the ECU's constant lane-keeping request, handwheel Nm.
pub const DEFAULT_LANE_KEEP_NM: f64 = 1.0;
/// Exit status of a soak that ran to its end and failed an invariant.
pub const EXIT_FAILED: i32 = 1;
/// Exit status of a soak stopped by SIGINT/SIGTERM (128 + SIGINT, as a shell reports Ctrl-C).
pub const EXIT_INTERRUPTED: i32 = 130;

#[derive(clap::Args, Debug)]
#[command(after_long_help = SPEC_HELP)]
pub struct SoakArgs {
    /// Length of the soak: `90s`, `30m`, `2h`, `1m30s` (a bare number is seconds). Default: 90 s,
    /// one round of the default schedule; with `can.profile` and the default schedule one
    /// round with the ECU's faults (120 s with the default timing).
    #[arg(long, value_parser = duration::positive, allow_hyphen_values = true)]
    pub duration: Option<Duration>,
    /// Fault schedule `KIND[ARG]@TIME,...` (see below); `default`: rounds of every kind, spread over
    /// the run; `none`: no faults.
    #[arg(long, default_value = "default")]
    pub faults: String,
    /// Output directory: soak.json, the .hlog files, the report.
    /// A relative path, the default too, is taken from the current directory, not the
    /// repository's: `out/soak` means ./out/soak of wherever steerplant runs.
    #[arg(long, default_value = "out/soak")]
    pub out: PathBuf,
    /// `loopback` (in-memory link, the default) or a SocketCAN interface (vcan0, can0).
    #[arg(long, default_value = "loopback")]
    pub can: String,
    #[arg(long, help = steerplant::chassis_slot::HELP)]
    pub chassis: Option<String>,
    /// Status line period.
    #[arg(long, default_value = "10s", value_parser = duration::positive, allow_hyphen_values = true)]
    pub status_every: Duration,
    /// cyclictest beside the EPAS loop through the whole soak (its core and interval, one
    /// priority below, half a period off its grid): the floor its wake-up latency is judged
    /// against, at the same moment. `0` skips it; any other D is accepted and ignored (the
    /// floor covers the whole soak), as on `run`.
    #[arg(long, value_name = "D", value_parser = duration::non_negative, allow_negative_numbers = true)]
    pub baseline: Option<Option<Duration>>,
    /// Period of the driver's sine torque (the recovery reference is the previous period).
    #[arg(long, default_value = "2s", value_parser = duration::positive, allow_hyphen_values = true)]
    pub period: Duration,
    /// Time the outputs have to come back after a fault ends.
    #[arg(long, default_value = "4s", value_parser = duration::non_negative, allow_hyphen_values = true)]
    pub settle: Duration,
    /// Time before the first fault.
    #[arg(long, default_value = "8s", value_parser = duration::non_negative, allow_hyphen_values = true)]
    pub warmup: Duration,
    /// Sine amplitude, Nm (0 to 25). Default 3 Nm; with `can.profile` 2 Nm, whose steering rate
    /// stays within the car EPS's fault limits (3 Nm reaches about 130 deg/s at the default
    /// 80 km/h, beyond the Toyota EPS's 100 deg/s: it would fault every half period).
    #[arg(long)]
    pub amplitude: Option<f64>,
    /// Vehicle speed, km/h.
    #[arg(long, default_value_t = 80.0)]
    pub speed: f64,
    /// With `can.profile`: the lane-keeping torque the car's ECU requests throughout (held
    /// active), handwheel Nm, within the car's maximum (3 Nm for both profiles). Default 1 Nm.
    #[arg(long, allow_negative_numbers = true)]
    pub lane_keep: Option<f64>,
    /// Recovery tolerance: RMS SWA difference <= REL x the reference's peak-to-peak + ABS deg.
    #[arg(long, default_value_t = 0.03)]
    pub tolerance_rel: f64,
    /// See --tolerance-rel, degrees. 1 deg: the friction's memory of a disturbance, which does
    /// not decay (offline, same plant and sine: up to 1.0 deg RMS after a 500 ms chassis outage,
    /// 0.95 deg after a 1 s torque cut; cargo run -p rt-core --example fault_recovery).
    #[arg(long, default_value_t = 1.0)]
    pub tolerance_deg: f64,
    /// Allowed VmRSS growth after the warm-up, KiB.
    #[arg(long, default_value_t = 2048)]
    pub rss_tolerance_kib: u64,
    /// Test knob: make the EPAS loop slower by this many us per tick, to show the verdicts
    /// fail on a regression. 0 (the default) in any real soak.
    #[arg(long, default_value_t = 0, hide = true)]
    pub test_slow_epas_us: u64,
}

const SPEC_HELP: &str = "\
Fault SPEC: comma-separated KIND[ARG]@TIME, TIME from the start of the soak.
  cut<D>         DRIVER_TORQUE stream stopped for D (default 100ms): link-lost after 50 ms
  crc[xN]        N consecutive DRIVER_TORQUE frames with a corrupted CRC (default 5)
  counter[xK]    one alive-counter jump skipping K values (default 3, 1..=13)
  dlc[xN]        N DRIVER_TORQUE frames one byte short (default 3)
  unknown[xN]    a burst of N frames with id 0x7A0, not in the DBC (default 20)
  range[xN]      N DRIVER_TORQUE frames at 30 Nm, outside the DBC's +-25 Nm (default 3)
  chassis[<D>]   the chassis loop stopped and restarted after D (default 500ms)
  load[<D>]      a busy thread pinned to the EPAS core for D (default 2s)
  rackload[<D>]  runtime.chassis = \"can\": the simulator's RACK_LOAD stopped for D (default 500ms)
  ecucut[<D>]    can.profile: the car ECU's torque requests stopped for D (default 200ms, >= 100ms)
  ecucrc[xN]     can.profile: N torque requests with a broken checksum (default 3, at most 15)
  ecucounter[xK] can.profile: one jump of the torque request's counter (default 3, 1..=15)
Durations: 100ms, 1.5s, 2m, 1h, 1m30s. Example:
  --faults cut100ms@10s,cut1s@20s,crc@30s,counterx5@34s,dlc@38s,unknownx50@42s,range@46s,chassis@50s,load3s@56s
Each fault needs its active time + settle + one period + 0.1 s before the next one (the next
fault's reference period must be clean); the default schedule also leaves 2 s of slack per
fault for the check to slide past a platform stall. The default schedule spreads every kind
over --duration, as many whole rounds as fit (one round takes about 85 s with the default 8 s
warm-up, 2 s period and 4 s settle: the default 90 s holds one; 30 minutes hold 23 rounds,
207 faults).
Exit status: 0 PASS; 1 FAIL (the failed invariants are printed); 2 an error (it did not run);
130 INTERRUPTED by SIGINT/SIGTERM: what ran is judged and written (soak.json, report) with the
verdict INTERRUPTED, never PASS.";

/// The default schedule's round for `config` (the chassis provider, the car profile).
fn default_round(config: &PlantConfig) -> Vec<FaultKind> {
    FaultKind::default_round(
        config.runtime.chassis_provider() == ChassisProvider::Can,
        car_profile(config).is_some(),
    )
}

/// The car profile `can.profile` names (`options` has refused an unknown one).
fn car_profile(config: &PlantConfig) -> Option<&'static CarProfile> {
    io_can::profile::by_name(&config.can.profile)
}

/// Without `--duration`: 90 s, or with a car profile and the default schedule one default
/// round and its warm-up, rounded up to the next whole 10 s.
pub fn default_duration(config: &PlantConfig, args: &SoakArgs, timing: &Timing) -> Duration {
    if car_profile(config).is_none() || args.faults != "default" {
        return DEFAULT_DURATION;
    }
    let round = timing.warmup + FaultSchedule::round_length(&default_round(config), timing);
    Duration::from_secs(round.as_secs() / 10 * 10 + 10)
}

/// The driver's sine amplitude: `--amplitude`, else the default for the profile.
fn amplitude(config: &PlantConfig, args: &SoakArgs) -> Result<f64> {
    let a = args.amplitude.unwrap_or(if car_profile(config).is_some() {
        DEFAULT_AMPLITUDE_WITH_PROFILE_NM
    } else {
        DEFAULT_AMPLITUDE_NM
    });
    if !(0.0..=25.0).contains(&a) {
        bail!("--amplitude {a}: must be 0 to 25 Nm (the DBC's driver-torque range)");
    }
    Ok(a)
}

/// The vehicle speed, km/h: `--speed`, 0 to 250.
fn speed(args: &SoakArgs) -> Result<f64> {
    if !(0.0..=250.0).contains(&args.speed) {
        bail!("--speed {}: must be 0 to 250 km/h", args.speed);
    }
    Ok(args.speed)
}

/// The ECU's lane-keeping request: `--lane-keep` (only with a car profile), else 1 Nm.
fn lane_keep(config: &PlantConfig, args: &SoakArgs) -> Result<f64> {
    let Some(p) = car_profile(config) else {
        if let Some(nm) = args.lane_keep {
            bail!("--lane-keep {nm}: the lane-keeping ECU needs a car profile (can.profile)");
        }
        return Ok(DEFAULT_LANE_KEEP_NM);
    };
    let nm = args.lane_keep.unwrap_or(DEFAULT_LANE_KEEP_NM);
    let max = p.max_torque_nm();
    if !nm.is_finite() || nm.abs() > max {
        bail!(
            "--lane-keep {nm}: must be within the {} EPS's maximum, +-{max} Nm",
            p.name
        );
    }
    Ok(nm)
}

/// The soak's options from its arguments (everything but the run itself).
pub fn options(config: &PlantConfig, args: &SoakArgs) -> Result<SoakOptions> {
    let timing = Timing {
        period: args.period,
        settle: args.settle,
        warmup: args.warmup,
        ..Timing::default()
    };
    // An unknown or unusable profile is named here, before its defaults are chosen.
    io_can::link::car_eps(config)?;
    let duration = args
        .duration
        .unwrap_or_else(|| default_duration(config, args, &timing));
    if timing.period.as_millis() < 100 {
        bail!("--period must be at least 100 ms");
    }
    // What a soak judges (VmRSS growth, link faults, the invariants) starts after its warm-up.
    if duration <= timing.warmup {
        bail!(
            "--duration {} is not longer than the warm-up (--warmup {}): the soak judges what \
             happens after its warm-up, so nothing would be judged; give --duration more than \
             {} (or a shorter --warmup)",
            duration::display(duration),
            duration::display(timing.warmup),
            duration::display(timing.warmup)
        );
    }
    let schedule = match args.faults.as_str() {
        "default" => FaultSchedule::rounds_of(default_round(config), duration, &timing),
        spec => FaultSchedule::parse(spec),
    }
    .map_err(|e| anyhow!("--faults: {e}"))?;
    schedule
        .check(duration, &timing)
        .map_err(|e| anyhow!("--faults: {e}"))?;
    let baseline = args.baseline != Some(Some(std::time::Duration::ZERO));
    Ok(SoakOptions {
        duration,
        schedule,
        timing,
        tolerance: Tolerance {
            rel: args.tolerance_rel,
            abs_rad: args.tolerance_deg.to_radians(),
        },
        out: args.out.clone(),
        can: args.can.clone(),
        status_every: args.status_every,
        baseline,
        rss_tolerance_kib: args.rss_tolerance_kib,
        amplitude_nm: amplitude(config, args)?,
        speed_kmh: speed(args)?,
        ecu: car_profile(config),
        lane_keep_nm: lane_keep(config, args)?,
        command: std::env::args().collect::<Vec<_>>().join(" "),
        test_slow_epas: std::time::Duration::from_micros(args.test_slow_epas_us),
    })
}

pub fn run(config: &PlantConfig, args: &SoakArgs) -> Result<()> {
    let mut config = config.clone();
    steerplant::chassis_slot::apply(&mut config, args.chassis.as_deref())?;
    steerplant::chassis_slot::check(&config)?;
    let config = &config;
    super::check_cores(config, true, true)?;
    let opts = options(config, args)?;
    let outcome = run::run(config, &opts)?;
    let failed: Vec<&str> = outcome
        .invariants
        .iter()
        .filter(|i| i.pass == Some(false))
        .map(|i| i.name.as_str())
        .collect();
    if outcome.interrupted {
        eprintln!(
            "steerplant soak: INTERRUPTED (exit status {EXIT_INTERRUPTED}); what ran {} (see {})",
            if failed.is_empty() {
                "passed".to_string()
            } else {
                format!("FAILED: {}", failed.join("; "))
            },
            outcome.json.display()
        );
        crate::commands::exit_flushed(EXIT_INTERRUPTED);
    }
    if !outcome.pass {
        eprintln!(
            "steerplant soak: FAILED (exit status {EXIT_FAILED}): {} (see {})",
            failed.join("; "),
            outcome.json.display()
        );
        crate::commands::exit_flushed(EXIT_FAILED);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        soak: SoakArgs,
    }

    #[test]
    fn default_duration_holds_the_default_schedule() {
        // `steerplant soak` with no arguments: the options it would run with.
        let args = Cli::parse_from(["soak"]).soak;
        let opts = options(&PlantConfig::embedded_default(), &args)
            .expect("the defaults must work together");
        assert_eq!(opts.duration, std::time::Duration::from_secs(90));
        // One whole round: every kind, the cut twice.
        assert_eq!(opts.schedule.events.len(), 9);
        let last = opts.schedule.events.last().unwrap();
        assert!(last.windows(&opts.timing).check_end <= opts.duration);
        assert!(opts.baseline);
        assert!(opts.test_slow_epas.is_zero());
        // 60 s (the old default) cannot hold a round: refused with the reason.
        let short = Cli::parse_from(["soak", "--duration", "60s"]).soak;
        let e = options(&PlantConfig::embedded_default(), &short)
            .unwrap_err()
            .to_string();
        assert!(e.contains("the schedule needs 84.8 s"), "{e}");
    }

    #[test]
    fn with_a_car_profile_the_default_soak_holds_the_ecu_faults_too() {
        let mut config = PlantConfig::embedded_default();
        config.can.profile = "toyota_tss2".into();
        // What the command line's configuration loading sets for the profile.
        config.controller.external.rate_up = io_can::profile::toyota::TSS2.slew_nm_per_s();
        let args = Cli::parse_from(["soak"]).soak;
        let opts = options(&config, &args).expect("the defaults must work together");
        // 84.8 s of the plain round + 29.0 s for the ECU's three faults, rounded up.
        assert_eq!(opts.duration, Duration::from_secs(120));
        assert_eq!(opts.schedule.events.len(), 12);
        let ecu: Vec<&str> = opts
            .schedule
            .events
            .iter()
            .filter(|e| e.kind.in_ecu_stream())
            .map(|e| e.kind.name())
            .collect();
        assert_eq!(ecu, ["ecucut", "ecucrc", "ecucounter"]);
        let last = opts.schedule.events.last().unwrap();
        assert!(last.windows(&opts.timing).check_end <= opts.duration);
        assert_eq!(opts.ecu.map(|p| p.name), Some("toyota_tss2"));
        assert_eq!(opts.amplitude_nm, DEFAULT_AMPLITUDE_WITH_PROFILE_NM);
        assert_eq!(opts.lane_keep_nm, 1.0);
        // Without a profile the defaults are unchanged.
        let plain = options(&PlantConfig::embedded_default(), &args).unwrap();
        assert_eq!(
            (plain.duration, plain.amplitude_nm, plain.ecu),
            (DEFAULT_DURATION, DEFAULT_AMPLITUDE_NM, None)
        );
        // A schedule of one's own keeps the 90 s default.
        let custom = Cli::parse_from(["soak", "--faults", "ecucut@10s"]).soak;
        assert_eq!(
            options(&config, &custom).unwrap().duration,
            DEFAULT_DURATION
        );
        // Bad values are named.
        let err = |config: &PlantConfig, argv: &[&str]| {
            options(config, &Cli::parse_from(argv).soak)
                .unwrap_err()
                .to_string()
        };
        let e = err(&config, &["soak", "--lane-keep", "4"]);
        assert!(e.contains("+-3 Nm"), "{e}");
        let e = err(
            &PlantConfig::embedded_default(),
            &["soak", "--lane-keep", "1"],
        );
        assert!(e.contains("needs a car profile"), "{e}");
        let e = err(&config, &["soak", "--amplitude", "NaN"]);
        assert!(e.contains("0 to 25 Nm"), "{e}");
        let e = err(&config, &["soak", "--speed", "NaN"]);
        assert!(e.contains("0 to 250 km/h"), "{e}");
        let mut typo = config.clone();
        typo.can.profile = "toyota".into();
        let e = err(&typo, &["soak"]);
        assert!(e.contains("no such car profile"), "{e}");
    }

    #[test]
    fn a_soak_no_longer_than_its_warm_up_is_refused_with_the_reason() {
        let short = Cli::parse_from(["soak", "--faults", "none", "--duration", "5s"]).soak;
        let e = options(&PlantConfig::embedded_default(), &short)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--duration 5 s is not longer than the warm-up (--warmup 8 s)"),
            "{e}"
        );
        let ok = Cli::parse_from(["soak", "--faults", "none", "--duration", "9s"]).soak;
        assert!(options(&PlantConfig::embedded_default(), &ok).is_ok());
    }
}
