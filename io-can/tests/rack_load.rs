//! RACK_LOAD and ROAD_FRICTION through the bridge: values, E2E, range clamp, timeouts and
//! their state bits; a DBC from before them (6-byte RACK_STATE, no new messages) still works.

use io_can::bridge::fault;
use io_can::sim::PlantMessage;
use io_can::*;

const MS: u64 = 1_000_000;

fn setup() -> (Bridge, DriverEncoder) {
    let db = Database::parse(DEFAULT_DBC).unwrap();
    (
        Bridge::new(&db, &BridgeConfig::default()).unwrap(),
        DriverEncoder::new(&db).unwrap(),
    )
}

#[test]
fn rack_load_frames_give_a_fresh_force_then_go_stale() {
    let (mut b, mut enc) = setup();
    let f = enc.rack_load(-1234.5).unwrap();
    assert_eq!((f.id, f.dlc), (0x128, 4));
    assert_eq!(
        b.on_frame(&f, 10 * MS),
        Some(InboundUpdate::RackLoad { force_n: -1234.5 })
    );
    let i = b.poll(11 * MS);
    assert_eq!(
        i.rack_load,
        Some(RackLoadSample {
            force_n: -1234.5,
            rx_ns: 10 * MS
        })
    );
    assert_eq!(i.can_faults & fault::RACK_LOAD_STALE, 0);
    // 0.5 N per bit.
    b.on_frame(&enc.rack_load(100.26).unwrap(), 20 * MS);
    let v = b.poll(20 * MS).rack_load.unwrap().force_n;
    assert!((v - 100.5).abs() < 1e-9, "{v}");
    assert_eq!(b.stats().rack_load_frames, 2);
    // Fresh up to the 30 ms timeout (default), stale after it: no value, state bit set.
    assert!(b.rack_load_at(50 * MS).is_some());
    assert!(b.poll(50 * MS).rack_load.is_some());
    assert!(b.rack_load_at(50 * MS + 1).is_none());
    let i = b.poll(51 * MS);
    assert_eq!(i.rack_load, None);
    assert_ne!(i.can_faults & fault::RACK_LOAD_STALE, 0);
    // The newest value is still known (for reports), just not fresh.
    assert_eq!(b.last_rack_load().unwrap().rx_ns, 20 * MS);
    // Recovery with the next frame; the counter restarts after a timeout (no jump counted).
    enc.skip_rack_load_counter(5);
    b.on_frame(&enc.rack_load(7.0).unwrap(), 60 * MS);
    let i = b.poll(60 * MS);
    assert_eq!(i.rack_load.unwrap().force_n, 7.0);
    assert_eq!(i.can_faults & fault::RACK_LOAD_STALE, 0);
    assert_eq!(b.stats().counter_errors, 0);
}

#[test]
fn rack_load_errors_are_dropped_or_clamped_and_counted() {
    let (mut b, mut enc) = setup();
    b.on_frame(&enc.rack_load(500.0).unwrap(), 0);
    // Bad CRC: dropped, the old value stays.
    let mut f = enc.rack_load(900.0).unwrap();
    enc.corrupt_crc(&mut f);
    assert_eq!(b.on_frame_verdict(&f, MS), Err(Reject::Crc));
    assert_eq!(b.poll(MS).rack_load.unwrap().force_n, 500.0);
    // Counter jump: accepted, counted (the CRC-dropped frame used a counter value too).
    enc.skip_rack_load_counter(2);
    assert!(b.on_frame(&enc.rack_load(600.0).unwrap(), 2 * MS).is_some());
    assert_eq!(b.stats().lost_frames, 1 + 2);
    // Repeated frame: dropped.
    let f = enc.rack_load(650.0).unwrap();
    b.on_frame(&f, 3 * MS);
    assert_eq!(b.on_frame_verdict(&f, 4 * MS), Err(Reject::RepeatedCounter));
    // Out of the DBC's +-16 kN: clamped and counted, flagged in PS_CanFaults.
    let raw = 30_000 * 2; // 30 kN at 0.5 N/bit does not fit: the field's own limit, 16.38 kN
    let f = enc.rack_load_raw(raw).unwrap();
    assert_eq!(
        b.on_frame(&f, 5 * MS),
        Some(InboundUpdate::RackLoad { force_n: 16_000.0 })
    );
    assert_eq!(b.stats().range_errors, 1);
    let i = b.poll(5 * MS);
    assert_ne!(i.can_faults & fault::RANGE_ERROR, 0);
    assert_ne!(i.can_faults & fault::CRC_ERROR, 0);
    // Wrong DLC: dropped.
    let mut f = enc.rack_load(1.0).unwrap();
    f.dlc = 3;
    assert_eq!(b.on_frame_verdict(&f, 6 * MS), Err(Reject::Dlc));
    // In range, the sender's encoder clamps (never sends beyond the DBC).
    let f = enc.rack_load(-1e9).unwrap();
    assert_eq!(
        b.on_frame(&f, 7 * MS),
        Some(InboundUpdate::RackLoad { force_n: -16_000.0 })
    );
    assert_eq!(b.stats().range_errors, 1);
}

