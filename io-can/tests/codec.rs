//! Codec: every default signal at its limits, hand-worked Intel and Motorola bytes, DBC errors.

use io_can::codec::{ByteOrder, Database, DbcError, PackStatus, SignalDesc};
use io_can::e2e::{crc8, CRC8};
use io_can::DEFAULT_DBC;

fn db() -> Database {
    Database::parse(DEFAULT_DBC).expect("default DBC parses")
}

#[test]
fn default_dbc_has_the_documented_set() {
    let db = db();
    let ids: Vec<(&str, u32, u8, Option<f64>)> = db
        .messages
        .iter()
        .map(|m| (m.name.as_str(), m.id, m.dlc, m.cycle_time_ms))
        .collect();
    assert_eq!(
        ids,
        vec![
            ("DRIVER_TORQUE", 0x100, 4, Some(1.0)),
            ("ADAS_REQUEST", 0x110, 4, Some(10.0)),
            ("VEHICLE_SPEED", 0x120, 4, Some(10.0)),
            ("RACK_LOAD", 0x128, 4, Some(10.0)),
            ("ROAD_FRICTION", 0x130, 4, Some(10.0)),
            ("STEERING_STATE", 0x200, 6, Some(1.0)),
            ("RACK_STATE", 0x210, 8, Some(1.0)),
            ("PLANT_STATUS", 0x220, 8, Some(10.0)),
            ("PLANT_DIAG", 0x221, 8, Some(100.0)),
        ]
    );
    assert_eq!(db.bitrate, Some(1_000_000));
    assert!(db.messages.iter().all(|m| !m.extended && m.id <= 0x7FF));
    // At least one Motorola signal in the default set.
    let moto: Vec<&str> = db
        .messages
        .iter()
        .flat_map(|m| m.signals.iter())
        .filter(|(_, s)| s.order == ByteOrder::Motorola)
        .map(|(n, _)| n.as_str())
        .collect();
    assert_eq!(moto, vec!["AR_TorqueReq", "RS_Force"]);
    let t = db
        .message("DRIVER_TORQUE")
        .unwrap()
        .signal("DT_Torque")
        .unwrap();
    assert_eq!((t.len, t.signed, t.factor), (16, true, 0.001));
}

#[test]
fn every_default_signal_round_trips_at_its_limits() {
    let db = db();
    for m in &db.messages {
        for (name, s) in &m.signals {
            let tol = s.factor.abs() / 2.0 + 1e-12;
            for v in [s.min, s.max, (s.min + s.max) / 2.0] {
                let mut d = [0u8; 8];
                assert_eq!(s.encode(&mut d, v), PackStatus::Exact, "{name} = {v}");
                let back = s.decode(&d);
                assert!(back.in_range, "{name} = {v} decoded out of range: {back:?}");
                assert!(
                    (back.value - v).abs() <= tol,
                    "{name}: {v} -> {}",
                    back.value
                );
                // Nothing outside the signal's own bits was touched.
                assert_eq!(u64::from_le_bytes(d) & !s.occupancy(), 0, "{name}");
            }
            // Beyond the limits: clamped to them and flagged.
            for (v, lim) in [
                (s.max + 1000.0 * s.factor.abs() + 1.0, s.max),
                (s.min - 1000.0 * s.factor.abs() - 1.0, s.min),
            ] {
                let mut d = [0u8; 8];
                assert_eq!(s.encode(&mut d, v), PackStatus::Clamped, "{name} = {v}");
                assert!(
                    (s.decode(&d).value - lim).abs() <= tol,
                    "{name} clamps {v} to {lim}"
                );
            }
            // NaN packs as 0 (clamped into the range) and is flagged.
            let mut d = [0xFFu8; 8];
            assert_eq!(s.encode(&mut d, f64::NAN), PackStatus::NotANumber, "{name}");
            let z = 0.0f64.clamp(s.min, s.max);
            assert!((s.decode(&d).value - z).abs() <= tol, "{name} NaN -> {z}");
            for inf in [f64::INFINITY, f64::NEG_INFINITY] {
                assert_eq!(s.encode(&mut d, inf), PackStatus::Clamped, "{name} {inf}");
            }
        }
    }
}

