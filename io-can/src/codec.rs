//! DBC-driven signal codec.
//!
//! The DBC text is parsed once at start-up (can-dbc) into compact [`MessageDesc`] /
//! [`SignalDesc`] descriptors. A `SignalDesc` is `Copy` and carries everything needed to pack
//! and unpack its value (start bit, length, byte order, sign, factor, offset, min, max, and a
//! precomputed shift), so the hot path never allocates and never looks anything up by name.
//!
//! Bit numbering follows the DBC convention: bit `b` of byte `n` is bit number `8 n + b`.
//! * Intel (`@1`, little endian): the start bit is the signal's least significant bit; the
//!   signal occupies bits `start .. start + len` of the payload read as a little-endian u64.
//! * Motorola (`@0`, big endian): the start bit is the signal's most significant bit; going
//!   towards less significant bits the bit number decreases inside a byte and continues at
//!   bit 7 of the next byte (the "sawtooth"). Equivalently: read the payload as a big-endian
//!   u64, in which DBC bit `8 n + b` sits at position `8 (7 - n) + b`; the signal is the
//!   `len` bits ending (MSB) at that position.

use std::fmt;
use std::path::Path;

use can_dbc::{AttributeValue, ByteOrder as DbcByteOrder, Dbc, MessageId, MultiplexIndicator};

/// Byte order of a signal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ByteOrder {
    /// Little endian (`@1`).
    Intel,
    /// Big endian (`@0`).
    Motorola,
}

/// Outcome of packing a physical value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PackStatus {
    /// Packed as given (up to rounding to the resolution).
    Exact,
    /// The value was outside `[min, max]` (or the raw field) and was clamped.
    Clamped,
    /// The value was NaN: packed as 0 (clamped into `[min, max]`).
    NotANumber,
}

impl PackStatus {
    /// Anything but `Exact`.
    pub fn is_flagged(self) -> bool {
        self != PackStatus::Exact
    }
}

/// A decoded physical value and whether it lies inside the DBC's `[min, max]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoded {
    /// raw * factor + offset (not clamped).
    pub value: f64,
    /// `min <= value <= max`.
    pub in_range: bool,
}

impl Decoded {
    /// The value clamped into `[min, max]` of `sig`.
    pub fn clamped(self, sig: &SignalDesc) -> f64 {
        self.value.clamp(sig.min, sig.max)
    }
}

/// One signal's layout and scaling, preallocated and `Copy`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalDesc {
    /// DBC start bit (Intel: LSB, Motorola: MSB, DBC bit numbering).
    pub start_bit: u8,
    /// Length in bits, 1..=64.
    pub len: u8,
    /// Byte order.
    pub order: ByteOrder,
    /// Two's complement signed raw value.
    pub signed: bool,
    /// physical = raw * factor + offset.
    pub factor: f64,
    /// physical = raw * factor + offset.
    pub offset: f64,
    /// Lowest valid physical value (the DBC's, or the raw field's when the DBC gives `[0|0]`).
    pub min: f64,
    /// Highest valid physical value.
    pub max: f64,
    /// Position of the signal's LSB in the payload read as a u64 (LE for Intel, BE for Motorola).
    shift: u8,
}

