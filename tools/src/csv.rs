//! Plain CSV output (no quoting needed: every field is a number or a fixed name).

use anyhow::{Context, Result};
use std::io::Write;
use std::path::Path;

/// Writes a header and rows of numbers to `path`.
pub fn write(path: &Path, header: &[&str], rows: impl Iterator<Item = Vec<f64>>) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(out, "{}", header.join(","))?;
    for row in rows {
        let line: Vec<String> = row.iter().map(|v| format!("{v:.9e}")).collect();
        writeln!(out, "{}", line.join(","))?;
    }
    out.flush()
        .with_context(|| format!("writing {}", path.display()))
}

/// Creates a directory (and parents), naming it on failure.
pub fn ensure_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating directory {}", dir.display()))
}
