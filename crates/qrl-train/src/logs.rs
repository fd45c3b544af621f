//! What a run writes as it goes: CSV tables, one row per episode and one per logging interval (the
//! same scalars go to TensorBoard through [`crate::tensorboard`]).
//!
//! Rows are appended and flushed one by one, so a killed run loses no logged row; on resume the
//! tables are cut back to the checkpoint's step, and the resumed run writes the rest again.

use crate::csv_file::{to_csv, Appender, CsvFile};
use crate::tensorboard::Events;
use anyhow::{bail, Result};
use std::path::Path;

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

/// A table of the run folder: rows appended to a CSV file whose header is the trainer's.
#[derive(Debug)]
pub struct Table(Appender);

impl Table {
    /// Opens `path` for appending, writing `header` if the file is new. A table an older trainer
    /// wrote with fewer columns is first rewritten under `header`, each value under its column's
    /// name and the new columns left empty, so that a run resumed by a newer trainer keeps one
    /// table; a column `header` lacks is an error rather than lost.
    pub fn open(path: &Path, header: &[&str]) -> Result<Self> {
        // A file a killed session left empty is as good as none.
        if std::fs::metadata(path).is_ok_and(|m| m.len() > 0) {
            migrate(path, header)?;
        }
        Ok(Self(Appender::open(path, header)?))
    }

    pub fn row(&mut self, values: &[String]) -> Result<()> {
        self.0.row(values)
    }
}

/// Rewrites the non-empty table at `path` under `header` if its own header is another (see `Table::open`).
fn migrate(path: &Path, header: &[&str]) -> Result<()> {
    let table = CsvFile::read(path)?;
    if table.header == header {
        return Ok(());
    }
    if let Some(lost) = table.header.iter().find(|c| !header.contains(&c.as_str())) {
        bail!(
            "{} has a column \"{lost}\" this trainer does not write (its columns: {}; this trainer's: {}): \
             resume it with the trainer that started it",
            path.display(),
            table.header.join(","),
            header.join(",")
        );
    }
    table.check_widths()?;
    let columns: Vec<Option<usize>> = header.iter().map(|name| table.header.iter().position(|c| c == name)).collect();
    let rows = table.rows.iter().map(|row| columns.iter().map(|k| k.map_or("", |k| &row.cells[k])).collect());
    crate::persist::write_atomic(path, &to_csv(header, rows))
}

/// The values of the columns `names`, one per row each (none when the table is not there; an
/// empty cell is NaN).
pub fn read_columns<const N: usize>(path: &Path, names: [&str; N]) -> Result<[Vec<f64>; N]> {
    let mut values = std::array::from_fn(|_| Vec::new());
    if !path.exists() {
        return Ok(values);
    }
    let table = CsvFile::read(path)?;
    let columns = names.map(|name| table.column(name));
    for (values, column) in values.iter_mut().zip(columns) {
        let column = column?;
        for row in &table.rows {
            values.push(table.number(row, column)?.unwrap_or(f64::NAN));
        }
    }
    Ok(values)
}

/// Keeps the header and the whole rows whose `step_column` is at most `step` (a row a killed
/// session left half-written goes too); returns how many rows remain.
pub fn truncate_after(path: &Path, step_column: usize, step: u64) -> Result<usize> {
    if !path.exists() {
        return Ok(0);
    }
    let table = CsvFile::read(path)?;
    if table.header.is_empty() {
        return Ok(0); // a file a killed session left empty
    }
    let kept: Vec<Vec<&str>> = table
        .rows
        .iter()
        .filter(|row| row.cells.len() == table.header.len())
        .filter(|row| row.cells.get(step_column).and_then(|v| v.parse::<u64>().ok()).is_some_and(|s| s <= step))
        .map(|row| row.cells.iter().collect())
        .collect();
    let count = kept.len();
    let header: Vec<&str> = table.header.iter().map(String::as_str).collect();
    crate::persist::write_atomic(path, &to_csv(&header, kept))?;
    Ok(count)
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
        // A row a killed session cut short goes, though its step would be kept.
        std::fs::write(&path, "episode,env_step,return\n1,100,-21\n2,250").unwrap();
        assert_eq!(truncate_after(&path, 1, 300).unwrap(), 1);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "episode,env_step,return\n1,100,-21\n");
        std::fs::write(&path, "").unwrap();
        assert_eq!(truncate_after(&path, 1, 300).unwrap(), 0);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "", "an empty file stays empty");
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
