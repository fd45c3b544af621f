//! `train table DIR`: the paper's table from a sweep's runs. Per game and preset (a run under noise or
//! shots apart from the exact ones), over the seeds:
//! the final and the best mean return of 10 training episodes (mean ± std; the best is the highest
//! `mean_10` the run logged, the final its last), how many seeds reached the game's learned
//! threshold and at which environment step each first did; with `--eval N`, also `train eval` of each run's newest checkpoint over N episodes,
//! kept in the run's eval.jsonl (and read back from there when it is already in it). Markdown on
//! stdout, and CSV with `--csv`.

use crate::config::TrainConfig;
use crate::csv_file::{to_csv, CsvFile};
use crate::eval::{self, EvalArgs};
use crate::persist;
use crate::sweep::{read_manifest, MANIFEST};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use qrl_atari::Game;
use serde_json::Value;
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
    /// Also evaluate each run's newest checkpoint over this many episodes, as `train eval` does by
    /// default (epsilon 0.01, seed 0; the circuit under the noise and shots the run trained with),
    /// and report the mean return over seeds; each evaluation is appended to the run's
    /// eval.jsonl, and one already there is not played again
    #[arg(long, value_name = "EPISODES")]
    eval: Option<usize>,
}

/// One run's figures.
pub(crate) struct RunFigures {
    game: Game,
    /// The preset, with the noise and shots where not exact ([`TrainConfig::setting`])
    preset: String,
    pub(crate) final_mean: f64,
    pub(crate) best_mean: f64,
    /// `(env_step, mean_10)` of each episode from the 10th on.
    course: Vec<(u64, f64)>,
    steps: u64,
    /// The mean return of `train eval` of the newest checkpoint, with `--eval`.
    eval_mean: Option<f64>,
}

/// The run folders of `dir`: those its sweep.json lists, else every subfolder holding a run.
pub fn run_folders(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.join(MANIFEST).exists() {
        return Ok(read_manifest(dir)?.into_iter().map(|run| dir.join(run.name)).collect());
    }
    let mut folders: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.join(crate::config::RUN_CONFIG_FILE).exists())
        .collect();
    folders.sort();
    Ok(folders)
}

/// A run's figures, or None when it has not logged 10 episodes yet.
pub(crate) fn figures(dir: &Path) -> Result<Option<RunFigures>> {
    let config = TrainConfig::read_run(dir)?;
    let episodes = CsvFile::read(&dir.join("episodes.csv"))?;
    let (mean, step) = (episodes.column("mean_10")?, episodes.column("env_step")?);
    let mut course = Vec::new();
    let mut last_step = 0.0;
    for row in episodes.rows.iter().skip(9) {
        let mean = episodes.number(row, mean)?.with_context(|| format!("{} line {}: no mean_10", episodes.path().display(), row.line))?;
        last_step = episodes.number(row, step)?.unwrap_or(last_step);
        course.push((last_step as u64, mean));
    }
    let Some(&(steps, final_mean)) = course.last() else { return Ok(None) };
    let best_mean = course.iter().map(|&(_, mean)| mean).fold(f64::NEG_INFINITY, f64::max);
    Ok(Some(RunFigures { game: config.game, preset: config.setting(), final_mean, best_mean, course, steps, eval_mean: None }))
}

impl RunFigures {
    /// The environment step of the first episode whose 10-episode mean reached `threshold`.
    fn reached_at(&self, threshold: f64) -> Option<u64> {
        self.course.iter().find(|&&(_, mean)| mean >= threshold).map(|&(step, _)| step)
    }
}

/// The file where a run keeps its evaluations, one `train eval --json` line each.
const EVALUATIONS: &str = "eval.jsonl";