impl SignalDesc {
    /// Builds a descriptor, checking that the signal lies inside a payload of `dlc` bytes.
    /// `min == max == 0` means "no range given": the raw field's range is used.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        start_bit: u32,
        len: u32,
        order: ByteOrder,
        signed: bool,
        factor: f64,
        offset: f64,
        min: f64,
        max: f64,
        dlc: u8,
    ) -> Result<SignalDesc, String> {
        if !(1..=64).contains(&len) {
            return Err(format!("length {len} is not in 1..=64"));
        }
        if start_bit > 63 {
            return Err(format!(
                "start bit {start_bit} is beyond the 8-byte payload"
            ));
        }
        let payload_bits = u32::from(dlc.min(8)) * 8;
        let shift = match order {
            ByteOrder::Intel => {
                if start_bit + len > payload_bits {
                    return Err(format!(
                        "bits {start_bit}..{} (Intel) exceed the {dlc}-byte message",
                        start_bit + len
                    ));
                }
                start_bit
            }
            ByteOrder::Motorola => {
                let msb_be = 8 * (7 - start_bit / 8) + start_bit % 8;
                if msb_be + 1 < len {
                    return Err(format!(
                        "{len} bits from start bit {start_bit} (Motorola) run past byte 7"
                    ));
                }
                let lsb_be = msb_be + 1 - len;
                let last_byte = 7 - lsb_be / 8;
                if last_byte >= u32::from(dlc.min(8)) {
                    return Err(format!(
                        "{len} bits from start bit {start_bit} (Motorola) end in byte {last_byte}, \
                         beyond the {dlc}-byte message"
                    ));
                }
                lsb_be
            }
        };
        if !factor.is_finite() || factor == 0.0 {
            return Err(format!("factor {factor} must be finite and non-zero"));
        }
        if !offset.is_finite() {
            return Err(format!("offset {offset} must be finite"));
        }
        if !min.is_finite() || !max.is_finite() || min > max {
            return Err(format!(
                "range [{min}|{max}] is not a finite, ordered range"
            ));
        }
        let mut s = SignalDesc {
            start_bit: start_bit as u8,
            len: len as u8,
            order,
            signed,
            factor,
            offset,
            min,
            max,
            shift: shift as u8,
        };
        if min == 0.0 && max == 0.0 {
            let (a, b) = (s.phys_of_raw(s.raw_min()), s.phys_of_raw(s.raw_max()));
            s.min = a.min(b);
            s.max = a.max(b);
        }
        Ok(s)
    }

    /// An Intel signal with the raw field's range, for tests and hand-built layouts.
    ///
    /// # Panics
    /// When the signal does not fit an 8-byte payload (use [`SignalDesc::new`] for a `Result`).
    pub fn intel(start_bit: u32, len: u32, signed: bool, factor: f64, offset: f64) -> SignalDesc {
        SignalDesc::new(
            start_bit,
            len,
            ByteOrder::Intel,
            signed,
            factor,
            offset,
            0.0,
            0.0,
            8,
        )
        .expect("valid Intel signal")
    }

    fn mask(&self) -> u64 {
        if self.len >= 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        }
    }

    /// Lowest raw value of the field (as i128 so that u64 and i64 both fit).
    pub fn raw_min(&self) -> i128 {
        if self.signed {
            -(1i128 << (self.len - 1))
        } else {
            0
        }
    }

    /// Highest raw value of the field.
    pub fn raw_max(&self) -> i128 {
        if self.signed {
            (1i128 << (self.len - 1)) - 1
        } else {
            (1i128 << self.len) - 1
        }
    }

    fn phys_of_raw(&self, raw: i128) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    fn word(&self, data: &[u8; 8]) -> u64 {
        match self.order {
            ByteOrder::Intel => u64::from_le_bytes(*data),
            ByteOrder::Motorola => u64::from_be_bytes(*data),
        }
    }

    fn set_word(&self, data: &mut [u8; 8], w: u64) {
        *data = match self.order {
            ByteOrder::Intel => w.to_le_bytes(),
            ByteOrder::Motorola => w.to_be_bytes(),
        };
    }

    /// The raw field, unsigned (no sign extension).
    pub fn raw_bits(&self, data: &[u8; 8]) -> u64 {
        (self.word(data) >> self.shift) & self.mask()
    }

    /// Writes the low `len` bits of `bits` into the field, leaving other bits untouched.
    pub fn set_raw_bits(&self, data: &mut [u8; 8], bits: u64) {
        let m = self.mask() << self.shift;
        let w = (self.word(data) & !m) | ((bits << self.shift) & m);
        self.set_word(data, w);
    }

    /// The raw field, sign-extended when the signal is signed.
    pub fn raw(&self, data: &[u8; 8]) -> i128 {
        let bits = self.raw_bits(data);
        if self.signed && self.len < 64 && bits & (1u64 << (self.len - 1)) != 0 {
            i128::from(bits) - (1i128 << self.len)
        } else if self.signed && self.len == 64 {
            i128::from(bits as i64)
        } else {
            i128::from(bits)
        }
    }

    /// Decodes the physical value; `in_range` tells whether it is inside `[min, max]`.
    pub fn decode(&self, data: &[u8; 8]) -> Decoded {
        let value = self.phys_of_raw(self.raw(data));
        Decoded {
            value,
            in_range: value >= self.min && value <= self.max,
        }
    }

    /// Packs a physical value: clamped into `[min, max]` and the raw field, rounded to the
    /// nearest step; NaN packs as 0 (clamped into the range). Never panics.
    pub fn encode(&self, data: &mut [u8; 8], phys: f64) -> PackStatus {
        let (v, mut status) = if phys.is_nan() {
            (0.0f64.clamp(self.min, self.max), PackStatus::NotANumber)
        } else if phys < self.min {
            (self.min, PackStatus::Clamped)
        } else if phys > self.max {
            (self.max, PackStatus::Clamped)
        } else {
            (phys, PackStatus::Exact)
        };
        let raw_f = ((v - self.offset) / self.factor).round();
        let (lo, hi) = (self.raw_min() as f64, self.raw_max() as f64);
        let raw_f = if raw_f < lo {
            if status == PackStatus::Exact {
                status = PackStatus::Clamped;
            }
            lo
        } else if raw_f > hi {
            if status == PackStatus::Exact {
                status = PackStatus::Clamped;
            }
            hi
        } else {
            raw_f
        };
        // `as` saturates; the value is inside the raw range anyway.
        let bits = if self.signed {
            (raw_f as i64) as u64
        } else {
            raw_f as u64
        };
        self.set_raw_bits(data, bits);
        status
    }

    /// Packs a raw integer, clamped into the field's raw range (not the physical range):
    /// what fault injection uses to send out-of-range values.
    pub fn encode_raw(&self, data: &mut [u8; 8], raw: i128) {
        let r = raw.clamp(self.raw_min(), self.raw_max());
        self.set_raw_bits(data, r as u64);
    }

    /// The payload bits this signal occupies, as a mask over the little-endian u64 of the
    /// payload (bit `8 n + b` = bit `b` of byte `n`).
    pub fn occupancy(&self) -> u64 {
        let mut d = [0u8; 8];
        self.set_raw_bits(&mut d, u64::MAX);
        u64::from_le_bytes(d)
    }

    /// For an 8-bit, byte-aligned signal: its byte index.
    pub fn byte_index(&self) -> Option<usize> {
        let occ = self.occupancy();
        let tz = occ.trailing_zeros();
        if self.len == 8 && occ >> tz == 0xFF && tz.is_multiple_of(8) {
            Some((tz / 8) as usize)
        } else {
            None
        }
    }
}