#[test]
fn intel_bytes_by_hand() {
    let db = db();
    let t = *db
        .message("DRIVER_TORQUE")
        .unwrap()
        .signal("DT_Torque")
        .unwrap();
    // DT_Torque 16|16@1- (0.001,0): 1.234 Nm -> raw 1234 = 0x04D2, little endian from
    // bit 16 = byte 2: byte 2 = 0xD2 (low byte), byte 3 = 0x04.
    let mut d = [0u8; 8];
    t.encode(&mut d, 1.234);
    assert_eq!(d, [0, 0, 0xD2, 0x04, 0, 0, 0, 0]);
    // -1.0 Nm -> raw -1000 = 0xFC18 (two's complement, 16 bits): byte 2 = 0x18, byte 3 = 0xFC.
    t.encode(&mut d, -1.0);
    assert_eq!(d, [0, 0, 0x18, 0xFC, 0, 0, 0, 0]);
    assert_eq!(t.decode(&d).value, -1.0);

    // AR_Enable 12|1@1+: bit 12 = byte 1, bit 4 -> 0x10.
    let en = *db
        .message("ADAS_REQUEST")
        .unwrap()
        .signal("AR_Enable")
        .unwrap();
    let mut d = [0u8; 8];
    en.encode(&mut d, 1.0);
    assert_eq!(d[1], 0x10);

    // A 12-bit unsigned signal 4|12@1+ crossing a byte boundary: raw 0xABC occupies bits
    // 4..16: its low nibble 0xC in the high nibble of byte 0 (0xC0), its high byte 0xAB in
    // byte 1.
    let s = SignalDesc::intel(4, 12, false, 1.0, 0.0);
    let mut d = [0u8; 8];
    s.encode(&mut d, f64::from(0xABC));
    assert_eq!(&d[..2], &[0xC0, 0xAB]);
    assert_eq!(s.raw(&d), 0xABC);

    // 64-bit Intel, all ones.
    let s = SignalDesc::intel(0, 64, false, 1.0, 0.0);
    let mut d = [0u8; 8];
    s.encode_raw(&mut d, i128::from(u64::MAX));
    assert_eq!(d, [0xFF; 8]);
    assert_eq!(s.raw(&d), i128::from(u64::MAX));

    // Signed with factor and offset: 8|8@1- (0.5,-10): phys -20 -> raw (-20 + 10)/0.5 = -20
    // = 0xEC.
    let s = SignalDesc::new(8, 8, ByteOrder::Intel, true, 0.5, -10.0, -74.0, 53.5, 2).unwrap();
    let mut d = [0u8; 8];
    s.encode(&mut d, -20.0);
    assert_eq!(d[1], 0xEC);
    assert_eq!(s.decode(&d).value, -20.0);
}

#[test]
fn motorola_default_signals_by_hand() {
    let db = db();
    // AR_TorqueReq 23|16@0- (0.001,0): MSB = bit 23 = byte 2 bit 7, so the 16 bits are
    // bytes 2 (high) and 3 (low). 1.234 Nm -> 0x04D2: byte 2 = 0x04, byte 3 = 0xD2.
    let s = *db
        .message("ADAS_REQUEST")
        .unwrap()
        .signal("AR_TorqueReq")
        .unwrap();
    let mut d = [0u8; 8];
    s.encode(&mut d, 1.234);
    assert_eq!(d, [0, 0, 0x04, 0xD2, 0, 0, 0, 0]);
    // -1.0 -> 0xFC18: byte 2 = 0xFC, byte 3 = 0x18.
    s.encode(&mut d, -1.0);
    assert_eq!(&d[2..4], &[0xFC, 0x18]);
    assert_eq!(s.decode(&d).value, -1.0);

    // RS_Force 39|16@0- (1,0): bytes 4 (high) and 5 (low). -12345 N -> 65536 - 12345 =
    // 53191 = 0xCFC7.
    let f = *db
        .message("RACK_STATE")
        .unwrap()
        .signal("RS_Force")
        .unwrap();
    let mut d = [0u8; 8];
    f.encode(&mut d, -12345.0);
    assert_eq!(&d[4..6], &[0xCF, 0xC7]);
    assert_eq!(f.decode(&d).value, -12345.0);
}

/// A second DBC with Motorola signals that do not start at bit 7 and cross bytes.
const MOTOROLA_DBC: &str = r#"VERSION ""

NS_ :

BS_:

BU_: X

BO_ 100 MOTO: 8 X
 SG_ A : 3|12@0+ (1,0) [0|4095] "" X
 SG_ B : 23|4@0- (0.5,-1) [0|0] "" X
 SG_ C : 17|10@0+ (1,0) [0|1023] "" X
 SG_ D : 39|32@0+ (1,0) [0|4294967295] "" X

BO_ 101 MIXED: 2 X
 SG_ M : 7|8@0+ (1,0) [0|255] "" X
 SG_ I : 8|8@1+ (1,0) [0|255] "" X
"#;

