use super::*;

const MS: u64 = 1_000_000;

/// Runs `eps` for `ms` milliseconds at 1 kHz with a request every 10 ms from `ecu`, and the
/// plant state `plant`; `req(t_ms)` gives (units, active). Returns the last applied Nm.
fn run(
    eps: &mut CarEps,
    ecu: &mut RequestEncoder,
    t0_ms: u64,
    ms: u64,
    plant: EpsInputs,
    req: impl Fn(u64) -> (f64, bool),
) -> f64 {
    let mut out = [Frame::default(); 8];
    let mut nm = 0.0;
    for t in t0_ms..t0_ms + ms {
        if t % 10 == 0 {
            let (u, a) = req(t);
            eps.on_frame(&ecu.encode(u, a), t * MS).unwrap();
        }
        nm = eps.torque_request(t * MS).0;
        eps.encode_outputs(&plant, t * MS, &mut out);
    }
    nm
}

fn toyota() -> (CarEps, RequestEncoder) {
    (
        CarEps::new(&toyota::TSS2).unwrap(),
        RequestEncoder::new(&toyota::TSS2).unwrap(),
    )
}

#[test]
fn toyota_checksum_is_the_byte_sum_of_length_address_and_data() {
    // 0x2E4, 5 bytes: 5 + 0x02 + 0xE4 + (0x81 + 0x05 + 0xDC + 0x00) = 0x24D -> 0x4D
    let f = Frame::new(0x2E4, &[0x81, 0x05, 0xDC, 0x00, 0x00]).unwrap();
    assert_eq!(Checksum::ToyotaSum.compute(&f), 0x4D);
    // Hyundai LKAS11: bytes 0..=5 and 7 (byte 6 is the checksum itself)
    let f = Frame::new(0x340, &[1, 2, 3, 4, 5, 6, 0xEE, 8]).unwrap();
    assert_eq!(Checksum::HyundaiLkasSum.compute(&f), 29);
}

#[test]
fn the_request_ramps_at_the_eps_slew_and_is_clamped_to_its_maximum() {
    let (mut eps, mut ecu) = toyota();
    let nm = run(&mut eps, &mut ecu, 0, 500, EpsInputs::default(), |_| {
        (3000.0, true)
    });
    assert_eq!(eps.state(), EpsState::Active);
    // 1800 units/s for the 0.499 s after the first frame
    assert!((nm - 0.499 * 3.6).abs() < 1e-9, "{nm}");
    let nm = run(&mut eps, &mut ecu, 500, 1500, EpsInputs::default(), |_| {
        (3000.0, true)
    });
    assert!((nm - 3.0).abs() < 1e-9, "clamped to STEER_MAX: {nm}");
    let nm = run(&mut eps, &mut ecu, 2000, 2000, EpsInputs::default(), |_| {
        (0.0, false)
    });
    assert_eq!((nm, eps.state()), (0.0, EpsState::Ready));
}

#[test]
fn a_high_steering_rate_faults_after_18_frames_unless_the_request_bit_is_cut() {
    let fast = EpsInputs {
        swa_rate_rad_s: 120f64.to_radians(),
        ..EpsInputs::default()
    };
    // opendbc's workaround: the request bit cut every 18th frame
    let (mut eps, mut ecu) = toyota();
    run(&mut eps, &mut ecu, 0, 2000, fast, |t| {
        (500.0, (t / 10) % 18 != 17)
    });
    assert_ne!(eps.state(), EpsState::TemporaryFault);
    assert_eq!(eps.stats().temporary_faults, 0);
    // held for 19 frames: temporary fault, state code 9 in EPS_STATUS
    let (mut eps, mut ecu) = toyota();
    run(&mut eps, &mut ecu, 0, 200, fast, |_| (500.0, true));
    assert_eq!(eps.state(), EpsState::TemporaryFault);
    assert_eq!(eps.fault_cause(), Some(FaultCause::Motion));
    let mut out = [Frame::default(); 8];
    let n = eps.encode_outputs(&fast, 10_000 * MS, &mut out);
    let status = out[..n]
        .iter()
        .find(|f| f.id == 0x262)
        .expect("EPS_STATUS due");
    assert_eq!(status.data[3] >> 1, 9, "LKA_STATE: bits 31..25");
    // it holds 1 s, then clears at an inactive request
    run(&mut eps, &mut ecu, 200, 1200, fast, |_| (0.0, false));
    assert_eq!(eps.state(), EpsState::Ready);
}

