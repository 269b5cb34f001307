//! Bridge: validation and counting of each error kind, link-lost, output rates, bus load.

use std::time::Duration;

use io_can::bridge::fault;
use io_can::sim::{Decoded, PlantMessage};
use io_can::*;

const MS: u64 = 1_000_000;

fn setup() -> (Bridge, DriverEncoder, PlantDecoder) {
    let db = Database::parse(DEFAULT_DBC).unwrap();
    (
        Bridge::new(&db, &BridgeConfig::default()).unwrap(),
        DriverEncoder::new(&db).unwrap(),
        PlantDecoder::new(&db).unwrap(),
    )
}

#[test]
fn valid_frames_update_the_inputs() {
    let (mut b, mut enc, _) = setup();
    let f = enc.driver_torque(2.5);
    assert_eq!(f.id, 0x100);
    assert_eq!(
        b.on_frame(&f, 0),
        Some(InboundUpdate::DriverTorque { torque_nm: 2.5 })
    );
    let a = enc.adas_request(1.5, true).unwrap();
    assert_eq!(
        b.on_frame(&a, MS),
        Some(InboundUpdate::AdasRequest {
            torque_nm: 1.5,
            enabled: true
        })
    );
    let s = enc.vehicle_speed(Some(20.0)).unwrap();
    match b.on_frame(&s, MS) {
        Some(InboundUpdate::VehicleSpeed { speed_mps: Some(v) }) => {
            // 20 m/s = 72 km/h, 0.01 km/h resolution.
            assert!((v - 20.0).abs() < 0.01 / 3.6, "{v}")
        }
        u => panic!("{u:?}"),
    }
    let i = b.poll(2 * MS);
    assert_eq!(i.driver_torque_nm, 2.5);
    assert_eq!((i.adas_torque_nm, i.adas_enabled), (1.5, true));
    assert!(i.speed_override_mps.is_some());
    assert!(!i.link_lost);
    assert_eq!(i.can_faults, 0);
    assert_eq!(b.stats().rx_accepted, 3);
    assert_eq!(b.last_driver_rx_ns(), Some(0));

    // Invalid speed: no override.
    let s = enc.vehicle_speed(None).unwrap();
    assert_eq!(
        b.on_frame(&s, 3 * MS),
        Some(InboundUpdate::VehicleSpeed { speed_mps: None })
    );
    assert_eq!(b.poll(3 * MS).speed_override_mps, None);
}