/// One message: identifier, size, cycle time and its signals.
#[derive(Clone, Debug, PartialEq)]
pub struct MessageDesc {
    /// Identifier (11 bits unless `extended`).
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Message name.
    pub name: String,
    /// Data length in bytes (the DBC's message size).
    pub dlc: u8,
    /// `GenMsgCycleTime` attribute, milliseconds.
    pub cycle_time_ms: Option<f64>,
    /// Signals in DBC order.
    pub signals: Vec<(String, SignalDesc)>,
    /// Signal units, same order as `signals`.
    pub units: Vec<String>,
}

impl MessageDesc {
    /// The signal named `name`.
    pub fn signal(&self, name: &str) -> Option<&SignalDesc> {
        self.signals.iter().find(|(n, _)| n == name).map(|(_, s)| s)
    }

    /// The unit string of the signal named `name`.
    pub fn unit(&self, name: &str) -> Option<&str> {
        self.signals
            .iter()
            .position(|(n, _)| n == name)
            .map(|i| self.units[i].as_str())
    }
}

/// A parsed and validated DBC.
#[derive(Clone, Debug, PartialEq)]
pub struct Database {
    /// Messages in DBC order.
    pub messages: Vec<MessageDesc>,
    /// Database attribute `Baudrate`, bit/s.
    pub bitrate: Option<u32>,
    /// Line numbers (1-based) of each message's `BO_` line, same order as `messages`.
    lines: Vec<Option<usize>>,
    text: String,
}

