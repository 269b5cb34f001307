//! The command line's help, laid out in one place: option groups and value names by option
//! (the same option reads the same in every subcommand), and the examples each subcommand's
//! `--help` ends with. The subcommands declare their options; this only arranges them.

use clap::Command;

/// (long option, help heading, value name or "" to keep clap's).
const OPTIONS: &[(&str, &str, &str)] = &[
    // Configuration: every command.
    ("config", "Configuration", "FILE"),
    ("set", "Configuration", "KEY=VALUE"),
    // What runs.
    ("duration", "Run", "DURATION"),
    ("scenario", "Run", "NAME|FILE"),
    ("repeat", "Run", ""),
    ("driver", "Run", "SOURCE"),
    ("role", "Run", "ROLE"),
    ("bus-prefix", "Run", "PREFIX"),
    ("align-timeout", "Run", "DURATION"),
    ("case", "Run", "CASE"),
    ("interval", "Run", "DURATION"),
    ("count", "Run", "N"),
    ("timeout", "Run", "DURATION"),
    ("check", "Run", ""),
    ("measure", "Real time", "DURATION"),
    // The models.
    ("chassis", "Model", "PROVIDER"),
    ("coupling", "Model", "COUPLING"),
    ("paper-coupling", "Model", ""),
    ("fmi", "Model", "VERSION"),
    ("library", "Model", "FILE"),
    // CAN.
    ("can", "CAN", "IFACE"),
    ("record", "CAN", "FILE"),
    ("replay", "CAN", "FILE"),
    ("dbc", "CAN", "FILE"),
    ("no-speed", "CAN", ""),
    ("cut-at", "CAN", "TIME"),
    ("cut-for", "CAN", "DURATION"),
    ("vehicle-model", "CAN", ""),
    ("road-friction", "CAN", "PROFILE"),
    ("ecu", "CAN", "PROFILE"),
    ("ecu-only", "CAN", ""),
    // Real time.
    ("baseline", "Real time", "DURATION"),
    ("strict", "Real time", ""),
    // Zenoh.
    ("zenoh", "Zenoh", "CONFIG"),
    ("zenoh-rate", "Zenoh", "HZ"),
    ("zenoh-accept-commands", "Zenoh", ""),
    ("zenoh-expose", "Zenoh", ""),
    ("zenoh-driver-token", "Zenoh", "FILE"),
    // Soak faults and their judgement.
    ("faults", "Faults", "SCHEDULE"),
    ("period", "Faults", "DURATION"),
    ("settle", "Faults", "DURATION"),
    ("warmup", "Faults", "DURATION"),
    ("amplitude", "Faults", "NM"),
    ("speed", "Faults", "KMH"),
    ("lane-keep", "Faults", "NM"),
    ("tolerance-rel", "Faults", "FRACTION"),
    ("tolerance-deg", "Faults", "DEG"),
    ("rss-tolerance-kib", "Faults", "KIB"),
    // Output.
    ("out", "Output", "DIR"),
    ("json", "Output", "FILE"),
    ("json-lines", "Output", ""),
    ("quiet", "Output", ""),
    ("status", "Output", "DURATION"),
    ("status-every", "Output", "DURATION"),
];