/// The mean return of `train eval` over `episodes` episodes of the newest checkpoint of `run`,
/// from its eval.jsonl when an evaluation of that checkpoint under the default protocol is there,
/// else played now and appended to it. None when the run has no checkpoint. A run trained under
/// noise or shots is played under them, as it was trained.
fn newest_checkpoint_eval(run: &Path, episodes: usize, bar: &ProgressBar) -> Result<Option<f64>> {
    let Some((step, checkpoint)) = persist::newest_checkpoint(run) else { return Ok(None) };
    let args = EvalArgs::protocol(&checkpoint, episodes, &TrainConfig::read_run(run)?.measurement());
    let file = run.join(EVALUATIONS);
    let kept = match std::fs::read_to_string(&file) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", file.display())),
    };
    for (number, line) in kept.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let value: Value = serde_json::from_str(line)
            .with_context(|| format!("{} line {}: not a `train eval --json` line", file.display(), number + 1))?;
        if value["checkpoint_step"].as_u64() == Some(step) && eval::played_as(&value, &args) {
            return Ok(value["mean"].as_f64());
        }
    }
    bar.set_message(format!("{}", checkpoint.display()));
    let mut line = eval::evaluate(&args, bar)?;
    // Named within the run, so that the record still holds when the run folder is moved or kept.
    if let Ok(within) = checkpoint.strip_prefix(run) {
        line["checkpoint"] = Value::String(within.display().to_string());
    }
    let mut text = kept;
    if !text.is_empty() && !text.ends_with('\n') {
        text.push('\n');
    }
    text.push_str(&format!("{line}\n"));
    persist::write_atomic(&file, text.as_bytes())?;
    Ok(line["mean"].as_f64())
}

fn episodes(n: usize) -> String {
    if n == 1 {
        "1 episode".to_string()
    } else {
        format!("{n} episodes")
    }
}

/// One line of the table: a game and preset over its seeds.
struct Line {
    game: String,
    preset: String,
    seeds: usize,
    /// (mean, std) over the seeds
    final_mean: (f64, f64),
    best_mean: (f64, f64),
    /// The step each seed that learned first reached the threshold at, earliest first.
    learned_at: Vec<u64>,
    /// The fewest steps of any seed.
    steps: u64,
    /// With `--eval`: the newest checkpoints' `train eval` means.
    eval: Option<Evaluated>,
}

/// `train eval` of each seed's newest checkpoint.
struct Evaluated {
    /// (mean, std) over the runs that have a checkpoint
    mean: (f64, f64),
    /// How many runs have one.
    runs: usize,
    /// How many of them reached the threshold of `learned` by this mean.
    learned: usize,
}

impl Line {
    fn learned(&self) -> String {
        format!("{}/{}", self.learned_at.len(), self.seeds)
    }

    fn csv(&self) -> Vec<String> {
        let one = |v: f64| format!("{v:.1}");
        let mut row = vec![
            self.game.clone(),
            self.preset.clone(),
            self.seeds.to_string(),
            one(self.final_mean.0),
            one(self.final_mean.1),
            one(self.best_mean.0),
            one(self.best_mean.1),
            self.learned(),
            self.learned_at.iter().map(u64::to_string).collect::<Vec<_>>().join(" "),
            self.steps.to_string(),
        ];
        if let Some(e) = &self.eval {
            row.extend([one(e.mean.0), one(e.mean.1), format!("{}/{}", e.runs, self.seeds), e.learned.to_string()]);
        }
        row
    }

    fn markdown(&self) -> String {
        let mut learned = self.learned();
        if !self.learned_at.is_empty() {
            learned += &format!(" at {}", self.learned_at.iter().map(u64::to_string).collect::<Vec<_>>().join(", "));
        }
        let (f, b) = (self.final_mean, self.best_mean);
        let mut line = format!(
            "| {} | {} | {} | {:.1} ± {:.1} | {:.1} ± {:.1} | {learned} | {} |",
            self.game, self.preset, self.seeds, f.0, f.1, b.0, b.1, self.steps
        );
        if let Some(e) = &self.eval {
            line += &format!(" {:.1} ± {:.1} ({}/{}, {} learned) |", e.mean.0, e.mean.1, e.runs, self.seeds, e.learned);
        }
        line
    }
}

