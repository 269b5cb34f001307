//! candump log format (`candump -L`): `(sec.usec) iface ID#DATA`, one frame a line.
//!
//! The writer emits 3 hex digits for standard ids and 8 for extended ids, upper-case data
//! and microsecond timestamps, which `canplayer` and `socketcan::dump` read. The reader
//! accepts what `candump -L` writes for classic data frames (an optional trailing `R`/`T`
//! direction from `candump -x` is accepted and returned) and rejects, naming the line,
//! everything else (CAN FD `##`, remote frames, the `_dlc` escape, malformed fields).

use std::io::{self, BufRead, Write};

use crate::frame::{Frame, EFF_MAX, SFF_MAX};

/// Direction of a logged frame (only present in `candump -x` logs or our own records).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Received.
    Rx,
    /// Transmitted.
    Tx,
}

/// One log line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogRecord {
    /// Timestamp, nanoseconds (microsecond resolution in the file).
    pub timestamp_ns: u64,
    /// Interface name.
    pub iface: String,
    /// The frame.
    pub frame: Frame,
    /// Direction, when logged.
    pub direction: Option<Direction>,
}

/// A log that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum CandumpError {
    /// A line does not follow the format.
    #[error("candump log line {line}: {reason}: {text:?}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
        /// The line.
        text: String,
    },
    /// Reading failed.
    #[error("reading candump log: {0}")]
    Io(#[from] io::Error),
}

/// Writes frames as candump log lines.
pub struct CandumpWriter<W: Write> {
    out: W,
}

impl<W: Write> CandumpWriter<W> {
    /// Writes to `out` (wrap files in a `BufWriter`).
    pub fn new(out: W) -> Self {
        CandumpWriter { out }
    }

    /// One line: `(sec.usec) iface ID#DATA`.
    pub fn write(&mut self, timestamp_ns: u64, iface: &str, frame: &Frame) -> io::Result<()> {
        self.write_dir(timestamp_ns, iface, frame, None)
    }

    /// One line with an optional trailing direction (` R` / ` T`, as `candump -x` adds).
    pub fn write_dir(
        &mut self,
        timestamp_ns: u64,
        iface: &str,
        frame: &Frame,
        dir: Option<Direction>,
    ) -> io::Result<()> {
        let sec = timestamp_ns / 1_000_000_000;
        let usec = (timestamp_ns % 1_000_000_000) / 1000;
        write!(self.out, "({sec}.{usec:06}) {iface} ")?;
        if frame.extended {
            write!(self.out, "{:08X}#", frame.id & EFF_MAX)?;
        } else {
            write!(self.out, "{:03X}#", frame.id & SFF_MAX)?;
        }
        for b in frame.payload() {
            write!(self.out, "{b:02X}")?;
        }
        match dir {
            Some(Direction::Rx) => writeln!(self.out, " R"),
            Some(Direction::Tx) => writeln!(self.out, " T"),
            None => writeln!(self.out),
        }
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// Parses one line (without its newline). `Ok(None)` for a blank line.
pub fn parse_line(text: &str) -> Result<Option<LogRecord>, String> {
    let t = text.trim();
    if t.is_empty() {
        return Ok(None);
    }
    let rest = t
        .strip_prefix('(')
        .ok_or("expected '(' and a timestamp at the start")?;
    let (ts, rest) = rest.split_once(')').ok_or("timestamp lacks its ')'")?;
    let (sec, frac) = ts.split_once('.').ok_or("timestamp must be sec.usec")?;
    if sec.is_empty() || !sec.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("bad seconds {sec:?}"));
    }
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("bad fraction of a second {frac:?}"));
    }
    let sec: u64 = sec
        .parse()
        .map_err(|_| format!("seconds {sec:?} out of range"))?;
    let frac_ns: u64 = frac.parse::<u64>().unwrap_or(0) * 10u64.pow(9 - frac.len() as u32);
    let timestamp_ns = sec
        .checked_mul(1_000_000_000)
        .and_then(|s| s.checked_add(frac_ns))
        .ok_or("timestamp out of range")?;

    let mut fields = rest.split_whitespace();
    let iface = fields.next().ok_or("missing interface")?;
    let fr = fields.next().ok_or("missing ID#DATA")?;
    let direction = match fields.next() {
        None => None,
        Some("R") => Some(Direction::Rx),
        Some("T") => Some(Direction::Tx),
        Some(x) => return Err(format!("unexpected trailing field {x:?}")),
    };
    if let Some(x) = fields.next() {
        return Err(format!("unexpected trailing field {x:?}"));
    }
    let (id, data) = fr.split_once('#').ok_or("frame must be ID#DATA")?;
    if data.starts_with('#') {
        return Err("CAN FD frames (##) are not supported".into());
    }
    if data.starts_with('R') || data.starts_with('r') {
        return Err("remote frames are not supported".into());
    }
    if data.contains('_') {
        return Err("the _dlc escape is not supported".into());
    }
    let extended = match id.len() {
        3 => false,
        8 => true,
        n => {
            return Err(format!(
                "id {id:?} must have 3 (standard) or 8 (extended) hex digits, not {n}"
            ))
        }
    };
    let idv = u32::from_str_radix(id, 16).map_err(|_| format!("id {id:?} is not hex"))?;
    if (!extended && idv > SFF_MAX) || (extended && idv > EFF_MAX) {
        return Err(format!("id {id:?} out of range"));
    }
    let hex: Vec<u8> = data.bytes().filter(|&b| b != b'.').collect();
    if !hex.len().is_multiple_of(2) {
        return Err(format!("data {data:?} has an odd number of hex digits"));
    }
    if hex.len() > 16 {
        return Err(format!("data {data:?} is longer than 8 bytes"));
    }
    let mut bytes = [0u8; 8];
    for (i, pair) in hex.chunks(2).enumerate() {
        let s = std::str::from_utf8(pair).map_err(|_| "data is not ASCII")?;
        bytes[i] = u8::from_str_radix(s, 16).map_err(|_| format!("data byte {s:?} is not hex"))?;
    }
    let frame =
        Frame::with_format(idv, extended, &bytes[..hex.len() / 2]).ok_or("frame does not fit")?;
    Ok(Some(LogRecord {
        timestamp_ns,
        iface: iface.to_owned(),
        frame,
        direction,
    }))
}