#[test]
fn each_error_kind_is_counted_and_flagged() {
    let (mut b, mut enc, _) = setup();
    let mut t = 0;
    let mut step = || {
        t += MS;
        t
    };
    assert!(b.on_frame(&enc.driver_torque(1.0), step()).is_some());

    // CRC.
    let mut f = enc.driver_torque(1.0);
    enc.corrupt_crc(&mut f);
    assert_eq!(b.on_frame_verdict(&f, step()), Err(Reject::Crc));
    assert_eq!(b.stats().crc_errors, 1);
    assert_ne!(b.can_faults() & fault::CRC_ERROR, 0);

    // Repeated counter: the same frame again is dropped.
    let f = enc.driver_torque(1.0);
    assert!(b.on_frame(&f, step()).is_some());
    assert_eq!(b.on_frame_verdict(&f, step()), Err(Reject::RepeatedCounter));
    assert_eq!(b.stats().repeated_frames, 1);

    // The frame after the bad-CRC one shows a jump of 2 (the dropped frame is missing):
    // one counter error, one lost frame, as well as the repeated counter.
    assert_eq!(b.stats().counter_errors, 2);
    assert_eq!(b.stats().lost_frames, 1);

    // Counter jump: accepted, counted, lost frames noted.
    enc.skip_driver_counter(3);
    assert!(b.on_frame(&enc.driver_torque(1.0), step()).is_some());
    assert_eq!(b.stats().counter_errors, 3);
    assert_eq!(b.stats().lost_frames, 4);

    // DLC.
    let mut f = enc.driver_torque(1.0);
    f.dlc = 3;
    assert_eq!(b.on_frame_verdict(&f, step()), Err(Reject::Dlc));
    let mut f = enc.driver_torque(1.0);
    f.dlc = 8;
    assert_eq!(b.on_frame_verdict(&f, step()), Err(Reject::Dlc));
    assert_eq!(b.stats().dlc_errors, 2);

    // Unknown id, extended version of a known id, and our own output id.
    for f in [
        Frame::new(0x7FF, &[0; 8]).unwrap(),
        Frame::with_format(0x100, true, &[0; 4]).unwrap(),
        Frame::new(0x200, &[0; 6]).unwrap(),
    ] {
        assert_eq!(b.on_frame_verdict(&f, step()), Err(Reject::UnknownId));
    }
    assert_eq!(b.stats().unknown_ids, 3);

    // Out of range: 30 Nm is beyond DT_Torque's [-25|25]: clamped, counted, accepted.
    let f = enc.driver_torque_raw(30_000);
    assert_eq!(
        b.on_frame(&f, step()),
        Some(InboundUpdate::DriverTorque { torque_nm: 25.0 })
    );
    let f = enc.driver_torque_raw(-32_768);
    assert_eq!(
        b.on_frame(&f, step()),
        Some(InboundUpdate::DriverTorque { torque_nm: -25.0 })
    );
    assert_eq!(b.stats().range_errors, 2);
    // The two wrong-DLC frames used up counter values: the first range frame after them
    // shows a jump (counter error 4, 2 more frames lost).
    assert_eq!(b.stats().counter_errors, 4);
    assert_eq!(b.stats().lost_frames, 6);

    let s = *b.stats();
    assert_eq!(s.dropped, 1 + 1 + 2 + 3);
    assert_eq!(s.rx_frames, s.rx_accepted + s.dropped);
    let want = fault::CRC_ERROR
        | fault::COUNTER_ERROR
        | fault::DLC_ERROR
        | fault::UNKNOWN_ID
        | fault::RANGE_ERROR;
    assert_eq!(b.can_faults(), want);

    // PLANT_STATUS reports the events once, PLANT_DIAG carries the counters.
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let n = b.encode_outputs(&PlantOutputs::default(), step(), &mut out);
    assert_eq!(n, 4);
    let dec = PlantDecoder::new(&Database::parse(DEFAULT_DBC).unwrap()).unwrap();
    let msgs: Vec<Decoded> = out[..n].iter().map(|f| dec.decode(f).unwrap()).collect();
    assert!(msgs.iter().all(|m| m.crc_ok));
    match msgs[2].msg {
        PlantMessage::PlantStatus { can_faults, .. } => assert_eq!(can_faults, want),
        ref m => panic!("{m:?}"),
    }
    match msgs[3].msg {
        PlantMessage::PlantDiag {
            crc_errors,
            counter_errors,
            dlc_errors,
            unknown_ids,
            range_errors,
            dropped,
            link_lost,
        } => assert_eq!(
            (
                crc_errors,
                counter_errors,
                dlc_errors,
                unknown_ids,
                range_errors,
                dropped,
                link_lost
            ),
            (1, 4, 2, 3, 2, 7, 0)
        ),
        ref m => panic!("{m:?}"),
    }
    assert_eq!(b.can_faults(), 0, "events clear once reported");
}

