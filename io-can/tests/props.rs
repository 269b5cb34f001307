//! Property tests: nothing a bus can deliver makes the codec or the bridge panic.

use io_can::*;
use proptest::prelude::*;

fn db() -> Database {
    Database::parse(DEFAULT_DBC).unwrap()
}

fn any_frame() -> impl Strategy<Value = Frame> {
    let id = prop_oneof![
        // Mostly the configured ids, so that CRC/counter/DLC paths are exercised.
        prop::sample::select(vec![0x100u32, 0x110, 0x120, 0x200, 0x221]),
        0u32..=0x7FF,
        any::<u32>(),
    ];
    (id, any::<bool>(), 0u8..=15, any::<[u8; 8]>()).prop_map(|(id, extended, dlc, data)| Frame {
        id,
        extended,
        dlc,
        data,
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn decoding_arbitrary_bytes_never_panics(data in any::<[u8; 8]>()) {
        for m in &db().messages {
            for (_, s) in &m.signals {
                let d = s.decode(&data);
                prop_assert!(d.value.is_finite());
                let c = d.clamped(s);
                prop_assert!(c >= s.min && c <= s.max);
            }
        }
    }

    #[test]
    fn encoding_any_value_stays_in_range(v in prop_oneof![any::<f64>(), -1e6f64..1e6]) {
        for m in &db().messages {
            for (_, s) in &m.signals {
                let mut d = [0u8; 8];
                s.encode(&mut d, v);
                let back = s.decode(&d);
                prop_assert!(back.in_range, "{v} -> {back:?}");
                prop_assert_eq!(u64::from_le_bytes(d) & !s.occupancy(), 0);
            }
        }
    }

    #[test]
    fn arbitrary_frames_into_the_bridge_never_panic(
        frames in prop::collection::vec((any_frame(), 0u64..200_000_000), 0..200),
    ) {
        let db = db();
        let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
        let dec = PlantDecoder::new(&db).unwrap();
        let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
        let mut now = 0u64;
        for (f, dt) in frames {
            now = now.wrapping_add(dt);
            let _ = b.on_frame(&f, now);
            let i = b.poll(now);
            prop_assert!(i.driver_torque_nm.is_finite() && i.driver_torque_nm.abs() <= 25.0);
            prop_assert!(i.adas_torque_nm.is_finite());
            let n = b.encode_outputs(&PlantOutputs::default(), now, &mut out);
            for f in &out[..n] {
                prop_assert!(dec.decode(f).is_some_and(|d| d.crc_ok));
            }
            let _ = dec.decode(&f);
        }
        let s = b.stats();
        prop_assert_eq!(s.rx_frames, s.rx_accepted + s.dropped);
        prop_assert_eq!(s.dropped, s.crc_errors + s.dlc_errors + s.unknown_ids + s.repeated_frames);
    }

    #[test]
    fn random_valid_streams_with_faults_are_counted_exactly(
        ops in prop::collection::vec(0u8..5, 1..300),
    ) {
        // 0 = good frame, 1 = bad CRC, 2 = wrong DLC, 3 = unknown id, 4 = repeat last good.
        let db = db();
        let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
        let mut enc = DriverEncoder::new(&db).unwrap();
        let (mut crc, mut dlc, mut unk, mut rep) = (0u64, 0u64, 0u64, 0u64);
        let mut last_good: Option<Frame> = None;
        let mut since_good = 0u64;
        for (k, op) in ops.iter().enumerate() {
            let t = k as u64 * 1_000_000;
            // 15 lost frames in a row wrap a 4-bit counter back onto the last value, which no
            // receiver can tell from a repeat: keep runs of dropped frames shorter.
            let op = if since_good >= 14 && (*op == 1 || *op == 2) { &0 } else { op };
            match op {
                0 => {
                    let f = enc.driver_torque(1.0);
                    prop_assert!(b.on_frame(&f, t).is_some());
                    last_good = Some(f);
                    since_good = 0;
                }
                1 => {
                    let mut f = enc.driver_torque(1.0);
                    enc.corrupt_crc(&mut f);
                    prop_assert!(b.on_frame(&f, t).is_none());
                    crc += 1;
                    since_good += 1;
                }
                2 => {
                    let mut f = enc.driver_torque(1.0);
                    f.dlc = 2;
                    prop_assert!(b.on_frame(&f, t).is_none());
                    dlc += 1;
                    since_good += 1;
                }
                3 => {
                    prop_assert!(b.on_frame(&Frame::new(0x333, &[0; 8]).unwrap(), t).is_none());
                    unk += 1;
                }
                _ => {
                    if let Some(f) = last_good {
                        // A repeat is detected while the counter has not wrapped back.
                        if since_good == 0 {
                            prop_assert!(b.on_frame(&f, t).is_none());
                            rep += 1;
                        }
                    }
                }
            }
        }
        let s = b.stats();
        prop_assert_eq!((s.crc_errors, s.dlc_errors, s.unknown_ids, s.repeated_frames), (crc, dlc, unk, rep));
    }
}