/// (subcommand path, examples): each line a command, two spaces, what it does.
const EXAMPLES: &[(&str, &str)] = &[
    (
        "",
        "steerplant doctor --can vcan0                    what this host lacks for hard real time
  steerplant run --can vcan0 --duration 8h         the plant on vcan0, until Ctrl-C
  steerplant drive --can vcan0 --scenario sine --repeat
  steerplant report out/run
  steerplant COMMAND --help                        each command's options and examples",
    ),
    (
        "run",
        "steerplant run                                  10 s, the built-in sine driver
  steerplant run --can vcan0 --duration 8h        the plant on vcan0, until Ctrl-C
  steerplant run --duration 20s --baseline --strict
                                                  judged against cyclictest; exit 1 if not held
  steerplant run --can can0 --record can.log --json run.json
  steerplant --set runtime.chassis=can run --can vcan0
                                                  the simulator's vehicle model as the chassis",
    ),
    (
        "drive",
        "steerplant drive --can vcan0 --scenario step
  steerplant drive --can vcan0 --scenario sine --repeat      until Ctrl-C
  steerplant drive --can vcan0 --cut-at 2s --cut-for 400ms   a torque-stream cut: link lost
  steerplant drive --can vcan0 --vehicle-model --road-friction 0:1,2:0.3
  steerplant drive --can vcan0 --ecu toyota_tss2 --scenario lane_keep   the car's LKA ECU too",
    ),
    (
        "soak",
        "steerplant soak                                  one round of every fault (90 s)
  steerplant soak --duration 30m --out out/soak30
  steerplant soak --duration 30s --faults cut100ms@10s,crc@20s
  steerplant soak --can vcan0                      over vcan instead of the loopback
  steerplant soak --set can.profile=toyota_tss2    a car's EPS, with faults in its ECU's stream (120 s)",
    ),
    (
        "report",
        "steerplant report out/run                        report.html, report.md, .hgrm files
  steerplant report out/soak",
    ),
    (
        "baseline",
        "steerplant baseline --duration 30s
  steerplant --set runtime.epas_core=2 baseline --json floor.json",
    ),
    (
        "doctor",
        "steerplant doctor
  steerplant doctor --can vcan0 --can can1
  steerplant doctor --json > doctor.json
  steerplant doctor --measure 10s                  also cyclictest on each loop core
  steerplant --set runtime.epas_core=2 --set runtime.chassis_core=3 doctor",
    ),
    (
        "monitor",
        "steerplant monitor
  steerplant monitor --json-lines --interval 1s --count 10
  steerplant monitor --bus-prefix bench2",
    ),
    (
        "set",
        "steerplant set controller.assist_gain_scale=1.2
  steerplant set controller.assist_gain_scale=0.8 controller.damping.gain=0.1
  steerplant set --check controller.assist_gain_scale=3     refused: out of range",
    ),
    (
        "config",
        "steerplant config > my.toml                      a documented starting point
  steerplant --config my.toml --set chassis.mass=2000 config",
    ),
    (
        "sim",
        "steerplant sim --case CS-3 --scenario sine
  steerplant sim --case truth --scenario chirp --out out/chirp",
    ),
    (
        "paper",
        "steerplant paper --out out/paper
  steerplant paper --coupling all",
    ),
    (
        "rig",
        "steerplant rig weave --json weave.json
  steerplant rig pull-by-torque
  steerplant rig step --out out/step",
    ),
    (
        "rig pull-by-torque",
        "steerplant rig pull-by-torque --out out/rig",
    ),
    (
        "rig pull-by-rack",
        "steerplant rig pull-by-rack --json rack.json",
    ),
    ("rig weave", "steerplant rig weave --json weave.json"),
    (
        "rig steady-state",
        "steerplant rig steady-state --out out/steady",
    ),
    ("rig step", "steerplant rig step --json step.json"),
    (
        "fmu",
        "steerplant fmu export --out fmus
  steerplant fmu export --out fmus --fmi 2",
    ),
    (
        "fmu export",
        "steerplant fmu export --out fmus                 FMI 3.0
  steerplant fmu export --out fmus --fmi 2         FMI 2.0",
    ),
];

/// The heading and value name an option gets, by its long name.
pub fn option_layout(long: &str) -> Option<(&'static str, &'static str)> {
    OPTIONS
        .iter()
        .find(|(l, _, _)| *l == long)
        .map(|&(_, heading, value)| (heading, value))
}

/// The examples of a subcommand path (`run`, `rig weave`).
pub fn examples(path: &str) -> Option<&'static str> {
    EXAMPLES.iter().find(|(p, _)| *p == path).map(|(_, e)| *e)
}

fn arrange_args(cmd: Command) -> Command {
    cmd.mut_args(|arg| {
        let Some((heading, value)) = arg.get_long().and_then(option_layout) else {
            return arg;
        };
        let takes_value = arg.get_action().takes_values();
        let arg = arg.help_heading(heading);
        if takes_value && !value.is_empty() {
            arg.value_name(value)
        } else {
            arg
        }
    })
}

