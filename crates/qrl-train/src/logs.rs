//! What a run writes as it goes: CSV tables (one row per episode, one per logging interval) and
//! TensorBoard event files with the same scalars.
//!
//! Rows are appended and flushed one by one, so a killed run loses no logged row; on resume the
//! tables are cut back to the checkpoint's step, and the resumed run writes the rest again.

use anyhow::{Context, Result};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

/// A CSV file whose first column is the environment step.
#[derive(Debug)]
pub struct Table {
    path: PathBuf,
    file: File,
}

impl Table {
    /// Opens `path` for appending, writing `header` if the file is new. A table an older trainer
    /// wrote with fewer columns is first rewritten under `header`, each value under its column's
    /// name and the new columns left empty, so that a run resumed by a newer trainer keeps one
    /// table; a column `header` lacks is an error rather than lost.
    pub fn open(path: &Path, header: &[&str]) -> Result<Self> {
        // A file a killed session left empty is as good as none.
        let new = std::fs::metadata(path).map_or(true, |m| m.len() == 0);
        if !new {
            migrate(path, header)?;
        }
        let mut file = OpenOptions::new().create(true).append(true).open(path).with_context(|| format!("opening {}", path.display()))?;
        if new {
            writeln!(file, "{}", header.join(",")).with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(Self { path: path.to_path_buf(), file })
    }

    pub fn row(&mut self, values: &[String]) -> Result<()> {
        writeln!(self.file, "{}", values.join(",")).with_context(|| format!("writing {}", self.path.display()))?;
        self.file.flush()?;
        Ok(())
    }
}

/// Rewrites the non-empty table at `path` under `header` if its own header is another (see `Table::open`).
fn migrate(path: &Path, header: &[&str]) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let old: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    if old == header {
        return Ok(());
    }
    let position = |name: &str| old.iter().position(|c| *c == name);
    if let Some(lost) = old.iter().find(|c| !header.contains(c)) {
        anyhow::bail!(
            "{} has a column \"{lost}\" this trainer does not write (its columns: {}; this trainer's: {}): \
             resume it with the trainer that started it",
            path.display(),
            old.join(","),
            header.join(",")
        );
    }
    let mut out = format!("{}\n", header.join(","));
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != old.len() {
            anyhow::bail!("{} line {}: {} values under {} columns", path.display(), i + 2, cells.len(), old.len());
        }
        let row: Vec<&str> = header.iter().map(|name| position(name).map_or("", |k| cells[k])).collect();
        out.push_str(&row.join(","));
        out.push('\n');
    }
    crate::persist::write_atomic(path, out.as_bytes())
}

/// The values of the columns `names`, one per row each, in one pass over the table (none when the
/// table is not there; an empty cell is NaN).
pub fn read_columns<const N: usize>(path: &Path, names: [&str; N]) -> Result<[Vec<f64>; N]> {
    let mut values = std::array::from_fn(|_| Vec::new());
    if !path.exists() {
        return Ok(values);
    }
    let reader = BufReader::new(File::open(path).with_context(|| format!("reading {}", path.display()))?);
    let mut lines = reader.lines();
    let header = lines.next().transpose()?.unwrap_or_default();
    let mut columns = [0; N];
    for (column, name) in columns.iter_mut().zip(names) {
        *column = header.split(',').position(|c| c == name).with_context(|| format!("{} has no column {name}", path.display()))?;
    }
    for (i, line) in lines.enumerate() {
        let line = line?;
        let cells: Vec<&str> = line.split(',').collect();
        for ((values, &column), name) in values.iter_mut().zip(&columns).zip(names) {
            let cell = cells.get(column).copied().unwrap_or("");
            values.push(if cell.is_empty() {
                f64::NAN
            } else {
                cell.parse().with_context(|| format!("{} line {}: {name} is {cell:?}, not a number", path.display(), i + 2))?
            });
        }
    }
    Ok(values)
}

/// Keeps the header and the rows whose `step_column` is at most `step`; returns how many rows remain.
pub fn truncate_after(path: &Path, step_column: usize, step: u64) -> Result<usize> {
    if !path.exists() {
        return Ok(0);
    }
    let reader = BufReader::new(File::open(path).with_context(|| format!("reading {}", path.display()))?);
    let mut kept = Vec::new();
    for (i, line) in reader.lines().enumerate() {
        let line = line?;
        let keep = i == 0 || line.split(',').nth(step_column).and_then(|v| v.parse::<u64>().ok()).is_some_and(|s| s <= step);
        if keep {
            kept.push(line);
        }
    }
    let text = kept.iter().map(|l| format!("{l}\n")).collect::<String>();
    crate::persist::write_atomic(path, text.as_bytes())?;
    Ok(kept.len().saturating_sub(1))
}

/// CRC-32C (Castagnoli), as TFRecord framing needs it.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc ^= byte as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0x82F6_3B78 } else { crc >> 1 };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Protobuf field with a length-delimited payload.
fn bytes_field(field: u64, payload: &[u8], out: &mut Vec<u8>) {
    varint(field << 3 | 2, out);
    varint(payload.len() as u64, out);
    out.extend_from_slice(payload);
}

/// An `Event` protobuf: wall_time (1, double), step (2, int64), then one of its payloads.
fn event(wall_time: f64, step: u64, payload: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = Vec::new();
    varint(1 << 3 | 1, &mut e);
    e.extend_from_slice(&wall_time.to_le_bytes());
    varint(2 << 3, &mut e);
    varint(step, &mut e);
    payload(&mut e);
    e
}