#[test]
fn road_friction_valid_invalid_range_and_timeout() {
    let (mut b, mut enc) = setup();
    assert_eq!(b.poll(0).road_friction, None, "nothing received: no value");
    let f = enc.road_friction(Some(0.35)).unwrap();
    assert_eq!((f.id, f.dlc), (0x130, 4));
    match b.on_frame(&f, MS) {
        Some(InboundUpdate::RoadFriction { friction: Some(v) }) => {
            assert!((v - 0.35).abs() < 1e-9, "{v}")
        }
        u => panic!("{u:?}"),
    }
    assert!((b.poll(MS).road_friction.unwrap() - 0.35).abs() < 1e-9);
    // Invalid: no value, and no range check on whatever the field holds.
    assert_eq!(
        b.on_frame(&enc.road_friction(None).unwrap(), 2 * MS),
        Some(InboundUpdate::RoadFriction { friction: None })
    );
    assert_eq!(b.poll(2 * MS).road_friction, None);
    assert_eq!(b.stats().range_errors, 0);
    // Below the DBC's 0.05 (raw 0 with the valid bit): clamped to 0.05 and counted.
    let db = Database::parse(DEFAULT_DBC).unwrap();
    match b.on_frame(&friction_frame(&mut enc, &db, 0), 3 * MS) {
        Some(InboundUpdate::RoadFriction { friction: Some(v) }) => {
            assert!((v - 0.05).abs() < 1e-12, "{v}")
        }
        u => panic!("{u:?}"),
    }
    assert_eq!(b.stats().range_errors, 1);
    // Stale after 100 ms: no value, FRICTION_STALE set; back with the next frame.
    b.on_frame(&enc.road_friction(Some(0.8)).unwrap(), 10 * MS);
    assert!(b.poll(110 * MS).road_friction.is_some());
    let i = b.poll(111 * MS);
    assert_eq!(i.road_friction, None);
    assert_ne!(i.can_faults & fault::FRICTION_STALE, 0);
    b.on_frame(&enc.road_friction(Some(0.8)).unwrap(), 120 * MS);
    let i = b.poll(120 * MS);
    assert!((i.road_friction.unwrap() - 0.8).abs() < 1e-9);
    assert_eq!(i.can_faults & fault::FRICTION_STALE, 0);
    assert_eq!(b.stats().friction_frames, 5);
}

/// A friction frame with raw field `raw` (valid bit set, E2E sealed).
fn friction_frame(enc: &mut DriverEncoder, db: &Database, raw: u64) -> Frame {
    let rf = *Layout::from_db(db).unwrap().friction.as_ref().unwrap();
    let mut f = enc.road_friction(Some(1.0)).unwrap();
    rf.friction.sig.set_raw_bits(&mut f.data, raw);
    let e2e = rf.msg.e2e.unwrap();
    let c = e2e.counter.raw_bits(&f.data) as u8;
    e2e.seal(&mut f, c);
    f
}

#[test]
fn road_friction_above_the_chassis_range_is_clamped_and_counted_whatever_the_dbc_allows() {
    // 1.8 on the wire (raw 180 at 0.01/bit): the default DBC allows 1.5; a DBC that allows 2
    // still gets the chassis' 1.5, and the range error is counted by the bridge.
    let wide = DEFAULT_DBC.replace(
        "RF_Friction : 16|8@1+ (0.01,0) [0.05|1.5]",
        "RF_Friction : 16|8@1+ (0.01,0) [0.05|2]",
    );
    assert_ne!(wide, DEFAULT_DBC);
    for dbc in [DEFAULT_DBC, wide.as_str()] {
        let db = Database::parse(dbc).unwrap();
        let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
        let mut enc = DriverEncoder::new(&db).unwrap();
        match b.on_frame(&friction_frame(&mut enc, &db, 180), MS) {
            Some(InboundUpdate::RoadFriction { friction: Some(v) }) => {
                assert_eq!(v, rt_core::chassis::slot::ROAD_FRICTION_RANGE.1)
            }
            u => panic!("{u:?}"),
        }
        assert_eq!(b.stats().range_errors, 1);
        // 1.5 itself is a road.
        b.on_frame(&friction_frame(&mut enc, &db, 150), 2 * MS);
        assert_eq!(b.stats().range_errors, 1);
    }
}