#[test]
fn checksum_counter_and_dropout_errors_fault_an_active_request() {
    let still = EpsInputs::default();
    let (mut eps, mut ecu) = toyota();
    run(&mut eps, &mut ecu, 0, 100, still, |_| (300.0, true));
    let mut bad = ecu.encode(300.0, true);
    bad.data[4] ^= 1;
    assert_eq!(eps.on_frame(&bad, 100 * MS), Err(RequestReject::Checksum));
    assert_eq!(eps.fault_cause(), Some(FaultCause::Checksum));

    let (mut eps, mut ecu) = toyota();
    run(&mut eps, &mut ecu, 0, 100, still, |_| (300.0, true));
    ecu.skip(2);
    run(&mut eps, &mut ecu, 100, 10, still, |_| (300.0, true));
    assert_eq!(eps.fault_cause(), Some(FaultCause::Counter));

    let (mut eps, mut ecu) = toyota();
    run(&mut eps, &mut ecu, 0, 100, still, |_| (300.0, true));
    for t in 100..200 {
        eps.torque_request(t * MS);
    }
    assert_eq!(eps.fault_cause(), Some(FaultCause::Dropout));
    assert_eq!(eps.state(), EpsState::TemporaryFault);
    // faulted: the applied torque ramps out
    let nm = run(&mut eps, &mut ecu, 200, 500, still, |_| (300.0, true));
    assert_eq!(nm, 0.0);
}

#[test]
fn driver_torque_sets_the_override_bit_and_a_long_hard_hold_faults_permanently() {
    let (mut eps, mut ecu) = toyota();
    let hard = EpsInputs {
        driver_torque_nm: 6.0,
        ..EpsInputs::default()
    };
    run(&mut eps, &mut ecu, 0, 200, hard, |_| (100.0, true));
    let mut out = [Frame::default(); 8];
    let n = eps.encode_outputs(&hard, 10_000 * MS, &mut out);
    let sensor = out[..n].iter().find(|f| f.id == 0x260).unwrap();
    assert_eq!(sensor.data[0] & 1, 1, "STEER_OVERRIDE");
    assert_eq!(i16::from_be_bytes([sensor.data[1], sensor.data[2]]), 600);
    assert_eq!(eps.state(), EpsState::Active, "50 frames allowed");
    run(&mut eps, &mut ecu, 200, 400, hard, |_| (100.0, true));
    assert_eq!(eps.state(), EpsState::PermanentFault);
    run(&mut eps, &mut ecu, 600, 3000, EpsInputs::default(), |_| {
        (0.0, false)
    });
    assert_eq!(eps.state(), EpsState::PermanentFault, "until restart");
}

#[test]
fn toyota_angle_fields_carry_the_angle_at_their_resolution() {
    let (mut eps, _) = toyota();
    let mut out = [Frame::default(); 8];
    for deg in [-123.45f64, -0.8, 0.0, 0.74, 10.0, 433.3] {
        let plant = EpsInputs {
            swa_rad: deg.to_radians(),
            swa_rate_rad_s: -(37f64.to_radians()),
            ..EpsInputs::default()
        };
        let mut eps2 = eps.clone();
        let n = eps2.encode_outputs(&plant, 0, &mut out);
        let a = out[..n].iter().find(|f| f.id == 0x25).unwrap();
        let c = eps.outputs[1].unwrap();
        let coarse = c.sigs[0].1.unwrap().decode(&a.data).value;
        let rate = c.sigs[1].1.unwrap().decode(&a.data).value;
        let frac = c.sigs[2].1.unwrap().decode(&a.data).value;
        assert!(
            (coarse + frac - deg).abs() <= 0.05 + 1e-9,
            "{deg}: {coarse} + {frac}"
        );
        assert_eq!(rate, -37.0);
        let t = out[..n].iter().find(|f| f.id == 0x260).unwrap();
        let precise = f64::from(i16::from_be_bytes([t.data[3], t.data[4]])) * 0.0573;
        assert!(
            (precise - deg).abs() <= 0.0573 / 2.0 + 1e-9,
            "{deg}: {precise}"
        );
        assert_eq!(t.data[7], Checksum::ToyotaSum.compute(t));
    }
    eps.encode_outputs(&EpsInputs::default(), 0, &mut out);
}