fn arrange(cmd: Command, path: &str) -> Command {
    let mut cmd = arrange_args(cmd);
    if let Some(e) = examples(path) {
        let text = format!("Examples:\n  {e}");
        cmd = match cmd.get_after_long_help().map(|h| h.to_string()) {
            Some(long) => cmd.after_long_help(format!("{long}\n\n{text}")),
            None => cmd,
        };
        cmd = cmd.after_help(text);
    }
    let names: Vec<String> = cmd
        .get_subcommands()
        .map(|s| s.get_name().to_string())
        .collect();
    for name in names {
        let sub = if path.is_empty() {
            name.clone()
        } else {
            format!("{path} {name}")
        };
        cmd = cmd.mut_subcommand(&name, |s| arrange(s, &sub));
    }
    cmd
}

/// The whole command line with its help arranged.
pub fn arranged(cmd: Command) -> Command {
    arrange(cmd, "")
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// Every subcommand path of `cmd` with its built command.
    fn walk(cmd: &Command, path: &str, out: &mut Vec<(String, Command)>) {
        for s in cmd.get_subcommands() {
            if s.get_name() == "help" {
                continue;
            }
            let p = if path.is_empty() {
                s.get_name().to_string()
            } else {
                format!("{path} {}", s.get_name())
            };
            out.push((p.clone(), s.clone()));
            walk(s, &p, out);
        }
    }

    #[test]
    fn every_option_is_grouped_and_every_subcommand_has_examples() {
        let mut cmd = arranged(crate::Cli::command());
        cmd.build();
        let mut all = Vec::new();
        walk(&cmd, "", &mut all);
        let mut missing = Vec::new();
        for (path, sub) in &all {
            if examples(path).is_none() {
                missing.push(format!("{path}: no examples in tools/src/help.rs"));
            }
            for arg in sub.get_arguments() {
                let Some(long) = arg.get_long() else { continue };
                if ["help", "version"].contains(&long) || arg.is_hide_set() {
                    continue;
                }
                if arg.get_help_heading().is_none() {
                    missing.push(format!(
                        "{path} --{long}: no group in tools/src/help.rs OPTIONS"
                    ));
                }
            }
        }
        assert!(missing.is_empty(), "{}", missing.join("\n"));
    }

    #[test]
    fn run_is_listed_first_and_help_ends_with_examples() {
        let cmd = arranged(crate::Cli::command());
        assert_eq!(cmd.get_subcommands().next().unwrap().get_name(), "run");
        let mut run = cmd.find_subcommand("run").unwrap().clone();
        let long = run.render_long_help().to_string();
        assert!(
            long.trim_end()
                .ends_with("the simulator's vehicle model as the chassis"),
            "{long}"
        );
        assert!(
            long.contains("Exit status"),
            "the run's own notes stay: {long}"
        );
        let short = run.render_help().to_string();
        assert!(short.contains("Examples:"), "{short}");
    }

    #[test]
    fn one_option_reads_the_same_everywhere() {
        let mut cmd = arranged(crate::Cli::command());
        cmd.build();
        let mut all = Vec::new();
        walk(&cmd, "", &mut all);
        let mut seen: std::collections::BTreeMap<String, (String, String)> = Default::default();
        for (path, sub) in &all {
            for arg in sub.get_arguments() {
                let (Some(long), Some(names)) = (arg.get_long(), arg.get_value_names()) else {
                    continue;
                };
                if !arg.get_action().takes_values() {
                    continue;
                }
                let name = names
                    .iter()
                    .map(|n| n.to_string())
                    .collect::<Vec<_>>()
                    .join(" ");
                if let Some((first, other)) = seen.get(long) {
                    assert_eq!(
                        &name, first,
                        "--{long}: <{name}> in {path}, <{first}> in {other}"
                    );
                } else {
                    seen.insert(long.to_string(), (name, path.clone()));
                }
            }
        }
        assert_eq!(seen["can"].0, "IFACE");
        assert_eq!(seen["record"].0, "FILE");
        assert_eq!(seen["duration"].0, "DURATION");
    }
}