#[test]
fn road_friction_in_percent_is_narrowed_in_its_own_unit() {
    let line = "RF_Friction : 16|8@1+ (0.01,0) [0.05|1.5] \"\"";
    assert!(DEFAULT_DBC.contains(line));
    let percent = DEFAULT_DBC.replace(line, "RF_Friction : 16|8@1+ (1,0) [0|200] \"%\"");
    let db = Database::parse(&percent).unwrap();
    let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    let mut enc = DriverEncoder::new(&db).unwrap();
    let mut got = |raw: u64, t: u64| {
        let v = match b.on_frame(&friction_frame(&mut enc, &db, raw), t) {
            Some(InboundUpdate::RoadFriction { friction: Some(v) }) => v,
            u => panic!("{u:?}"),
        };
        (v, b.stats().range_errors)
    };
    // 5 % and 150 % are the chassis' ends: no range error; 180 % and 2 % are clamped.
    let near = |(v, e): (f64, u64), want: f64, errors: u64| {
        assert!(
            (v - want).abs() < 1e-12 && e == errors,
            "{v} ({e} range errors)"
        )
    };
    near(got(5, MS), 0.05, 0);
    near(got(150, 2 * MS), 1.5, 0);
    near(got(180, 3 * MS), 1.5, 1);
    near(got(2, 4 * MS), 0.05, 2);
    // A range that misses the chassis' altogether is refused, naming the signal.
    let apart = DEFAULT_DBC.replace(line, "RF_Friction : 16|8@1+ (1,0) [160|200] \"%\"");
    let e = Bridge::new(&Database::parse(&apart).unwrap(), &BridgeConfig::default())
        .expect_err("refused")
        .to_string();
    assert!(
        e.contains("RF_Friction") && e.contains("does not overlap"),
        "{e}"
    );
}

/// The default DBC as it was before RACK_LOAD, ROAD_FRICTION and RS_Velocity.
fn old_dbc() -> String {
    let mut out = Vec::new();
    let mut skip = false;
    for l in DEFAULT_DBC.lines() {
        if l.starts_with("BO_ ") {
            skip = l.contains("RACK_LOAD") || l.contains("ROAD_FRICTION");
        }
        let dropped = skip
            || l.contains("RS_Velocity")
            || l.contains("RS_MacroStep")
            || l.contains(" 296 ")
            || l.contains(" 304 ")
            || l.contains(" 296;")
            || l.contains(" 304;");
        if !dropped {
            out.push(l.replace("BO_ 528 RACK_STATE: 8", "BO_ 528 RACK_STATE: 6"));
        }
    }
    out.join("\n")
}

#[test]
fn a_dbc_without_the_new_messages_still_builds_a_bridge() {
    let db = Database::parse(&old_dbc()).unwrap();
    assert!(db.message("RACK_LOAD").is_none());
    assert_eq!(db.message("RACK_STATE").unwrap().dlc, 6);
    let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    assert_eq!(
        b.inbound_ids().iter().flatten().count(),
        3,
        "DRIVER_TORQUE, ADAS_REQUEST, VEHICLE_SPEED"
    );
    // A RACK_LOAD frame is then an unknown id.
    let mut enc = DriverEncoder::new(&Database::parse(DEFAULT_DBC).unwrap()).unwrap();
    assert_eq!(
        b.on_frame_verdict(&enc.rack_load(1.0).unwrap(), 0),
        Err(Reject::UnknownId)
    );
    // RACK_STATE goes out in its old 6 bytes, decoded with velocity 0.
    let dec = PlantDecoder::new(&db).unwrap();
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let o = PlantOutputs {
        rack_position_m: 0.01,
        rack_velocity_mps: 0.2,
        ..PlantOutputs::default()
    };
    let n = b.encode_outputs(&o, 0, &mut out);
    let rack = out[..n].iter().find(|f| f.id == 0x210).unwrap();
    assert_eq!(rack.dlc, 6);
    match dec.decode(rack).unwrap().msg {
        PlantMessage::RackState {
            position_m,
            velocity_mps,
            ..
        } => {
            assert!((position_m - 0.01).abs() < 5e-6);
            assert_eq!(velocity_mps, 0.0);
        }
        m => panic!("{m:?}"),
    }
}
