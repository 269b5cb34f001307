//! `steerplant set`: change the steering feel of a running plant. Checks every value with the
//! configuration's own validation first (the same key names, ranges and messages as a config
//! file or `--set`), then sends them as one request over the bus and prints what the plant
//! applied: the step its ramps start at, old and new values (see [`rt_core::runtime::tuning`]).

use anyhow::{bail, Result};
use rt_core::config::PlantConfig;
use rt_core::runtime::tuning::{
    self, source, validate_changes, ParamChange, TuningClient, TUNABLES,
};
use std::time::Duration;

#[derive(clap::Args, Debug)]
#[command(after_long_help = set_help())]
pub struct SetArgs {
    /// Bus service-name prefix of the running plant (default: runtime.bus_prefix).
    #[arg(long)]
    pub bus_prefix: Option<String>,
    /// How long to wait for the plant's acknowledgement.
    #[arg(long, default_value = "2s", value_parser = crate::duration::positive)]
    pub timeout: Duration,
    /// Only check the values (no plant needed), send nothing.
    #[arg(long)]
    pub check: bool,
    /// KEY=VALUE changes, applied together (at most 8); see the list below.
    #[arg(required = true, value_name = "KEY=VALUE")]
    pub changes: Vec<String>,
}

fn set_help() -> String {
    let mut s = String::from(
        "Tunable keys (unit, allowed range; the plant re-checks and refuses a whole request \
         with any value out of range):\n",
    );
    for t in TUNABLES.iter() {
        let range = format!("{} ..= {}", t.lo, t.hi);
        s.push_str(&format!(
            "  {:<36} [{}] {range}: {}\n",
            t.key, t.unit, t.doc
        ));
    }
    s.push_str(
        "\nEach change ramps linearly from the value in use to the new one over \
         controller.tuning_ramp_ms of the running plant (default 500 ms), starting at the first \
         model step of the tick that takes the request. Every change is recorded in the run's \
         output directory (tuning_changes.csv: time_s, step, request_seq, key, old, new, \
         ramp_steps) and in its report.\n\
         Exit status: 0 applied; 2 refused (invalid value, no plant on the prefix, no answer).",
    );
    s
}

pub fn run(config: &PlantConfig, args: &SetArgs) -> Result<()> {
    let changes = args
        .changes
        .iter()
        .map(|a| ParamChange::parse(a))
        .collect::<Result<Vec<_>, _>>()?;
    validate_changes(config, &changes)?;
    if args.check {
        println!("{} change(s) valid", changes.len());
        return Ok(());
    }
    let prefix = args
        .bus_prefix
        .clone()
        .unwrap_or_else(|| config.runtime.bus_prefix.clone());
    let node = format!("{}-set-{}", prefix.replace('/', "-"), std::process::id());
    let mut client = TuningClient::connect(&prefix, &node, source::CLI)?;
    let ack = client.submit(&changes, args.timeout)?;
    if ack.changes.is_empty() {
        bail!(
            "the plant acknowledged request {} without changes",
            ack.request_seq
        );
    }
    println!(
        "request {} applied from EPAS step {} (ramp {} steps):",
        ack.request_seq, ack.applied_step, ack.ramp_steps
    );
    for (key, old, new) in &ack.changes {
        let unit = tuning::tunable_id(key).map_or("", |i| TUNABLES[i as usize].unit);
        println!("  {key}: {old} -> {new} {unit}");
    }
    Ok(())
}