#[test]
fn outputs_go_out_at_the_profile_rates() {
    for p in PROFILES {
        let mut eps = CarEps::new(p).unwrap();
        let mut out = [Frame::default(); 8];
        let mut counts = [0u32; MAX_PROFILE_OUTPUTS];
        for t in 0..1000u64 {
            let n = eps.encode_outputs(&EpsInputs::default(), t * MS, &mut out);
            for f in &out[..n] {
                let i = p.outputs.iter().position(|m| m.id == f.id).unwrap();
                counts[i] += 1;
            }
        }
        for (m, c) in p.outputs.iter().zip(counts) {
            let want = 1000.0 / m.period_ms;
            assert!(
                (f64::from(c) - want).abs() <= 1.0,
                "{} {}: {c} in 1 s",
                p.name,
                m.name
            );
        }
    }
}

#[test]
fn hyundai_reports_its_state_as_flags() {
    let mut eps = CarEps::new(&hyundai::CLASSIC).unwrap();
    let mut ecu = RequestEncoder::new(&hyundai::CLASSIC).unwrap();
    let far = EpsInputs {
        swa_rad: 95f64.to_radians(),
        ..EpsInputs::default()
    };
    let nm = run(&mut eps, &mut ecu, 0, 1000, EpsInputs::default(), |_| {
        (384.0, true)
    });
    assert!((nm - 3.0).abs() < 1e-9, "{nm}");
    let mut out = [Frame::default(); 8];
    let n = eps.encode_outputs(&far, 10_000 * MS, &mut out);
    let mdps12 = out[..n].iter().find(|f| f.id == 0x251).unwrap();
    assert_eq!((mdps12.data[1] >> 5) & 1, 1, "CF_Mdps_ToiActive");
    // above 90 deg for more than 100 frames: temporary fault, CF_Mdps_ToiFlt
    run(&mut eps, &mut ecu, 1000, 1100, far, |_| (384.0, true));
    assert_eq!(eps.fault_cause(), Some(FaultCause::Motion));
    let n = eps.encode_outputs(&far, 20_000 * MS, &mut out);
    let mdps12 = out[..n].iter().find(|f| f.id == 0x251).unwrap();
    assert_eq!(
        (mdps12.data[1] >> 5) & 3,
        0b10,
        "ToiFlt set, ToiActive clear"
    );
}

