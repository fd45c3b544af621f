//! What a run writes as it goes: CSV tables, one row per episode and one per logging interval (the
//! same scalars go to TensorBoard through [`crate::tensorboard`]).
//!
//! Rows are appended and flushed one by one, so a killed run loses no logged row; on resume the
//! tables are cut back to the checkpoint's step, and the resumed run writes the rest again.

use crate::tensorboard::Events;
use anyhow::{Context, Result};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

/// `episodes.csv`'s columns, a row per episode.
pub const EPISODE_COLUMNS: [&str; 8] = ["episode", "env_step", "return", "length", "epsilon", "mean_10", "mean_100", "wall_time"];
/// `train.csv`'s columns, a row per logging interval.
pub const TRAIN_COLUMNS: [&str; 11] = [
    "env_step",
    "updates",
    "loss",
    "mean_max_q",
    "latent_mean",
    "latent_min",
    "latent_max",
    "features_active",
    "epsilon",
    "steps_per_s",
    "wall_time",
];

/// The tables and TensorBoard events of one session of a run.
pub struct Logs {
    pub episodes: Table,
    pub train: Table,
    /// None for a model without latent features (`mnih`).
    pub latent: Option<Table>,
    pub events: Events,
}

/// The tables of a run folder and the column of each that holds the environment step.
const TABLES: [(&str, usize); 3] = [("episodes.csv", 1), ("train.csv", 0), ("latent.csv", 0)];

/// `latent.csv`'s columns: the step, then one per latent feature.
fn latent_columns(features: usize) -> Vec<String> {
    std::iter::once("env_step".to_string()).chain((0..features).map(|i| format!("latent_{i}"))).collect()
}

impl Logs {
    /// Opens the run folder's tables (creating or migrating them) and a new event file.
    pub fn open(dir: &Path, resumed_at: Option<u64>, latent_features: usize) -> Result<Self> {
        let latent = latent_columns(latent_features);
        let latent: Vec<&str> = latent.iter().map(String::as_str).collect();
        Ok(Self {
            episodes: Table::open(&dir.join("episodes.csv"), &EPISODE_COLUMNS)?,
            train: Table::open(&dir.join("train.csv"), &TRAIN_COLUMNS)?,
            latent: (latent_features > 0).then(|| Table::open(&dir.join("latent.csv"), &latent)).transpose()?,
            events: Events::create(&dir.join("tensorboard"), resumed_at)?,
        })
    }
}

/// Cuts every table of the run folder back to `step`; returns the rows each keeps, in the order of `TABLES`.
pub fn truncate_tables(dir: &Path, step: u64) -> Result<[usize; TABLES.len()]> {
    let mut kept = [0; TABLES.len()];
    for (rows, (name, step_column)) in kept.iter_mut().zip(TABLES) {
        *rows = truncate_after(&dir.join(name), step_column, step)?;
    }
    Ok(kept)
}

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

#[cfg(test)]
mod tests {
    use super::*;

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
