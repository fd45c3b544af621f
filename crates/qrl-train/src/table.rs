//! `train table DIR`: the paper's table from a sweep's runs. Per game and preset, over the seeds:
//! the final and the best mean return of 10 training episodes (mean ± std; the best is the highest
//! `mean_10` the run logged, the final its last), and how many seeds reached the game's learned
//! threshold. Markdown on stdout, and CSV with `--csv`.

use crate::config::TrainConfig;
use crate::csv_file::{to_csv, CsvFile};
use crate::persist;
use crate::sweep::{read_manifest, MANIFEST};
use anyhow::{bail, Context, Result};
use clap::Args;
use qrl_atari::Game;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct TableArgs {
    /// A sweep's folder (its sweep.json), or any folder of run folders
    dir: PathBuf,
    /// Also write the table as CSV to this file
    #[arg(long)]
    csv: Option<PathBuf>,
    /// The 10-episode mean at which Pong counts as learned (the paper's Pong agents reach about 20)
    #[arg(long, default_value_t = 18.0)]
    learned_pong: f64,
    /// The 10-episode mean at which Breakout counts as learned
    #[arg(long, default_value_t = 40.0)]
    learned_breakout: f64,
}

/// One run's figures.
struct RunFigures {
    game: Game,
    preset: String,
    final_mean: f64,
    best_mean: f64,
    steps: u64,
}

/// The run folders of `dir`: those its sweep.json lists, else every subfolder holding a run.
pub fn run_folders(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.join(MANIFEST).exists() {
        return Ok(read_manifest(dir)?.into_iter().map(|run| dir.join(run.name)).collect());
    }
    let mut folders: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.join("config.toml").exists())
        .collect();
    folders.sort();
    Ok(folders)
}

/// A run's figures, or None when it has not logged 10 episodes yet.
fn figures(dir: &Path) -> Result<Option<RunFigures>> {
    if !dir.join("config.toml").exists() {
        return Ok(None);
    }
    let config = TrainConfig::read_run(dir)?;
    let episodes = CsvFile::read(&dir.join("episodes.csv"))?;
    let (mean, step) = (episodes.column("mean_10")?, episodes.column("env_step")?);
    let mut means = Vec::new();
    let mut last_step = 0.0;
    for row in episodes.rows.iter().skip(9) {
        means.push(episodes.number(row, mean)?.with_context(|| format!("{} line {}: no mean_10", episodes.path().display(), row.line))?);
        last_step = episodes.number(row, step)?.unwrap_or(last_step);
    }
    let Some(&final_mean) = means.last() else { return Ok(None) };
    let best_mean = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Ok(Some(RunFigures { game: config.game, preset: config.preset, final_mean, best_mean, steps: last_step as u64 }))
}

fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt())
}

pub fn run(args: TableArgs) -> Result<()> {
    let folders = run_folders(&args.dir)?;
    if folders.is_empty() {
        bail!("{} holds no runs (no sweep.json, no folder with a config.toml)", args.dir.display());
    }
    let mut groups: BTreeMap<(String, String), Vec<RunFigures>> = BTreeMap::new();
    let mut waiting = 0;
    for folder in &folders {
        match figures(folder).with_context(|| format!("run {}", folder.display()))? {
            Some(f) => groups.entry((f.game.name().to_string(), f.preset.clone())).or_default().push(f),
            None => waiting += 1,
        }
    }
    let header = ["game", "preset", "seeds", "final_mean", "final_std", "best_mean", "best_std", "learned", "steps"];
    let mut rows = Vec::new();
    for ((game, preset), runs) in &groups {
        let (final_mean, final_std) = mean_std(&runs.iter().map(|r| r.final_mean).collect::<Vec<_>>());
        let (best_mean, best_std) = mean_std(&runs.iter().map(|r| r.best_mean).collect::<Vec<_>>());
        let threshold = if game == "pong" { args.learned_pong } else { args.learned_breakout };
        let learned = runs.iter().filter(|r| r.best_mean >= threshold).count();
        let steps = runs.iter().map(|r| r.steps).min().unwrap_or(0);
        rows.push(vec![
            game.clone(),
            preset.clone(),
            runs.len().to_string(),
            format!("{final_mean:.1}"),
            format!("{final_std:.1}"),
            format!("{best_mean:.1}"),
            format!("{best_std:.1}"),
            format!("{learned}/{}", runs.len()),
            steps.to_string(),
        ]);
    }
    println!("| game | preset | seeds | final 10-episode mean | best 10-episode mean | learned | steps (fewest) |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for row in &rows {
        println!("| {} | {} | {} | {} ± {} | {} ± {} | {} | {} |", row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8]);
    }
    println!("\nlearned: the best 10-episode mean reached {} (Pong) or {} (Breakout)", args.learned_pong, args.learned_breakout);
    if waiting > 0 {
        println!("{waiting} of {} runs have fewer than 10 episodes and are not in the table", folders.len());
    }
    if let Some(path) = &args.csv {
        let bytes = to_csv(&header, rows.iter().map(|row| row.iter().map(String::as_str).collect()));
        persist::write_atomic(path, &bytes)?;
    }
    Ok(())
}
