//! Reads an .fmu archive (a ZIP file): the central directory, then each entry, stored or
//! deflated. Enough for FMUs (no ZIP64, no encryption, no multi-disk archives); anything
//! else is refused with what was found.

use std::io::Read;
use std::path::{Component, Path};

const END_OF_DIRECTORY: u32 = 0x0605_4b50;
const DIRECTORY_ENTRY: u32 = 0x0201_4b50;
const LOCAL_HEADER: u32 = 0x0403_4b50;

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    b.get(at..at + 2).map(|s| u16::from_le_bytes([s[0], s[1]]))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    b.get(at..at + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// One file in the archive.
#[derive(Debug, Clone)]
pub struct Entry {
    pub name: String,
    method: u16,
    compressed: usize,
    size: usize,
    local_header: usize,
}

/// The entries of the ZIP archive `bytes`.
pub fn entries(bytes: &[u8]) -> Result<Vec<Entry>, String> {
    // The end-of-directory record is the last 22 bytes plus a comment of up to 64 KiB.
    let earliest = bytes.len().saturating_sub(22 + 0xffff);
    let end = (earliest..=bytes.len().saturating_sub(22))
        .rev()
        .find(|&i| u32_at(bytes, i) == Some(END_OF_DIRECTORY))
        .ok_or("not a ZIP archive (no end-of-central-directory record)")?;
    let count = u16_at(bytes, end + 10).ok_or("truncated ZIP directory record")? as usize;
    let mut at = u32_at(bytes, end + 16).ok_or("truncated ZIP directory record")? as usize;
    if at == 0xffff_ffff || count == 0xffff {
        return Err("ZIP64 archives are not supported".into());
    }
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        let bad = || format!("corrupt ZIP central directory at byte {at}");
        if u32_at(bytes, at) != Some(DIRECTORY_ENTRY) {
            return Err(bad());
        }
        let flags = u16_at(bytes, at + 8).ok_or_else(bad)?;
        let method = u16_at(bytes, at + 10).ok_or_else(bad)?;
        let compressed = u32_at(bytes, at + 20).ok_or_else(bad)? as usize;
        let size = u32_at(bytes, at + 24).ok_or_else(bad)? as usize;
        let name_len = u16_at(bytes, at + 28).ok_or_else(bad)? as usize;
        let extra_len = u16_at(bytes, at + 30).ok_or_else(bad)? as usize;
        let comment_len = u16_at(bytes, at + 32).ok_or_else(bad)? as usize;
        let local_header = u32_at(bytes, at + 42).ok_or_else(bad)? as usize;
        let name = bytes.get(at + 46..at + 46 + name_len).ok_or_else(bad)?;
        let name = String::from_utf8_lossy(name).into_owned();
        if flags & 1 != 0 {
            return Err(format!("ZIP entry `{name}` is encrypted"));
        }
        out.push(Entry {
            name,
            method,
            compressed,
            size,
            local_header,
        });
        at += 46 + name_len + extra_len + comment_len;
    }
    Ok(out)
}

/// The uncompressed contents of `entry`.
pub fn read(bytes: &[u8], entry: &Entry) -> Result<Vec<u8>, String> {
    let at = entry.local_header;
    let bad = || format!("corrupt ZIP entry `{}`", entry.name);
    if u32_at(bytes, at) != Some(LOCAL_HEADER) {
        return Err(bad());
    }
    let name_len = u16_at(bytes, at + 26).ok_or_else(bad)? as usize;
    let extra_len = u16_at(bytes, at + 28).ok_or_else(bad)? as usize;
    let start = at + 30 + name_len + extra_len;
    let data = bytes.get(start..start + entry.compressed).ok_or_else(bad)?;
    match entry.method {
        0 => Ok(data.to_vec()),
        8 => {
            let mut out = Vec::with_capacity(entry.size);
            flate2::read::DeflateDecoder::new(data)
                .read_to_end(&mut out)
                .map_err(|e| format!("ZIP entry `{}`: {e}", entry.name))?;
            Ok(out)
        }
        m => Err(format!(
            "ZIP entry `{}` uses compression method {m} (only stored and deflate are supported)",
            entry.name
        )),
    }
}

/// Unpacks every file of the archive into `dir`; an entry whose path would leave `dir` is
/// refused.
pub fn extract(bytes: &[u8], dir: &Path) -> Result<Vec<String>, String> {
    let mut names = Vec::new();
    for e in entries(bytes)? {
        let rel = Path::new(&e.name);
        if rel
            .components()
            .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
        {
            return Err(format!("ZIP entry `{}` points outside the archive", e.name));
        }
        let target = dir.join(rel);
        if e.name.ends_with('/') {
            std::fs::create_dir_all(&target)
                .map_err(|err| format!("{}: {err}", target.display()))?;
            continue;
        }
        if let Some(parent) = target.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|err| format!("{}: {err}", parent.display()))?;
        }
        std::fs::write(&target, read(bytes, &e)?)
            .map_err(|err| format!("{}: {err}", target.display()))?;
        names.push(e.name);
    }
    Ok(names)
}