pub fn run(args: TableArgs) -> Result<()> {
    let folders = run_folders(&args.dir)?;
    if folders.is_empty() {
        bail!("{} holds no runs (no sweep.json, no folder with a config.toml)", args.dir.display());
    }
    if let Some(path) = &args.csv {
        persist::check_writable(path)?;
    }
    let mut groups: BTreeMap<(String, String), Vec<RunFigures>> = BTreeMap::new();
    let (mut not_started, mut waiting) = (0, 0);
    let bar = match args.eval {
        Some(episodes) => {
            eval::at_least_one("--eval", episodes as u64)?;
            let bar = ProgressBar::new((episodes * folders.len()) as u64);
            bar.set_style(ProgressStyle::with_template("evaluating: episode {pos}/{len}  {msg}").expect("a valid template"));
            bar
        }
        None => ProgressBar::hidden(),
    };
    for folder in &folders {
        if !folder.join(crate::config::RUN_CONFIG_FILE).exists() {
            not_started += 1;
            continue;
        }
        let figures = figures(folder).with_context(|| format!("run {}", folder.display()))?;
        let Some(mut f) = figures else {
            waiting += 1;
            continue;
        };
        if let Some(episodes) = args.eval {
            f.eval_mean = newest_checkpoint_eval(folder, episodes, &bar).with_context(|| format!("evaluating run {}", folder.display()))?;
        }
        groups.entry((f.game.name().to_string(), f.preset.clone())).or_default().push(f);
    }
    bar.finish_and_clear();
    let lines: Vec<Line> = groups
        .iter()
        .map(|((game, preset), runs)| {
            let threshold = if game == "pong" { args.learned_pong } else { args.learned_breakout };
            let mut learned_at: Vec<u64> = runs.iter().filter_map(|r| r.reached_at(threshold)).collect();
            learned_at.sort_unstable();
            let evaluated: Vec<f64> = runs.iter().filter_map(|r| r.eval_mean).collect();
            Line {
                game: game.clone(),
                preset: preset.clone(),
                seeds: runs.len(),
                final_mean: crate::eval::mean_std(&runs.iter().map(|r| r.final_mean).collect::<Vec<_>>()),
                best_mean: crate::eval::mean_std(&runs.iter().map(|r| r.best_mean).collect::<Vec<_>>()),
                learned_at,
                steps: runs.iter().map(|r| r.steps).min().unwrap_or(0),
                eval: args.eval.map(|_| Evaluated {
                    mean: if evaluated.is_empty() { (f64::NAN, f64::NAN) } else { crate::eval::mean_std(&evaluated) },
                    runs: evaluated.len(),
                    learned: evaluated.iter().filter(|&&mean| mean >= threshold).count(),
                }),
            }
        })
        .collect();
    let eval_title = args.eval.map(|n| format!(" `train eval` of the newest checkpoint, {} (runs) |", episodes(n))).unwrap_or_default();
    println!("| game | preset | seeds | final 10-episode mean | best 10-episode mean | learned | steps (fewest) |{eval_title}");
    println!("| --- | --- | --- | --- | --- | --- | --- |{}", if args.eval.is_some() { " --- |" } else { "" });
    for line in &lines {
        println!("{}", line.markdown());
    }
    println!(
        "\nlearned: the 10-episode mean reached {} (Pong) or {} (Breakout), at the environment step of each seed's first such episode",
        args.learned_pong, args.learned_breakout
    );
    if let Some(n) = args.eval {
        println!(
            "evaluated: `train eval` of each run's newest checkpoint, {} at epsilon {}, seed 0, its circuit read as the run trained it (kept in each run's {EVALUATIONS}); learned: its mean return reached the same threshold",
            episodes(n),
            eval::POLICY_EPSILON
        );
    }
    if not_started > 0 {
        println!("{not_started} of {} runs have not started", folders.len());
    }
    if waiting > 0 {
        println!("{waiting} of {} runs have fewer than 10 episodes and are not in the table", folders.len());
    }
    if let Some(path) = &args.csv {
        let mut header =
            vec!["game", "preset", "seeds", "final_mean", "final_std", "best_mean", "best_std", "learned", "learned_at", "steps"];
        if args.eval.is_some() {
            header.extend(["eval_mean", "eval_std", "evaluated", "eval_learned"]);
        }
        let rows: Vec<Vec<String>> = lines.iter().map(Line::csv).collect();
        persist::write_atomic(path, &to_csv(&header, rows.iter().map(|row| row.iter().map(String::as_str).collect())))?;
    }
    Ok(())
}
