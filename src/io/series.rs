//! CSV time series (series.csv, one row per sampling interval, flushed as it goes) and the
//! reader of any numeric CSV table foamdem writes (the csv crate does the quoting and
//! the record splitting; this module names the file, line and column of a bad value).

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

pub struct Series {
    out: csv::Writer<BufWriter<File>>,
    columns: usize,
}

fn csv_error(e: csv::Error) -> std::io::Error {
    match e.into_kind() {
        csv::ErrorKind::Io(e) => e,
        other => std::io::Error::other(format!("{other:?}")),
    }
}

/// A CSV writer of `out` as foamdem writes its tables (comma, no quoting unless needed).
fn writer<W: std::io::Write>(out: W) -> csv::Writer<W> {
    csv::WriterBuilder::new().has_headers(false).from_writer(out)
}

impl Series {
    pub fn create(path: &Path, header: &[&str]) -> std::io::Result<Self> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let mut out = writer(BufWriter::new(File::create(path)?));
        out.write_record(header).map_err(csv_error)?;
        Ok(Self { out, columns: header.len() })
    }

    /// Continue a series after a resume: cut it back to `len` bytes (what the checkpoint
    /// had seen) and append from there.
    pub fn resume(path: &Path, len: u64, columns: usize) -> std::io::Result<Self> {
        let f = std::fs::OpenOptions::new().write(true).open(path)?;
        f.set_len(len)?;
        drop(f);
        let f = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(Self { out: writer(BufWriter::new(f)), columns })
    }

    /// One row, each value with 11 significant digits; flushed, so a killed run keeps it.
    pub fn row(&mut self, values: &[f64]) -> std::io::Result<()> {
        debug_assert_eq!(values.len(), self.columns);
        self.out.write_record(values.iter().map(|v| format!("{v:.10e}"))).map_err(csv_error)?;
        self.out.flush()
    }
}

/// A table serialised from records (`serde::Serialize` structs, one column per field, the
/// field names as the header), for files written whole through `io::atomic`.
pub fn records_to_csv<R: serde::Serialize>(records: impl IntoIterator<Item = R>) -> Result<Vec<u8>, String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in records {
        w.serialize(r).map_err(|e| e.to_string())?;
    }
    w.into_inner().map_err(|e| e.to_string())
}

/// A table of a header and rows of strings (for tables whose columns depend on the input,
/// such as a study's varied keys); fields are quoted where they need it.
pub fn rows_to_csv(header: &[String], rows: &[Vec<String>]) -> Result<Vec<u8>, String> {
    let mut w = writer(Vec::new());
    w.write_record(header).map_err(|e| e.to_string())?;
    for r in rows {
        w.write_record(r).map_err(|e| e.to_string())?;
    }
    w.into_inner().map_err(|e| e.to_string())
}

/// A numeric CSV table read whole: the header and every row as numbers.
#[derive(Clone, Debug)]
pub struct NumericTable {
    pub header: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl NumericTable {
    /// Reads `path`; a field that is not a number, or a row of the wrong length, is an
    /// error naming the file, the line and the column.
    pub fn read(path: &Path) -> Result<Self, String> {
        let at = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        let mut r = csv::ReaderBuilder::new().flexible(true).from_path(path).map_err(|e| at(&e))?;
        let header: Vec<String> = r.headers().map_err(|e| at(&e))?.iter().map(|h| h.trim().to_string()).collect();
        if header.is_empty() {
            return Err(at(&"empty (no header line)"));
        }
        let mut rows = Vec::new();
        for rec in r.records() {
            let rec = rec.map_err(|e| at(&e))?;
            let line = rec.position().map_or(0, |p| p.line());
            if rec.len() != header.len() {
                return Err(format!(
                    "{}: line {line}: {} fields where the header has {}",
                    path.display(),
                    rec.len(),
                    header.len()
                ));
            }
            let row = rec
                .iter()
                .enumerate()
                .map(|(c, v)| {
                    v.trim().parse::<f64>().map_err(|_| {
                        format!(
                            "{}: line {line}: column {} (`{}`) is not a number: `{v}`",
                            path.display(),
                            c + 1,
                            header[c]
                        )
                    })
                })
                .collect::<Result<Vec<f64>, String>>()?;
            rows.push(row);
        }
        Ok(Self { header, rows })
    }

    /// The index of column `name`, or a message listing the columns there are.
    pub fn column(&self, name: &str, path: &Path) -> Result<usize, String> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| format!("{}: no column `{name}` (columns: {})", path.display(), self.header.join(", ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_series_reads_back_as_written_and_bad_fields_are_located() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.csv");
        let mut s = Series::create(&p, &["time", "tstar"]).unwrap();
        s.row(&[0.5, 1.25]).unwrap();
        s.row(&[1.0, -2.5e-7]).unwrap();
        drop(s);
        let t = NumericTable::read(&p).unwrap();
        assert_eq!(t.header, ["time", "tstar"]);
        assert_eq!(t.rows, vec![vec![0.5, 1.25], vec![1.0, -2.5e-7]]);
        assert_eq!(t.column("tstar", &p).unwrap(), 1);
        assert!(t.column("slip", &p).unwrap_err().contains("columns: time, tstar"));

        std::fs::write(&p, "time,tstar\n1,2\n3,x\n").unwrap();
        let e = NumericTable::read(&p).unwrap_err();
        assert!(e.contains("line 3") && e.contains("`tstar`") && e.contains("`x`"), "{e}");
        std::fs::write(&p, "time,tstar\n1,2,3\n").unwrap();
        let e = NumericTable::read(&p).unwrap_err();
        assert!(e.contains("line 2: 3 fields where the header has 2"), "{e}");
    }

    #[test]
    fn string_fields_with_commas_and_quotes_are_quoted() {
        let b = rows_to_csv(&["run".into(), "key".into()], &[vec!["0".into(), "a,\"b\"".into()]]).unwrap();
        assert_eq!(String::from_utf8(b).unwrap(), "run,key\n0,\"a,\"\"b\"\"\"\n");
    }
}