#[test]
fn link_lost_after_the_timeout_fades_and_clears() {
    let (mut b, mut enc, _) = setup();
    b.on_frame(&enc.driver_torque(10.0), 0);
    let i = b.poll(50 * MS);
    assert!(!i.link_lost, "exactly at the timeout: not yet");
    assert_eq!(i.driver_torque_nm, 10.0);
    let i = b.poll(51 * MS);
    assert!(i.link_lost);
    assert_ne!(i.can_faults & fault::LINK_LOST, 0);
    // 1 ms into a 100 ms fade.
    assert!(
        (i.driver_torque_nm - 9.9).abs() < 1e-9,
        "{}",
        i.driver_torque_nm
    );
    let i = b.poll(100 * MS);
    assert!((i.driver_torque_nm - 5.0).abs() < 1e-9);
    assert_eq!(b.poll(150 * MS).driver_torque_nm, 0.0);
    assert_eq!(b.poll(500 * MS).driver_torque_nm, 0.0);
    assert_eq!(b.stats().link_lost_events, 1);

    // Frames return, with any counter: no counter error, link-lost clears at once.
    enc.skip_driver_counter(7);
    assert!(b.on_frame(&enc.driver_torque(-3.0), 600 * MS).is_some());
    let i = b.poll(600 * MS);
    assert!(!i.link_lost);
    assert_eq!(i.can_faults & fault::LINK_LOST, 0);
    assert_eq!(i.driver_torque_nm, -3.0);
    assert_eq!(b.stats().counter_errors, 0);

    // Never any frame: link-lost 50 ms after start, torque 0.
    let (mut b, _, _) = setup();
    assert!(!b.poll(1000 * MS).link_lost);
    assert!(b.poll(1051 * MS).link_lost);
    assert_eq!(b.poll(1051 * MS).driver_torque_nm, 0.0);
}

#[test]
fn stale_adas_and_speed_are_ignored() {
    let (mut b, mut enc, _) = setup();
    b.on_frame(&enc.adas_request(2.0, true).unwrap(), 0);
    b.on_frame(&enc.vehicle_speed(Some(10.0)).unwrap(), 0);
    assert!(b.poll(100 * MS).adas_enabled);
    let i = b.poll(101 * MS);
    assert!(!i.adas_enabled);
    assert_eq!(i.adas_torque_nm, 0.0);
    assert_eq!(i.speed_override_mps, None);
    assert_ne!(i.can_faults & fault::ADAS_STALE, 0);
    assert_ne!(i.can_faults & fault::SPEED_STALE, 0);
    b.on_frame(&enc.adas_request(2.0, true).unwrap(), 102 * MS);
    let i = b.poll(102 * MS);
    assert!(i.adas_enabled);
    assert_eq!(i.can_faults & fault::ADAS_STALE, 0);
}

#[test]
fn outputs_at_their_rates_with_counters_and_crcs() {
    let (mut b, _, dec) = setup();
    let o = PlantOutputs {
        swa_rad: 0.5,
        swa_rate_rad_s: -1.0,
        rack_position_m: 0.012,
        rack_force_n: -4321.0,
        rack_velocity_mps: -0.0345,
        macro_step: 37,
        mode: 1,
        plant_faults: 0x0102,
        overruns: 70_000,
    };
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let mut counts = [0u32; 4];
    let mut last_counter = [None::<u8>; 4];
    // 1 kHz ticks with +-0.3 ms jitter for 1 s.
    for k in 0..1000u64 {
        let jitter = [0i64, 300_000, -300_000, 100_000][(k % 4) as usize];
        let now = (k * MS) as i64 + jitter + 10 * MS as i64;
        let n = b.encode_outputs(&o, now as u64, &mut out);
        for f in &out[..n] {
            let d = dec.decode(f).expect("a plant frame");
            assert!(d.crc_ok);
            let i = match d.msg {
                PlantMessage::SteeringState {
                    swa_rad,
                    swa_rate_rad_s,
                } => {
                    assert!((swa_rad - 0.5).abs() < 0.05f64.to_radians());
                    assert!((swa_rate_rad_s + 1.0).abs() < 0.1f64.to_radians());
                    0
                }
                PlantMessage::RackState {
                    position_m,
                    force_n,
                    velocity_mps,
                    macro_step,
                } => {
                    // Modulo its 4 bits.
                    assert_eq!(macro_step, Some(37 % 16));
                    assert!((position_m - 0.012).abs() <= 2.5e-6);
                    assert_eq!(force_n, -4321.0);
                    // 0.1 mm/s per bit.
                    assert!((velocity_mps + 0.0345).abs() <= 0.5e-4, "{velocity_mps}");
                    1
                }
                PlantMessage::PlantStatus {
                    mode,
                    plant_faults,
                    overruns,
                    can_faults,
                } => {
                    assert_eq!(
                        (mode, plant_faults, overruns),
                        (1, 0x0102, (70_000 % 65_536) as u16)
                    );
                    // Only link-lost (no frames at all).
                    assert_eq!(can_faults & !fault::LINK_LOST, 0);
                    2
                }
                PlantMessage::PlantDiag { .. } => 3,
            };
            let c = d.counter.unwrap();
            if let Some(l) = last_counter[i] {
                assert_eq!(c, (l + 1) % 16, "alive counter of output {i}");
            }
            last_counter[i] = Some(c);
            counts[i] += 1;
        }
        b.poll(now as u64);
    }
    assert_eq!(counts, [1000, 1000, 100, 10]);
    assert_eq!(b.stats().tx_frames, 2110);
}

