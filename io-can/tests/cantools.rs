//! The DBC in an outside tool: cantools (PyPI) must load configs/steerplant.dbc and decode
//! frames of our encoder and bridge to the same values, new messages (RACK_LOAD,
//! ROAD_FRICTION) and the 8-byte RACK_STATE included.

use io_can::*;
use std::process::Command;

fn cantools_missing() -> Vec<String> {
    let ok = Command::new("python3")
        .args(["-c", "import cantools"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        Vec::new()
    } else {
        vec!["python3 module cantools not importable".into()]
    }
}

fn hex(f: &Frame) -> String {
    f.data[..usize::from(f.dlc)]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn cantools_loads_the_dbc_and_decodes_our_frames() {
    if !test_support::prerequisites(
        "io-can cantools check",
        &cantools_missing(),
        "python3 -m pip install cantools",
    ) {
        return;
    }
    let db = Database::parse(DEFAULT_DBC).unwrap();
    let mut enc = DriverEncoder::new(&db).unwrap();
    let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let o = PlantOutputs {
        rack_position_m: -0.0123,
        rack_force_n: 2345.0,
        rack_velocity_mps: 0.1234,
        macro_step: 21,
        ..PlantOutputs::default()
    };
    let n = b.encode_outputs(&o, 0, &mut out);
    let rack = *out[..n].iter().find(|f| f.id == 0x210).unwrap();
    let frames = [
        enc.rack_load(-4321.5).unwrap(),
        enc.road_friction(Some(0.37)).unwrap(),
        enc.vehicle_speed(Some(20.0)).unwrap(),
        rack,
    ];
    let dbc = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/steerplant.dbc");
    let mut script = format!(
        "import cantools\ndb = cantools.database.load_file({dbc:?})\nprint(len(db.messages))\n"
    );
    for f in &frames {
        script.push_str(&format!(
            "d = db.decode_message({}, bytes.fromhex({:?}))\nprint(sorted((k, float(v)) for k, v in d.items()))\n",
            f.id,
            hex(f)
        ));
    }
    let run = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&run.stdout).to_string();
    assert!(
        run.status.success(),
        "cantools failed: {}\n{text}",
        String::from_utf8_lossy(&run.stderr)
    );
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], db.messages.len().to_string(), "{text}");
    let has = |line: &str, sig: &str, want: f64, tol: f64| {
        let key = format!("('{sig}', ");
        let at = line
            .find(&key)
            .unwrap_or_else(|| panic!("{sig} not in {line}"));
        let rest = &line[at + key.len()..];
        let v: f64 = rest[..rest.find(')').unwrap()].parse().unwrap();
        assert!(
            (v - want).abs() <= tol,
            "{sig}: cantools {v}, want {want} ({line})"
        );
    };
    has(lines[1], "RL_TieRodForce", -4321.5, 1e-9);
    has(lines[2], "RF_Friction", 0.37, 1e-9);
    has(lines[2], "RF_Valid", 1.0, 0.0);
    has(lines[3], "VS_Speed", 72.0, 0.005);
    has(lines[4], "RS_Position", -0.0123, 2.5e-6);
    has(lines[4], "RS_Force", 2345.0, 0.0);
    has(lines[4], "RS_Velocity", 0.1234, 0.5e-4);
    has(lines[4], "RS_MacroStep", 5.0, 0.0);
}
