//! End-to-end protection: alive counter and CRC8.
//!
//! Scheme (modelled on AUTOSAR E2E profile 1, not bit-exact with it):
//! * CRC: CRC-8/SAE-J1850 (polynomial 0x1D, initial value 0xFF, no reflection, final XOR
//!   0xFF; check value 0x4B over "123456789"). It is computed over the *data id* (the low
//!   byte of the CAN identifier) followed by every payload byte of the message (its DBC
//!   size) except the CRC byte itself, in byte order. Including the data id means a frame
//!   that arrives under the wrong identifier fails its CRC.
//! * Alive counter: a 4-bit (in general `len`-bit) counter incremented by one per frame,
//!   wrapping to 0. The receiver accepts `last + 1`; a repeated value is a stale frame and
//!   is dropped; a larger step means frames were lost: the frame is accepted and the gap
//!   counted.
//!
//! A message is protected when its DBC has a signal ending in `_CRC` (8 bits, byte-aligned)
//! and one ending in `_Counter`.

use crc::{Crc, CRC_8_SAE_J1850};

use crate::codec::{MessageDesc, SignalDesc};
use crate::frame::Frame;

/// CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF.
pub const CRC8: Crc<u8> = Crc::<u8>::new(&CRC_8_SAE_J1850);

/// CRC of `data[..dlc]` without byte `crc_index`, seeded with the data id `id & 0xFF`.
pub fn crc8(id: u32, data: &[u8; 8], dlc: usize, crc_index: usize) -> u8 {
    let dlc = dlc.min(8);
    let mut d = CRC8.digest();
    d.update(&[(id & 0xFF) as u8]);
    if crc_index < dlc {
        d.update(&data[..crc_index]);
        d.update(&data[crc_index + 1..dlc]);
    } else {
        d.update(&data[..dlc]);
    }
    d.finalize()
}

/// The counter and CRC signals of one message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct E2e {
    /// Alive counter.
    pub counter: SignalDesc,
    /// Byte index of the CRC.
    pub crc_index: usize,
}

/// Verdict of an E2E check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum E2eCheck {
    /// CRC good; the counter value.
    Ok(u8),
    /// CRC mismatch.
    BadCrc,
}

impl E2e {
    /// The protection of `msg` from its `*_CRC` and `*_Counter` signals, if it has both.
    /// Err when a CRC signal exists but is not an 8-bit byte-aligned field.
    pub fn of(msg: &MessageDesc) -> Result<Option<E2e>, (String, String)> {
        let crc = msg.signals.iter().find(|(n, _)| n.ends_with("_CRC"));
        let ctr = msg.signals.iter().find(|(n, _)| n.ends_with("_Counter"));
        match (crc, ctr) {
            (Some((cn, c)), Some((kn, k))) => {
                let idx = c.byte_index().ok_or_else(|| {
                    (
                        cn.clone(),
                        "a CRC signal must be 8 bits, unsigned, byte-aligned".to_owned(),
                    )
                })?;
                if c.signed {
                    return Err((cn.clone(), "a CRC signal must be unsigned".into()));
                }
                if k.signed || k.len > 8 {
                    return Err((
                        kn.clone(),
                        "an alive counter must be unsigned and at most 8 bits".into(),
                    ));
                }
                Ok(Some(E2e {
                    counter: *k,
                    crc_index: idx,
                }))
            }
            (Some((cn, _)), None) => {
                Err((cn.clone(), "a CRC signal needs a *_Counter signal".into()))
            }
            (None, Some((kn, _))) => {
                Err((kn.clone(), "a counter signal needs a *_CRC signal".into()))
            }
            (None, None) => Ok(None),
        }
    }

    /// Counter modulus (16 for a 4-bit counter).
    pub fn modulus(&self) -> u16 {
        1u16 << self.counter.len
    }

    /// Writes `counter` and then the CRC into `frame`.
    pub fn seal(&self, frame: &mut Frame, counter: u8) {
        self.counter
            .set_raw_bits(&mut frame.data, u64::from(counter));
        let c = crc8(
            frame.id,
            &frame.data,
            usize::from(frame.dlc),
            self.crc_index,
        );
        if self.crc_index < 8 {
            frame.data[self.crc_index] = c;
        }
    }

    /// Checks the CRC and reads the counter.
    pub fn check(&self, frame: &Frame) -> E2eCheck {
        let c = crc8(
            frame.id,
            &frame.data,
            usize::from(frame.dlc),
            self.crc_index,
        );
        if self.crc_index >= 8 || frame.data[self.crc_index] != c {
            return E2eCheck::BadCrc;
        }
        E2eCheck::Ok(self.counter.raw_bits(&frame.data) as u8)
    }

    /// Steps from `last` to `now` modulo the counter size (1 = in sequence, 0 = repeated).
    pub fn delta(&self, last: u8, now: u8) -> u16 {
        let m = self.modulus();
        (u16::from(now) + m - u16::from(last) % m) % m
    }
}