#[test]
fn nan_and_out_of_range_outputs_are_clamped_and_flagged() {
    let (mut b, _, dec) = setup();
    let o = PlantOutputs {
        swa_rad: f64::NAN,
        rack_force_n: 1e9,
        ..PlantOutputs::default()
    };
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let n = b.encode_outputs(&o, 0, &mut out);
    let d: Vec<_> = out[..n]
        .iter()
        .map(|f| dec.decode(f).unwrap().msg)
        .collect();
    assert_eq!(
        d[0],
        PlantMessage::SteeringState {
            swa_rad: 0.0,
            swa_rate_rad_s: 0.0
        }
    );
    assert_eq!(
        d[1],
        PlantMessage::RackState {
            position_m: 0.0,
            force_n: 20_000.0,
            velocity_mps: 0.0,
            macro_step: Some(0)
        }
    );
    match d[2] {
        PlantMessage::PlantStatus { can_faults, .. } => {
            assert_ne!(can_faults & fault::OUTPUT_CLAMPED, 0)
        }
        ref m => panic!("{m:?}"),
    }
    assert_eq!((b.stats().out_nan, b.stats().out_clamped), (1, 1));
}

#[test]
fn a_small_output_buffer_keeps_frames_due() {
    let (mut b, _, _) = setup();
    let mut out = [Frame::default(); 1];
    let o = PlantOutputs::default();
    let ids: Vec<u32> = (0..4)
        .map(|_| {
            assert_eq!(b.encode_outputs(&o, 0, &mut out), 1);
            out[0].id
        })
        .collect();
    // Each call sends the highest-priority due frame; STEERING_STATE is due again only after
    // half a period.
    assert_eq!(ids, vec![0x200, 0x210, 0x220, 0x221]);
    assert_eq!(
        b.inbound_ids().map(|i| i.map(|(id, _)| id)),
        [
            Some(0x100),
            Some(0x110),
            Some(0x120),
            Some(0x128),
            Some(0x130)
        ]
    );
}

