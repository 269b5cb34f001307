//! candump log writer and reader.

use io_can::candump::{
    parse_line, read_file, CandumpError, CandumpReader, CandumpWriter, Direction, Replay,
};
use io_can::Frame;

#[test]
fn round_trip() {
    let frames = [
        (
            1_735_270_496_916_858_000u64,
            Frame::new(0x100, &[0x11, 0x22, 0x33, 0x44]).unwrap(),
        ),
        (1_735_270_496_917_000_001, Frame::new(0x7FF, &[]).unwrap()),
        (
            5,
            Frame::new(0x200, &[0xDE, 0xAD, 0xBE, 0xEF, 0, 1, 2, 3]).unwrap(),
        ),
        (
            6_000_000_000,
            Frame::with_format(0x1234_5678, true, &[0xAB]).unwrap(),
        ),
    ];
    let mut w = CandumpWriter::new(Vec::new());
    for (t, f) in &frames {
        w.write(*t, "vcan0", f).unwrap();
    }
    w.write_dir(7_000_000, "can1", &frames[0].1, Some(Direction::Tx))
        .unwrap();
    let text = String::from_utf8(w.into_inner()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "(1735270496.916858) vcan0 100#11223344");
    assert_eq!(lines[1], "(1735270496.917000) vcan0 7FF#");
    assert_eq!(lines[2], "(0.000000) vcan0 200#DEADBEEF00010203");
    assert_eq!(lines[3], "(6.000000) vcan0 12345678#AB");
    assert_eq!(lines[4], "(0.007000) can1 100#11223344 T");

    let recs: Vec<_> = CandumpReader::new(text.as_bytes())
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(recs.len(), 5);
    for (r, (t, f)) in recs.iter().zip(&frames) {
        assert_eq!(r.frame, *f);
        assert_eq!(r.timestamp_ns, t / 1000 * 1000, "microsecond resolution");
        assert_eq!(r.iface, "vcan0");
        assert_eq!(r.direction, None);
    }
    assert_eq!(recs[4].direction, Some(Direction::Tx));

    // Through a file, as --record / --replay use it.
    let path = std::env::temp_dir().join(format!("io-can-candump-{}.log", std::process::id()));
    std::fs::write(&path, &text).unwrap();
    assert_eq!(read_file(&path).unwrap(), recs);
    std::fs::remove_file(&path).ok();
}

#[test]
fn reads_what_candump_writes() {
    // Lines as `candump -L` prints them (can-utils), including a blank line.
    let log = "(1469439874.299654) can1 104#\n\n(1735270509.245511) can0 110#44556677\n(1785099856.242430) can1 1F000004#000C000000000000\n";
    let recs: Vec<_> = CandumpReader::new(log.as_bytes())
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(recs.len(), 3);
    assert_eq!(recs[0].frame.dlc, 0);
    assert_eq!(
        recs[1].frame,
        Frame::new(0x110, &[0x44, 0x55, 0x66, 0x77]).unwrap()
    );
    assert!(recs[2].frame.extended);
    assert_eq!(recs[0].timestamp_ns, 1_469_439_874_299_654_000);
}

#[test]
fn a_bad_line_is_named() {
    let log = "(1.000000) vcan0 100#00\n(2.000000) vcan0 100#0011\n(3.000000) vcan0 100#0G\n(4.000000) vcan0 100#00\n";
    let mut r = CandumpReader::new(log.as_bytes());
    assert!(r.next_record().unwrap().is_some());
    assert!(r.next_record().unwrap().is_some());
    match r.next_record() {
        Err(CandumpError::Parse { line, reason, text }) => {
            assert_eq!(line, 3);
            assert!(reason.contains("not hex"), "{reason}");
            assert_eq!(text, "(3.000000) vcan0 100#0G");
        }
        other => panic!("{other:?}"),
    }
    let e = CandumpReader::new(log.as_bytes())
        .collect::<Result<Vec<_>, _>>()
        .unwrap_err();
    assert!(e.to_string().starts_with("candump log line 3:"), "{e}");

    for bad in [
        "1.000000) vcan0 100#00",
        "(1.000000 vcan0 100#00",
        "(1) vcan0 100#00",
        "(1.000000) vcan0",
        "(1.000000) vcan0 100",
        "(1.000000) vcan0 1000#00",
        "(1.000000) vcan0 800#00",
        "(1.000000) vcan0 100#000",
        "(1.000000) vcan0 100#001122334455667788",
        "(1.000000) vcan0 100##1001122",
        "(1.000000) vcan0 100#R",
        "(1.000000) vcan0 100#00_9",
        "(1.000000) vcan0 100#00 X",
        "(x.000000) vcan0 100#00",
    ] {
        assert!(parse_line(bad).is_err(), "accepted {bad:?}");
    }
}

#[test]
fn replay_hands_out_frames_at_recorded_timing() {
    let log = "(10.000000) vcan0 100#00\n(10.001000) vcan0 200#00\n(10.005000) vcan0 100#01\n";
    let recs = CandumpReader::new(log.as_bytes())
        .collect::<Result<Vec<_>, _>>()
        .unwrap();
    let mut r = Replay::new(recs).filter(|r| r.frame.id == 0x100);
    assert_eq!(r.due(0).map(|r| r.frame.data[0]), Some(0));
    assert!(r.due(4_999_999).is_none());
    assert_eq!(r.next_offset_ns(), Some(5_000_000));
    assert_eq!(r.due(5_000_000).map(|r| r.frame.data[0]), Some(1));
    assert!(r.is_done());
}