/// A DBC that could not be used; says where.
#[derive(Debug, thiserror::Error)]
pub enum DbcError {
    /// The text does not follow the DBC grammar.
    #[error("DBC syntax error at line {line}, column {col}: {message}")]
    Syntax {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        col: usize,
        /// What the parser expected.
        message: String,
    },
    /// The DBC parses but a message or signal cannot be used.
    #[error("{}", invalid_text(.line, .message, .signal, .reason))]
    Invalid {
        /// 1-based line of the offending `BO_`/`SG_` line, when found.
        line: Option<usize>,
        /// Message name.
        message: String,
        /// Signal name, when the problem is a signal's.
        signal: Option<String>,
        /// What is wrong.
        reason: String,
    },
    /// can-dbc rejected the file without a position.
    #[error("DBC error: {0}")]
    Other(String),
    /// The file could not be read.
    #[error("reading DBC {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

fn invalid_text(
    line: &Option<usize>,
    message: &str,
    signal: &Option<String>,
    reason: &str,
) -> String {
    let mut s = String::from("DBC ");
    if let Some(l) = line {
        s.push_str(&format!("line {l}: "));
    }
    match signal {
        Some(sig) => s.push_str(&format!("signal {sig} of message {message}: {reason}")),
        None => s.push_str(&format!("message {message}: {reason}")),
    }
    s
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match *v {
        can_dbc::NumericValue::Uint(u) => u as f64,
        can_dbc::NumericValue::Int(i) => i as f64,
        can_dbc::NumericValue::Double(d) => d,
    }
}

fn attr_number(v: &AttributeValue) -> Option<f64> {
    match *v {
        AttributeValue::Uint(u) => Some(u as f64),
        AttributeValue::Int(i) => Some(i as f64),
        AttributeValue::Double(d) => Some(d),
        AttributeValue::String(_) => None,
    }
}

/// 1-based line of `BO_ <id> <name>:` in `text`.
fn find_message_line(text: &str, name: &str) -> Option<usize> {
    text.lines()
        .position(|l| {
            let mut t = l.split_whitespace();
            t.next() == Some("BO_") && {
                t.next();
                t.next()
                    .map(|n| n.trim_end_matches(':') == name)
                    .unwrap_or(false)
            }
        })
        .map(|i| i + 1)
}

/// 1-based line of `SG_ <signal>` inside the block of message `msg_line`.
fn find_signal_line(text: &str, msg_line: Option<usize>, signal: &str) -> Option<usize> {
    let start = msg_line?;
    for (i, l) in text.lines().enumerate().skip(start) {
        let mut t = l.split_whitespace();
        match t.next() {
            Some("SG_") if t.next() == Some(signal) => return Some(i + 1),
            Some("BO_") => return None,
            _ => {}
        }
    }
    None
}

impl Database {
    /// Reads and parses a DBC file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Database, DbcError> {
        let p = path.as_ref();
        let text = std::fs::read_to_string(p).map_err(|source| DbcError::Io {
            path: p.display().to_string(),
            source,
        })?;
        Database::parse(&text)
    }

    /// Parses and validates DBC text. Errors name the line (or message/signal) at fault.
    pub fn parse(text: &str) -> Result<Database, DbcError> {
        let dbc = Dbc::try_from(text).map_err(|e| match e {
            can_dbc::DbcError::Pest(p) => {
                let (line, col) = match p.line_col {
                    pest::error::LineColLocation::Pos(lc) => lc,
                    pest::error::LineColLocation::Span(lc, _) => lc,
                };
                DbcError::Syntax {
                    line,
                    col,
                    message: p.variant.message().into_owned(),
                }
            }
            other => DbcError::Other(other.to_string()),
        })?;

        let bitrate = dbc
            .attribute_values_database
            .iter()
            .find(|a| a.name == "Baudrate")
            .and_then(|a| attr_number(&a.value))
            .map(|b| b as u32);

        let mut messages = Vec::with_capacity(dbc.messages.len());
        let mut lines = Vec::with_capacity(dbc.messages.len());
        for m in &dbc.messages {
            let line = find_message_line(text, &m.name);
            let invalid = |signal: Option<&str>, reason: String| DbcError::Invalid {
                line: match signal {
                    Some(s) => find_signal_line(text, line, s).or(line),
                    None => line,
                },
                message: m.name.clone(),
                signal: signal.map(str::to_owned),
                reason,
            };
            let (id, extended) = match m.id {
                MessageId::Standard(id) => (u32::from(id), false),
                MessageId::Extended(id) => (id, true),
            };
            if !extended && id > crate::frame::SFF_MAX {
                return Err(invalid(None, format!("id {id:#x} does not fit 11 bits")));
            }
            if m.size > 8 {
                return Err(invalid(
                    None,
                    format!("size {} bytes exceeds 8 (classic CAN)", m.size),
                ));
            }
            if messages
                .iter()
                .any(|o: &MessageDesc| o.id == id && o.extended == extended)
            {
                return Err(invalid(None, format!("id {id:#x} is defined twice")));
            }
            if messages.iter().any(|o: &MessageDesc| o.name == m.name) {
                return Err(invalid(None, "name is defined twice".into()));
            }
            let dlc = m.size as u8;
            let cycle_time_ms = dbc
                .attribute_values_message
                .iter()
                .find(|a| a.name == "GenMsgCycleTime" && a.message_id == m.id)
                .and_then(|a| attr_number(&a.value));
            let mut signals: Vec<(String, SignalDesc)> = Vec::with_capacity(m.signals.len());
            let mut units = Vec::with_capacity(m.signals.len());
            let mut used = 0u64;
            for s in &m.signals {
                let sig = Some(s.name.as_str());
                if s.multiplexer_indicator != MultiplexIndicator::Plain {
                    return Err(invalid(sig, "multiplexed signals are not supported".into()));
                }
                if signals.iter().any(|(n, _)| *n == s.name) {
                    return Err(invalid(sig, "signal is defined twice".into()));
                }
                let order = match s.byte_order {
                    DbcByteOrder::LittleEndian => ByteOrder::Intel,
                    DbcByteOrder::BigEndian => ByteOrder::Motorola,
                };
                let start = u32::try_from(s.start_bit).unwrap_or(u32::MAX);
                let len = u32::try_from(s.size).unwrap_or(u32::MAX);
                let d = SignalDesc::new(
                    start,
                    len,
                    order,
                    s.value_type == can_dbc::ValueType::Signed,
                    s.factor,
                    s.offset,
                    numeric(&s.min),
                    numeric(&s.max),
                    dlc,
                )
                .map_err(|r| invalid(sig, r))?;
                let occ = d.occupancy();
                if used & occ != 0 {
                    let other = signals
                        .iter()
                        .find(|(_, o)| o.occupancy() & occ != 0)
                        .map(|(n, _)| n.as_str())
                        .unwrap_or("?");
                    return Err(invalid(sig, format!("overlaps signal {other}")));
                }
                used |= occ;
                signals.push((s.name.clone(), d));
                units.push(s.unit.clone());
            }
            messages.push(MessageDesc {
                id,
                extended,
                name: m.name.clone(),
                dlc,
                cycle_time_ms,
                signals,
                units,
            });
            lines.push(line);
        }
        Ok(Database {
            messages,
            bitrate,
            lines,
            text: text.to_owned(),
        })
    }