/// A TensorBoard event file of scalar summaries.
pub struct Events {
    file: File,
}

impl Events {
    /// Starts a new event file in `dir`. `resumed_at` marks a restart: TensorBoard then drops
    /// the earlier file's points after that step, so the curve continues without a doubled stretch.
    pub fn create(dir: &Path, resumed_at: Option<u64>) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let now = wall_time();
        let path = dir.join(format!("events.out.tfevents.{}.qrl-train.{}", now as u64, std::process::id()));
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut events = Self { file };
        events.write(&event(now, 0, |e| bytes_field(3, b"brain.Event:2", e)))?;
        if let Some(step) = resumed_at {
            // SessionLog { status: START } (Event field 6).
            events.write(&event(now, step, |e| bytes_field(6, &[1 << 3, 1], e)))?;
        }
        Ok(events)
    }

    fn write(&mut self, data: &[u8]) -> Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        let mut record = Vec::with_capacity(data.len() + 16);
        record.extend_from_slice(&len);
        record.extend_from_slice(&masked_crc(&len).to_le_bytes());
        record.extend_from_slice(data);
        record.extend_from_slice(&masked_crc(data).to_le_bytes());
        self.file.write_all(&record).context("writing TensorBoard events")?;
        self.file.flush()?;
        Ok(())
    }

    /// Scalars `tag = value` at `step`.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<()> {
        let data = event(wall_time(), step, |e| {
            let mut summary = Vec::new();
            for (tag, value) in values {
                let mut v = Vec::new();
                bytes_field(1, tag.as_bytes(), &mut v);
                varint(2 << 3 | 5, &mut v);
                v.extend_from_slice(&(*value as f32).to_le_bytes());
                bytes_field(1, &v, &mut summary);
            }
            bytes_field(5, &summary, e);
        });
        self.write(&data)
    }
}

fn wall_time() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_of_the_standard_check_string() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn varints_are_protobuf_varints() {
        let mut out = Vec::new();
        varint(300, &mut out);
        assert_eq!(out, [0xAC, 0x02]);
    }

    #[test]
    fn event_records_are_framed_with_lengths_and_checksums() {
        let dir = tempfile::tempdir().unwrap();
        let mut events = Events::create(dir.path(), Some(5)).unwrap();
        events.scalars(7, &[("loss", 0.5)]).unwrap();
        let path = std::fs::read_dir(dir.path()).unwrap().next().unwrap().unwrap().path();
        let bytes = std::fs::read(path).unwrap();
        let mut at = 0;
        let mut records = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            assert_eq!(u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()), masked_crc(&bytes[at..at + 8]));
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()), masked_crc(data));
            at += 16 + len;
            records += 1;
        }
        assert_eq!(records, 3, "file version, session start, one summary");
        assert!(bytes.windows(4).any(|w| w == b"loss"));
    }

    #[test]
    fn a_table_with_fewer_columns_is_rewritten_by_name_and_one_with_a_foreign_column_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        std::fs::write(&path, "step,loss,time\n1,0.5,9\n2,,10\n").unwrap();
        let mut table = Table::open(&path, &["step", "loss", "active", "time"]).unwrap();
        table.row(&["3".into(), "0.25".into(), "0.1".into(), "11".into()]).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "step,loss,active,time\n1,0.5,,9\n2,,,10\n3,0.25,0.1,11\n");
        Table::open(&path, &["step", "loss", "active", "time"]).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap().lines().count(), 4, "the same header: nothing rewritten");

        let err = Table::open(&path, &["step", "loss", "time"]).unwrap_err().to_string();
        assert!(err.contains("\"active\"") && err.contains("the trainer that started it"), "{err}");
        assert_eq!(std::fs::read_to_string(&path).unwrap().lines().count(), 4, "a refused table is left as it was");
        std::fs::write(&path, "step,loss\n1,0.5,7\n").unwrap();
        let err = Table::open(&path, &["step", "loss", "active"]).unwrap_err().to_string();
        assert!(err.contains("line 2: 3 values under 2 columns"), "{err}");
    }

    #[test]
    fn tables_are_cut_back_to_a_step() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let mut table = Table::open(&path, &["episode", "env_step"]).unwrap();
        for (e, s) in [(1, 100), (2, 250), (3, 400)] {
            table.row(&[e.to_string(), s.to_string()]).unwrap();
        }
        assert_eq!(truncate_after(&path, 1, 300).unwrap(), 2);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "episode,env_step\n1,100\n2,250\n");
    }

    #[test]
    fn columns_are_read_by_name_with_empty_cells_as_nan_and_a_bad_cell_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        std::fs::write(&path, "episode,return,wall_time\n1,-21,3.5\n2,,4\n").unwrap();
        let [wall_time, returns] = read_columns(&path, ["wall_time", "return"]).unwrap();
        assert_eq!(wall_time, [3.5, 4.0]);
        assert_eq!(returns[0], -21.0);
        assert!(returns[1].is_nan());
        let [none] = read_columns(&dir.path().join("absent.csv"), ["return"]).unwrap();
        assert!(none.is_empty());
        let err = read_columns(&path, ["return", "loss"]).unwrap_err().to_string();
        assert!(err.contains("has no column loss"), "{err}");
        std::fs::write(&path, "episode,return\n1,x\n").unwrap();
        let err = read_columns(&path, ["return"]).unwrap_err().to_string();
        assert!(err.contains("line 2: return is \"x\", not a number"), "{err}");
    }
}