#[test]
fn motorola_cases_by_hand() {
    let db = Database::parse(MOTOROLA_DBC).unwrap();
    let m = db.message("MOTO").unwrap();
    let (a, b, c, dd) = (
        *m.signal("A").unwrap(),
        *m.signal("B").unwrap(),
        *m.signal("C").unwrap(),
        *m.signal("D").unwrap(),
    );
    let mut d = [0u8; 8];
    // A 3|12@0+: MSB = byte 0 bit 3. Bits, most significant first: byte 0 bits 3..0 (4 bits),
    // then byte 1 bits 7..0 (8 bits). 0xABC: byte 0 low nibble = 0xA, byte 1 = 0xBC.
    a.encode(&mut d, f64::from(0xABC));
    // B 23|4@0- (0.5,-1): byte 2 bits 7..4. -2.0 -> raw (-2 + 1)/0.5 = -2 = 0b1110 -> 0xE0.
    b.encode(&mut d, -2.0);
    // C 17|10@0+: MSB = byte 2 bit 1: byte 2 bits 1..0, then byte 3 bits 7..0. 0x2A5 =
    // 0b10_1010_0101: byte 2 |= 0b10 (0x02), byte 3 = 0xA5.
    c.encode(&mut d, f64::from(0x2A5));
    // D 39|32@0+: bytes 4..7, most significant first.
    dd.encode(&mut d, f64::from(0x1234_5678u32));
    assert_eq!(d, [0x0A, 0xBC, 0xE2, 0xA5, 0x12, 0x34, 0x56, 0x78]);
    assert_eq!(a.raw(&d), 0xABC);
    assert_eq!(b.decode(&d).value, -2.0);
    assert_eq!(c.raw(&d), 0x2A5);
    assert_eq!(dd.raw(&d), 0x1234_5678);
    // [0|0] means "no range": B's range is the raw field's: raw -8..7 -> -5 .. 2.5.
    assert_eq!((b.min, b.max), (-5.0, 2.5));

    let x = db.message("MIXED").unwrap();
    let mut d = [0u8; 8];
    x.signal("M").unwrap().encode(&mut d, 0x12 as f64);
    x.signal("I").unwrap().encode(&mut d, 0x34 as f64);
    assert_eq!(&d[..2], &[0x12, 0x34]);
}

#[test]
fn crc_is_sae_j1850() {
    // The catalogue check value of CRC-8/SAE-J1850.
    assert_eq!(CRC8.checksum(b"123456789"), 0x4B);
    // Data id (low byte of 0x100 = 0x00) then payload bytes 1.. (byte 0 is the CRC).
    let data = [0xEE, 0x01, 0xD2, 0x04, 0, 0, 0, 0];
    assert_eq!(
        crc8(0x100, &data, 4, 0),
        CRC8.checksum(&[0x00, 0x01, 0xD2, 0x04])
    );
    // The id is part of it: the same payload under another id has another CRC.
    assert_ne!(crc8(0x100, &data, 4, 0), crc8(0x101, &data, 4, 0));
}

fn err(text: &str) -> DbcError {
    Database::parse(text).expect_err("should be rejected")
}

#[test]
fn bad_dbc_errors_name_the_line() {
    // Signal past the end of its 4-byte message.
    let bad = DEFAULT_DBC.replacen(
        " SG_ DT_Torque : 16|16@1- ",
        " SG_ DT_Torque : 24|16@1- ",
        1,
    );
    let line = bad
        .lines()
        .position(|l| l.contains("SG_ DT_Torque"))
        .unwrap()
        + 1;
    match err(&bad) {
        DbcError::Invalid {
            line: l,
            message,
            signal,
            ..
        } => {
            assert_eq!(l, Some(line));
            assert_eq!(message, "DRIVER_TORQUE");
            assert_eq!(signal.as_deref(), Some("DT_Torque"));
        }
        e => panic!("unexpected {e}"),
    }
    let text = err(&bad).to_string();
    assert!(
        text.contains(&format!("line {line}")) && text.contains("DT_Torque"),
        "{text}"
    );

    // Syntax error: a broken signal line.
    let bad = DEFAULT_DBC.replacen(" SG_ DT_Counter : 8|4@1+", " SG_ DT_Counter : 8|4@9+", 1);
    let line = bad
        .lines()
        .position(|l| l.contains("SG_ DT_Counter"))
        .unwrap()
        + 1;
    match err(&bad) {
        DbcError::Syntax { line: l, .. } => assert_eq!(l, line),
        e => panic!("unexpected {e}"),
    }

    // Overlapping signals.
    let bad = DEFAULT_DBC.replacen(" SG_ DT_Counter : 8|4@1+", " SG_ DT_Counter : 4|4@1+", 1);
    let e = err(&bad).to_string();
    assert!(e.contains("overlaps signal DT_CRC"), "{e}");

    // Message too long for classic CAN.
    let bad = DEFAULT_DBC.replacen(
        "BO_ 256 DRIVER_TORQUE: 4 SIM",
        "BO_ 256 DRIVER_TORQUE: 12 SIM",
        1,
    );
    let e = err(&bad).to_string();
    assert!(
        e.contains("DRIVER_TORQUE") && e.contains("exceeds 8"),
        "{e}"
    );

    // A missing role signal is reported by the layout, naming the message.
    let bad = DEFAULT_DBC.replace("DT_Torque", "DT_Torq");
    let db = Database::parse(&bad).unwrap();
    let e = io_can::Layout::from_db(&db).unwrap_err().to_string();
    assert!(
        e.contains("DRIVER_TORQUE") && e.contains("DT_Torque is missing"),
        "{e}"
    );

    // A unit the bridge cannot convert names the signal and its line.
    let bad = DEFAULT_DBC.replacen("[-900|900] \"deg\"", "[-900|900] \"grad\"", 1);
    let db = Database::parse(&bad).unwrap();
    let e = io_can::Layout::from_db(&db).unwrap_err().to_string();
    let line = bad.lines().position(|l| l.contains("SG_ SS_SWA ")).unwrap() + 1;
    assert!(
        e.contains("SS_SWA") && e.contains(&format!("line {line}")),
        "{e}"
    );
}