    /// The message named `name`.
    pub fn message(&self, name: &str) -> Option<&MessageDesc> {
        self.messages.iter().find(|m| m.name == name)
    }

    /// The message with identifier `id` (standard format).
    pub fn message_by_id(&self, id: u32) -> Option<&MessageDesc> {
        self.messages.iter().find(|m| m.id == id && !m.extended)
    }

    /// An error about `message` (and `signal`), located in the DBC text.
    pub fn error(
        &self,
        message: &str,
        signal: Option<&str>,
        reason: impl Into<String>,
    ) -> DbcError {
        let line = self
            .messages
            .iter()
            .position(|m| m.name == message)
            .and_then(|i| self.lines[i]);
        let line = match signal {
            Some(s) => find_signal_line(&self.text, line, s).or(line),
            None => line,
        };
        DbcError::Invalid {
            line,
            message: message.to_owned(),
            signal: signal.map(str::to_owned),
            reason: reason.into(),
        }
    }
}

impl fmt::Display for ByteOrder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ByteOrder::Intel => "Intel",
            ByteOrder::Motorola => "Motorola",
        })
    }
}

/// The dimensions the bridge converts to SI.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dimension {
    /// Nm.
    Torque,
    /// m/s.
    Speed,
    /// rad.
    Angle,
    /// rad/s.
    AngularRate,
    /// m.
    Length,
    /// N.
    Force,
    /// Dimensionless (a ratio or scale, e.g. the road friction).
    Ratio,
}

/// SI units per DBC unit for the units the bridge understands, e.g. `deg` -> pi/180 rad.
pub fn si_per_unit(unit: &str, dim: Dimension) -> Option<f64> {
    use std::f64::consts::PI;
    let u = unit.trim();
    Some(match (dim, u) {
        (Dimension::Torque, "Nm" | "N.m" | "N*m") => 1.0,
        (Dimension::Torque, "cNm") => 0.01,
        (Dimension::Torque, "mNm") => 0.001,
        (Dimension::Speed, "m/s") => 1.0,
        (Dimension::Speed, "km/h" | "kph" | "kmh") => 1.0 / 3.6,
        (Dimension::Angle, "rad") => 1.0,
        (Dimension::Angle, "deg" | "°") => PI / 180.0,
        (Dimension::AngularRate, "rad/s") => 1.0,
        (Dimension::AngularRate, "deg/s" | "°/s") => PI / 180.0,
        (Dimension::Length, "m") => 1.0,
        (Dimension::Length, "mm") => 0.001,
        (Dimension::Length, "um" | "µm") => 1e-6,
        (Dimension::Force, "N") => 1.0,
        (Dimension::Force, "kN") => 1000.0,
        (Dimension::Ratio, "" | "-" | "1") => 1.0,
        (Dimension::Ratio, "%") => 0.01,
        _ => return None,
    })
}
