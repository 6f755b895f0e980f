//! CSV time series, one row per sampling interval, flushed as it goes.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

pub struct Series {
    out: BufWriter<File>,
    columns: usize,
}

impl Series {
    pub fn create(path: &Path, header: &[&str]) -> std::io::Result<Self> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let mut out = BufWriter::new(File::create(path)?);
        writeln!(out, "{}", header.join(","))?;
        Ok(Self { out, columns: header.len() })
    }

    /// Continue a series after a resume: cut it back to `len` bytes (what the checkpoint
    /// had seen) and append from there.
    pub fn resume(path: &Path, len: u64, columns: usize) -> std::io::Result<Self> {
        let f = std::fs::OpenOptions::new().write(true).open(path)?;
        f.set_len(len)?;
        drop(f);
        let f = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(Self { out: BufWriter::new(f), columns })
    }

    pub fn row(&mut self, values: &[f64]) -> std::io::Result<()> {
        debug_assert_eq!(values.len(), self.columns);
        let line: Vec<String> = values.iter().map(|v| format!("{v:.10e}")).collect();
        writeln!(self.out, "{}", line.join(","))?;
        self.out.flush()
    }
}
