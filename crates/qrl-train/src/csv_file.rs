//! CSV files as the trainer reads and writes them, through the `csv` crate: a header line, then
//! rows. A cell that is not what its column needs is named by file, line and column.

use anyhow::{bail, Context, Result};
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

/// A whole CSV file in memory.
#[derive(Debug)]
pub struct CsvFile {
    path: PathBuf,
    pub header: Vec<String>,
    pub rows: Vec<Row>,
}

#[derive(Debug)]
pub struct Row {
    /// The line the row starts on (the header is line 1).
    pub line: u64,
    pub cells: csv::StringRecord,
}

impl Row {
    /// The row as its line read.
    pub fn text(&self) -> String {
        self.cells.iter().collect::<Vec<_>>().join(",")
    }
}

impl CsvFile {
    /// Reads `path`, cells trimmed of spaces. Rows may differ in length from the header: the
    /// callers say what that means for their file.
    pub fn read(path: &Path) -> Result<Self> {
        let mut reader = csv::ReaderBuilder::new()
            .flexible(true)
            .trim(csv::Trim::All)
            .from_path(path)
            .with_context(|| format!("reading {}", path.display()))?;
        let header = reader.headers().with_context(|| format!("reading {}", path.display()))?.iter().map(str::to_string).collect();
        let mut rows = Vec::new();
        for cells in reader.into_records() {
            let cells = cells.with_context(|| format!("reading {}", path.display()))?;
            rows.push(Row { line: cells.position().map_or(0, |p| p.line()), cells });
        }
        Ok(Self { path: path.to_path_buf(), header, rows })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The index of the column `name`.
    pub fn column(&self, name: &str) -> Result<usize> {
        self.header.iter().position(|c| c == name).with_context(|| format!("{} has no column {name}", self.path.display()))
    }

    /// The number in `row`'s `column`; None for an empty or missing cell.
    pub fn number(&self, row: &Row, column: usize) -> Result<Option<f64>> {
        match row.cells.get(column).unwrap_or("") {
            "" => Ok(None),
            cell => match cell.parse() {
                Ok(value) => Ok(Some(value)),
                Err(_) => bail!("{} line {}: {} is {cell:?}, not a number", self.path.display(), row.line, self.header[column]),
            },
        }
    }

    /// Every cell of every row as a finite number, each row as long as the header; `what` says
    /// what a row should hold, for the error.
    pub fn finite_rows(&self, what: &str) -> Result<Vec<(u64, Vec<f64>)>> {
        self.rows
            .iter()
            .map(|row| {
                let values: Option<Vec<f64>> = row.cells.iter().map(|v| v.parse::<f64>().ok().filter(|v| v.is_finite())).collect();
                match values {
                    Some(values) if values.len() == self.header.len() => Ok((row.line, values)),
                    _ => bail!("{} line {}: expected {what}, found {:?}", self.path.display(), row.line, row.text()),
                }
            })
            .collect()
    }

    /// Refuses a row of another length than the header.
    pub fn check_widths(&self) -> Result<()> {
        match self.rows.iter().find(|row| row.cells.len() != self.header.len()) {
            Some(row) => bail!("{} line {}: {} values under {} columns", self.path.display(), row.line, row.cells.len(), self.header.len()),
            None => Ok(()),
        }
    }
}

/// A header and rows as CSV text.
pub fn to_csv<'a>(header: &[&str], rows: impl IntoIterator<Item = Vec<&'a str>>) -> Vec<u8> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    let written = writer.write_record(header).and_then(|()| rows.into_iter().try_for_each(|row| writer.write_record(row)));
    written.expect("writing to memory cannot fail");
    writer.into_inner().expect("flushing to memory cannot fail")
}

/// A CSV file that rows are appended to, each flushed as it is written.
#[derive(Debug)]
pub struct Appender {
    path: PathBuf,
    writer: csv::Writer<File>,
}

impl Appender {
    /// Opens `path` for appending, writing `header` first if the file is new or empty.
    pub fn open(path: &Path, header: &[&str]) -> Result<Self> {
        let new = std::fs::metadata(path).map_or(true, |m| m.len() == 0);
        let file = OpenOptions::new().create(true).append(true).open(path).with_context(|| format!("opening {}", path.display()))?;
        let mut appender = Self { path: path.to_path_buf(), writer: csv::WriterBuilder::new().has_headers(false).from_writer(file) };
        if new {
            appender.row(header)?;
        }
        Ok(appender)
    }

    pub fn row<T: AsRef<[u8]>>(&mut self, values: &[T]) -> Result<()> {
        self.writer.write_record(values).with_context(|| format!("writing {}", self.path.display()))?;
        self.writer.flush().with_context(|| format!("writing {}", self.path.display()))
    }
}