/// The ECU's reader against the EPS's own frames: every frame valid, the applied torque and
/// the state read back as sent; a checksum error in a request shows as the temporary fault.
#[test]
fn the_ecu_reads_back_the_eps_frames_of_either_profile() {
    for p in PROFILES {
        let mut eps = CarEps::new(p).unwrap();
        let mut ecu = RequestEncoder::new(p).unwrap();
        let mut reader = EpsReader::new(p).unwrap();
        let mut out = [Frame::default(); 8];
        let plant = EpsInputs {
            swa_rad: 12.3f64.to_radians(),
            swa_rate_rad_s: 0.1,
            driver_torque_nm: 0.4,
        };
        let mut applied = 0.0;
        for t in 0..3000u64 {
            if t % 10 == 0 {
                eps.on_frame(&ecu.encode_nm(1.5, true), t * MS).unwrap();
            }
            applied = eps.torque_request(t * MS).0;
            let n = eps.encode_outputs(&plant, t * MS, &mut out);
            for f in &out[..n] {
                assert!(reader.on_frame(f), "{}: 0x{:X} not read", p.name, f.id);
            }
        }
        let r = *reader.report();
        assert!(
            (applied - 1.5).abs() < p.behaviour.request_nm_per_unit,
            "{applied}"
        );
        assert_eq!(
            (r.dlc_errors, r.checksum_errors, r.counter_errors),
            (0, 0, 0),
            "{}",
            p.name
        );
        // The EPS-torque field's step, in Nm.
        let step = p
            .outputs
            .iter()
            .flat_map(|m| m.signals)
            .find(|s| s.role == Role::EpsTorque)
            .map(|s| s.factor / p.behaviour.eps_units_per_nm)
            .unwrap();
        assert!((r.eps_torque_nm - 1.5).abs() <= step, "{}: {r:?}", p.name);
        assert!((r.angle_deg - 12.3).abs() <= 0.1, "{}: {r:?}", p.name);
        // A range starts at the first value, not at 0 (every angle here was 12.3 deg).
        assert!((r.angle_min_deg - 12.3).abs() <= 0.1, "{}: {r:?}", p.name);
        assert!((r.angle_max_deg - 12.3).abs() <= 0.1, "{}: {r:?}", p.name);
        assert!(
            (r.driver_torque_nm - 0.4).abs() <= 0.011,
            "{}: {r:?}",
            p.name
        );
        assert_eq!(r.state, Some(EpsState::Active), "{}", p.name);
        assert!(!r.driver_override);
        assert_eq!(r.frames, r.per_message.iter().sum::<u64>());
        // A request with a broken checksum: the EPS faults, the reader sees it.
        let mut bad = ecu.encode_nm(1.5, true);
        let sum = p.request.signals.iter().find(|s| s.role == Role::Checksum);
        bad.data[usize::from(sum.unwrap().start_bit / 8)] ^= 0x5A;
        assert!(eps.on_frame(&bad, 3000 * MS).is_err());
        let n = eps.encode_outputs(&plant, 3100 * MS, &mut out);
        for f in &out[..n] {
            reader.on_frame(f);
        }
        assert_eq!(
            reader.report().state,
            Some(EpsState::TemporaryFault),
            "{}",
            p.name
        );
        // A frame of another id is not the EPS's.
        assert!(!reader.on_frame(&Frame::new(0x123, &[0; 8]).unwrap()));
    }
}

#[test]
fn a_corrupted_request_checksum_is_rejected_by_each_profiles_eps_and_counted() {
    for p in PROFILES {
        let mut eps = CarEps::new(p).unwrap();
        let mut ecu = RequestEncoder::new(p).unwrap();
        let still = EpsInputs::default();
        run(&mut eps, &mut ecu, 0, 100, still, |_| (100.0, true));
        assert_eq!(eps.state(), EpsState::Active, "{}", p.name);
        let mut f = ecu.encode(100.0, true);
        assert!(ecu.corrupt_checksum(&mut f), "{}", p.name);
        assert_eq!(
            eps.on_frame(&f, 100 * MS),
            Err(RequestReject::Checksum),
            "{}",
            p.name
        );
        let s = eps.summary();
        assert_eq!(
            (s.stats.checksum_errors, s.stats.temporary_faults, s.state),
            (1, 1, EpsState::TemporaryFault),
            "{}",
            p.name
        );
        assert_eq!(s.last_fault, Some(FaultCause::Checksum));
        // The next good frame follows a lost counter value: one counter error too, no second
        // fault (the EPS is already faulted).
        run(&mut eps, &mut ecu, 101, 10, still, |_| (0.0, false));
        assert_eq!(eps.summary().stats.counter_errors, 1, "{}", p.name);
        let mut by_cause = [0; FaultCause::ALL.len()];
        by_cause[FaultCause::Checksum.index()] = 1;
        assert_eq!(eps.summary().stats.faults_by_cause, by_cause, "{}", p.name);
        assert!(eps.summary().text().contains("checksum errors 1"));
    }
}
