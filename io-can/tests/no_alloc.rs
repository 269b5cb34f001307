//! The bridge's hot path (on_frame, poll, encode_outputs), the codec and the loopback
//! transport do not allocate once built.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use io_can::*;

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ARMED.try_with(|a| {
            if a.get() {
                COUNT.with(|c| c.set(c.get() + 1));
            }
        });
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = ARMED.try_with(|a| {
            if a.get() {
                COUNT.with(|c| c.set(c.get() + 1));
            }
        });
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn allocations(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    ARMED.with(|a| a.set(true));
    f();
    ARMED.with(|a| a.set(false));
    COUNT.with(|c| c.get())
}

#[test]
fn hot_path_does_not_allocate() {
    // The counter itself works.
    assert!(allocations(|| drop(std::hint::black_box(vec![1u8]))) > 0);
    let db = Database::parse(DEFAULT_DBC).unwrap();
    let mut b = Bridge::new(&db, &BridgeConfig::default()).unwrap();
    let mut enc = DriverEncoder::new(&db).unwrap();
    let dec = PlantDecoder::new(&db).unwrap();
    let (mut sim, mut plant) = loopback_pair(16);
    let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
    let o = PlantOutputs {
        swa_rad: f64::NAN,
        rack_force_n: 1e9,
        ..PlantOutputs::default()
    };
    let n = allocations(|| {
        for k in 0..2000u64 {
            let now = k * 1_000_000;
            let mut f = if k % 7 == 0 {
                enc.driver_torque_raw(30_000)
            } else {
                enc.driver_torque(1.0)
            };
            if k % 11 == 0 {
                enc.corrupt_crc(&mut f);
            }
            if k % 13 == 0 {
                f.dlc = 2;
            }
            if (500..600).contains(&k) {
                // Link lost and back.
                let _ = b.poll(now);
                continue;
            }
            sim.send_at(&f, now).unwrap();
            let _ = sim.send_at(&Frame::new(0x333, &[0; 8]).unwrap(), now);
            while let Ok(Some(rx)) = plant.try_recv() {
                let _ = b.on_frame(&rx.frame, rx.timestamp_ns);
            }
            if let Some(a) = enc.adas_request(1.0, true) {
                let _ = b.on_frame(&a, now);
            }
            let _ = b.poll(now);
            let m = b.encode_outputs(&o, now, &mut out);
            for f in &out[..m] {
                let _ = dec.decode(f);
            }
        }
    });
    assert_eq!(n, 0, "allocations in the hot path");
    let s = b.stats();
    assert!(s.crc_errors > 0 && s.dlc_errors > 0 && s.unknown_ids > 0 && s.range_errors > 0);
    assert_eq!(s.link_lost_events, 1);
}