/// Reads candump log lines.
pub struct CandumpReader<R: BufRead> {
    input: R,
    line: usize,
    buf: String,
}

impl<R: BufRead> CandumpReader<R> {
    /// Reads from `input`.
    pub fn new(input: R) -> Self {
        CandumpReader {
            input,
            line: 0,
            buf: String::new(),
        }
    }

    /// The next record; `Ok(None)` at the end.
    pub fn next_record(&mut self) -> Result<Option<LogRecord>, CandumpError> {
        loop {
            self.buf.clear();
            if self.input.read_line(&mut self.buf)? == 0 {
                return Ok(None);
            }
            self.line += 1;
            match parse_line(&self.buf) {
                Ok(Some(r)) => return Ok(Some(r)),
                Ok(None) => continue,
                Err(reason) => {
                    return Err(CandumpError::Parse {
                        line: self.line,
                        reason,
                        text: self.buf.trim_end().to_owned(),
                    })
                }
            }
        }
    }
}

impl<R: BufRead> Iterator for CandumpReader<R> {
    type Item = Result<LogRecord, CandumpError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record().transpose()
    }
}

/// Reads a whole log file.
pub fn read_file(path: impl AsRef<std::path::Path>) -> Result<Vec<LogRecord>, CandumpError> {
    let f = std::fs::File::open(path)?;
    CandumpReader::new(io::BufReader::new(f)).collect()
}

/// Plays records back at their recorded timing: `due(elapsed)` hands out, in order, every
/// record whose offset from the first record is at most `elapsed_ns`.
#[derive(Clone, Debug)]
pub struct Replay {
    records: Vec<LogRecord>,
    next: usize,
}

impl Replay {
    /// Records in file order (timestamps should not decrease; a decrease plays at once).
    pub fn new(records: Vec<LogRecord>) -> Replay {
        Replay { records, next: 0 }
    }

    /// Keeps only the records `keep` accepts (e.g. the plant's inbound ids).
    pub fn filter(mut self, keep: impl Fn(&LogRecord) -> bool) -> Replay {
        self.records.retain(|r| keep(r));
        self
    }

    fn t0(&self) -> u64 {
        self.records.first().map(|r| r.timestamp_ns).unwrap_or(0)
    }

    /// The next record due at `elapsed_ns` since the start of playback, if any.
    pub fn due(&mut self, elapsed_ns: u64) -> Option<&LogRecord> {
        let t0 = self.t0();
        let r = self.records.get(self.next)?;
        if r.timestamp_ns.saturating_sub(t0) <= elapsed_ns {
            self.next += 1;
            Some(r)
        } else {
            None
        }
    }

    /// Offset of the next record from the start, or None when done.
    pub fn next_offset_ns(&self) -> Option<u64> {
        let t0 = self.t0();
        self.records
            .get(self.next)
            .map(|r| r.timestamp_ns.saturating_sub(t0))
    }

    /// Every record played.
    pub fn is_done(&self) -> bool {
        self.next >= self.records.len()
    }
}