#[test]
fn bus_load_is_reported_and_limited() {
    let db = Database::parse(DEFAULT_DBC).unwrap();
    let b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    let l = b.bus_load();
    assert_eq!(l.bitrate, 1_000_000);
    // 1 kHz DRIVER_TORQUE (4 bytes: 95 bits), STEERING_STATE (6 bytes: 115 bits) and
    // RACK_STATE (8 bytes: 135 bits), 100 Hz ADAS/SPEED/RACK_LOAD/ROAD_FRICTION (95) and
    // PLANT_STATUS (135), 10 Hz PLANT_DIAG (135).
    let want = (95.0 + 115.0 + 135.0) / 1e3 + (4.0 * 95.0 + 135.0) / 1e4 + 135.0 / 1e5;
    assert!((l.total - want).abs() < 1e-9, "{} vs {want}", l.total);

    assert_eq!(worst_case_frame_bits(8, false), 135);
    assert_eq!(worst_case_frame_bits(8, true), 160);
    assert_eq!(worst_case_frame_bits(0, false), 55);

    // 4 kHz STEERING_STATE and RACK_STATE push it past 80 %.
    let cfg = BridgeConfig {
        periods: vec![
            ("STEERING_STATE".into(), Duration::from_micros(250)),
            ("RACK_STATE".into(), Duration::from_micros(250)),
        ],
        ..BridgeConfig::default()
    };
    let e = Bridge::new(&db, &cfg).unwrap_err();
    assert!(matches!(e, BridgeError::BusLoad { .. }), "{e}");
    assert!(e.to_string().contains("exceeds the 80 % limit"), "{e}");
    // At 500 kbit/s the default set is over 70 %: allowed; at 250 kbit/s refused.
    let cfg = BridgeConfig {
        bitrate: Some(500_000),
        ..BridgeConfig::default()
    };
    assert!(Bridge::new(&db, &cfg).is_ok());
    let cfg = BridgeConfig {
        bitrate: Some(250_000),
        ..BridgeConfig::default()
    };
    assert!(Bridge::new(&db, &cfg).is_err());
    // A period for a message that does not exist is an error, not ignored.
    let cfg = BridgeConfig {
        periods: vec![("NOPE".into(), Duration::from_millis(1))],
        ..BridgeConfig::default()
    };
    assert!(Bridge::new(&db, &cfg)
        .unwrap_err()
        .to_string()
        .contains("NOPE"));
}

#[test]
fn loopback_transport_carries_frames_both_ways() {
    let (mut a, mut b) = loopback_pair(4);
    let f = Frame::new(0x100, &[1, 2, 3, 4]).unwrap();
    a.send(&f).unwrap();
    a.send_at(&f, 42).unwrap();
    let r = b.try_recv().unwrap().unwrap();
    assert_eq!(r.frame, f);
    assert!(r.timestamp_ns > 0);
    assert_eq!(
        b.recv_timeout(Duration::from_millis(1))
            .unwrap()
            .unwrap()
            .timestamp_ns,
        42
    );
    assert_eq!(b.try_recv().unwrap(), None);
    assert_eq!(b.recv_timeout(Duration::from_millis(5)).unwrap(), None);
    b.send(&f).unwrap();
    assert_eq!(a.try_recv().unwrap().unwrap().frame, f);
    for _ in 0..4 {
        a.send(&f).unwrap();
    }
    assert!(matches!(a.send(&f), Err(TransportError::QueueFull)));
    // A blocked receiver wakes when the peer sends from another thread.
    let (mut a, mut b) = loopback_pair(4);
    let t = std::thread::spawn(move || {
        b.recv_timeout(Duration::from_secs(5))
            .unwrap()
            .unwrap()
            .frame
    });
    std::thread::sleep(Duration::from_millis(20));
    a.send(&f).unwrap();
    assert_eq!(t.join().unwrap(), f);
    drop(a);
}

#[test]
fn bridge_over_loopback() {
    let db = Database::parse(DEFAULT_DBC).unwrap();
    let mut bridge = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    let mut enc = DriverEncoder::new(&db).unwrap();
    let (mut sim, mut plant) = loopback_pair(64);
    for k in 0..10 {
        sim.send_at(&enc.driver_torque(f64::from(k)), k as u64 * MS)
            .unwrap();
    }
    while let Some(rx) = plant.try_recv().unwrap() {
        bridge.on_frame(&rx.frame, rx.timestamp_ns);
    }
    assert_eq!(bridge.poll(10 * MS).driver_torque_nm, 9.0);
    assert_eq!(bridge.stats().rx_accepted, 10);
    assert_eq!(bridge.stats().counter_errors, 0);
}
