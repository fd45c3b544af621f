//! `train sweep`: many runs from one file, each in its own folder with its resolved config, run
//! here as N processes at once (`--local N`) or as one Slurm job array (`--slurm`; Slurm is the
//! scheduler, never this), and their state read back (`train sweep status`). A run that has a
//! checkpoint continues from it, so a sweep started again, or a requeued task, picks up where each
//! run stopped.
//!
//! A sweep file (TOML):
//!
//! ```toml
//! games = ["pong", "breakout"]
//! presets = ["q-baseline", "c-baseline"]
//! seeds = [1, 2, 3]
//! [config]            # keys of a run's config.toml for every run; a list is one more axis
//! total_steps = 1_000_000
//! lr.post = [0.001, 0.01]
//! [per_game.breakout]  # keys for one game's runs only (no lists), after [config]
//! total_steps = 2_500_000
//! ```
//!
//! Runs are the product of games, presets, seeds and every list in `[config]`; each is named
//! `<game>-<preset>-seed<k>`, with `-<key>=<value>` for each list key.

use crate::config::{self, TrainConfig};
use crate::csv_file::CsvFile;
use crate::persist;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use qrl_atari::Game;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use toml::{Table, Value};

/// The file a sweep writes into its folder: its runs, in order.
pub const MANIFEST: &str = "sweep.json";
/// Each run's resolved config, written before it starts (the trainer writes config.toml itself).
const RUN_CONFIG: &str = "sweep-run.toml";
/// Each run's output when the sweep runs it here.
const RUN_LOG: &str = "train.log";

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    command: Option<SweepCommand>,
    /// The sweep file (TOML: games, presets, seeds, and [config] keys; lists expand as a product)
    file: Option<PathBuf>,
    /// The sweep's folder: one folder per run, and sweep.json listing them
    #[arg(long)]
    out: Option<PathBuf>,
    /// List the runs and their environment steps, and stop
    #[arg(long)]
    dry_run: bool,
    /// With --dry-run: `train bench env`'s output on the machine that will train (a file of JSON
    /// lines), for an estimate of the core-hours from its training loop's speed
    #[arg(long, requires = "dry_run", value_name = "FILE")]
    bench: Option<PathBuf>,
    /// Run the runs here, N at a time, each with its share of the cores (or with QRL_THREADS threads, when
    /// set); Ctrl-C stops each with a checkpoint, and the same command goes on
    #[arg(long, value_name = "N", conflicts_with = "slurm")]
    local: Option<usize>,
    /// Write OUT/sweep.sbatch, one Slurm job array of a task per run, and submit it with sbatch
    #[arg(long)]
    slurm: bool,
    /// With --slurm: write the job script but do not submit it
    #[arg(long, requires = "slurm")]
    no_submit: bool,
    /// With --slurm: cores per task (the trainer uses them all)
    #[arg(long, default_value_t = 2, requires = "slurm")]
    cpus_per_task: usize,
    /// With --slurm: each task's time limit (a preempted or timed-out task is requeued and resumes)
    #[arg(long, default_value = "24:00:00", requires = "slurm")]
    time: String,
    /// With --slurm: the partition to submit to
    #[arg(long, requires = "slurm")]
    partition: Option<String>,
    /// With --slurm: the account to charge
    #[arg(long, requires = "slurm")]
    account: Option<String>,
    /// With --slurm: another #SBATCH option for the script, such as --sbatch=--qos=long (repeatable)
    #[arg(long = "sbatch", value_name = "OPTION", requires = "slurm")]
    sbatch_options: Vec<String>,
}

#[derive(Subcommand)]
enum SweepCommand {
    /// Each run's state: pending, training, stopped at step S, done, or failed (with its error)
    Status {
        /// The sweep's folder (as given to --out)
        dir: PathBuf,
    },
    /// Train run INDEX of the sweep in DIR (what each Slurm task runs): resume it if it has started
    Task {
        /// The sweep's folder (as given to --out)
        dir: PathBuf,
        /// The run's place in sweep.json, from 0 (Slurm's SLURM_ARRAY_TASK_ID)
        index: usize,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    games: Vec<Game>,
    presets: Vec<String>,
    seeds: Vec<u64>,
    #[serde(default)]
    config: Table,
    #[serde(default)]
    per_game: std::collections::BTreeMap<String, Table>,
}

/// One run of a sweep, as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRun {
    pub name: String,
    pub game: Game,
    pub preset: String,
    pub seed: u64,
    pub total_steps: u64,
}

/// `train sweep`; its exit code is the trainer's where a local sweep was interrupted.
pub fn run(args: SweepArgs) -> Result<ExitCode> {
    match args.command {
        Some(SweepCommand::Status { dir }) => return status(&dir).map(|()| ExitCode::SUCCESS),
        Some(SweepCommand::Task { dir, index }) => return run_task(&dir, index).map(|()| ExitCode::SUCCESS),
        None => {}
    }
    let file = args.file.clone().context("name a sweep file: train sweep FILE --out DIR (or train sweep status DIR)")?;
    let out = args.out.clone().context("--out DIR is required: the sweep's folder")?;
    let text = std::fs::read_to_string(&file).with_context(|| format!("reading {}", file.display()))?;
    let runs = plan(&text).with_context(|| format!("{}", file.display()))?;
    if args.dry_run {
        let steps: u64 = runs.iter().map(|(run, _)| run.total_steps).sum();
        for (run, _) in &runs {
            println!("{}/{}  ({} steps)", out.display(), run.name, run.total_steps);
        }
        let count = if runs.len() == 1 { "1 run".to_string() } else { format!("{} runs", runs.len()) };
        println!("{count}, {steps} environment steps in all");
        match &args.bench {
            Some(path) => {
                let per_second = training_speed(path)?;
                let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
                let core_hours = steps as f64 / per_second * cores as f64 / 3600.0;
                println!(
                    "about {core_hours:.0} core-hours at {per_second} steps/s on {cores} cores (q-baseline's training loop in {})",
                    path.display()
                );
            }
            None => println!("(add --bench FILE, the output of `train bench env`, for an estimate in core-hours)"),
        }
        return Ok(ExitCode::SUCCESS);
    }
    write(&out, &runs)?;
    let runs: Vec<SweepRun> = runs.into_iter().map(|(run, _)| run).collect();
    if args.slurm {
        return submit_slurm(&out, &runs, &args).map(|()| ExitCode::SUCCESS);
    }
    match args.local {
        Some(0) => bail!("--local must be at least 1"),
        Some(n) => run_local(&out, &runs, n),
        None => {
            eprintln!("wrote {} runs to {}; run them with --local N or --slurm", runs.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The job array: one task per run, each running `train sweep task OUT INDEX`. Slurm's warning
/// before a time limit or preemption (`--signal=B:TERM@120`) reaches the trainer, which stops with a
/// checkpoint; `--requeue` starts the task again, and the task resumes the run.
fn slurm_script(out: &Path, runs: usize, args: &SweepArgs) -> Result<String> {
    let exe = std::env::current_exe().context("finding the train binary")?;
    let out = std::path::absolute(out).with_context(|| format!("resolving {}", out.display()))?;
    let mut lines = vec![
        "#!/bin/bash".to_string(),
        "#SBATCH --job-name=qrl-sweep".into(),
        format!("#SBATCH --array=0-{}", runs - 1),
        format!("#SBATCH --cpus-per-task={}", args.cpus_per_task),
        format!("#SBATCH --time={}", args.time),
        "#SBATCH --requeue".into(),
        "#SBATCH --signal=B:TERM@120".into(),
        format!("#SBATCH --output={}/slurm-%A_%a.out", out.display()),
    ];
    lines.extend(args.partition.iter().map(|p| format!("#SBATCH --partition={p}")));
    lines.extend(args.account.iter().map(|a| format!("#SBATCH --account={a}")));
    lines.extend(args.sbatch_options.iter().map(|o| format!("#SBATCH {o}")));
    lines.push(format!("export QRL_THREADS=\"${{SLURM_CPUS_PER_TASK:-{}}}\"", args.cpus_per_task));
    lines.push(format!("exec {} sweep task {} \"$SLURM_ARRAY_TASK_ID\"", shell_quote(&exe), shell_quote(&out)));
    Ok(lines.join("\n") + "\n")
}

fn shell_quote(path: &Path) -> String {
    format!("'{}'", path.display().to_string().replace('\'', "'\\''"))
}

fn submit_slurm(out: &Path, runs: &[SweepRun], args: &SweepArgs) -> Result<()> {
    let script = out.join("sweep.sbatch");
    persist::write_atomic(&script, slurm_script(out, runs.len(), args)?.as_bytes())?;
    if args.no_submit {
        eprintln!("wrote {} ({} tasks); submit it with: sbatch {0}", script.display(), runs.len());
        return Ok(());
    }
    let output = Command::new("sbatch").arg("--parsable").arg(&script).output().context("running sbatch (is Slurm installed here?)")?;
    if !output.status.success() {
        bail!("sbatch refused {}: {}", script.display(), String::from_utf8_lossy(&output.stderr).trim());
    }
    let job = String::from_utf8_lossy(&output.stdout).trim().split(';').next().unwrap_or_default().to_string();
    persist::write_atomic(&out.join("slurm-job"), job.as_bytes())?;
    eprintln!("submitted job array {job}: {} tasks; follow it with: train sweep status {}", runs.len(), out.display());
    Ok(())
}

/// One run of the sweep, in this process's place (so that signals reach the trainer itself), its
/// output appended to the run's train.log.
fn run_task(dir: &Path, index: usize) -> Result<()> {
    let runs = read_manifest(dir)?;
    let run =
        runs.get(index).with_context(|| format!("the sweep in {} has {} runs; there is no run {index}", dir.display(), runs.len()))?;
    let folder = dir.join(&run.name);
    let log = open_log(&folder)?;
    let mut command = task(&folder, run)?;
    command.stdout(log.try_clone()?).stderr(log).stdin(Stdio::null());
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        Err(command.exec()).with_context(|| format!("starting the trainer for {}", run.name))
    }
    #[cfg(not(unix))]
    {
        let status = command.status().with_context(|| format!("starting the trainer for {}", run.name))?;
        if !status.success() {
            bail!("{} failed: its {RUN_LOG} says why", run.name);
        }
        Ok(())
    }
}

fn open_log(folder: &Path) -> Result<std::fs::File> {
    let path = folder.join(RUN_LOG);
    std::fs::File::options().create(true).append(true).open(&path).with_context(|| format!("opening {}", path.display()))
}

/// The training loop's environment steps per second in `train bench env`'s output.
fn training_speed(path: &Path) -> Result<f64> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
        .find(|figure| figure["name"] == "train_loop")
        .and_then(|figure| figure["steps_per_s"].as_f64())
        .filter(|&speed| speed > 0.0)
        .with_context(|| format!("{} has no train_loop line with steps_per_s: make it with `train bench env > FILE`", path.display()))
}

/// The sweep's runs with their resolved configs, every config checked before anything is written.
pub fn plan(text: &str) -> Result<Vec<(SweepRun, TrainConfig)>> {
    let sweep: SweepFile = toml::from_str(text).map_err(|e| config::toml_error(text, &e))?;
    for (what, empty) in [("games", sweep.games.is_empty()), ("presets", sweep.presets.is_empty()), ("seeds", sweep.seeds.is_empty())] {
        if empty {
            bail!("`{what}` is empty: a sweep needs at least one");
        }
    }
    if let Some(name) = sweep.per_game.keys().find(|name| name.parse::<Game>().is_err()) {
        bail!("[per_game.{name}]: {name:?} is not a game (use pong or breakout)");
    }
    // A run's folder is named by these three; set as keys they would train another run under it.
    let tables = std::iter::once(("[config]".to_string(), &sweep.config))
        .chain(sweep.per_game.iter().map(|(game, keys)| (format!("[per_game.{game}]"), keys)));
    for (place, keys) in tables {
        if let Some((key, list)) =
            [("game", "games"), ("preset", "presets"), ("seed", "seeds")].into_iter().find(|(key, _)| keys.contains_key(*key))
        {
            bail!("{place} sets `{key}`: a sweep names its {list} in `{list}`");
        }
    }
    let mut axes = Vec::new();
    list_axes(&sweep.config, "", &mut axes);
    let mut runs: Vec<(SweepRun, TrainConfig)> = Vec::new();
    for &game in &sweep.games {
        for preset in &sweep.presets {
            for &seed in &sweep.seeds {
                for choice in product(&axes) {
                    let mut overrides = sweep.config.clone();
                    let mut name = format!("{game}-{preset}-seed{seed}");
                    for ((key, _), value) in axes.iter().zip(&choice) {
                        set(&mut overrides, key, value.clone());
                        name.push_str(&format!("-{key}={}", value_name(value)));
                    }
                    if let Some(keys) = sweep.per_game.get(game.name()) {
                        config::merge(&mut overrides, keys.clone());
                    }
                    overrides.insert("seed".into(), Value::Integer(i64::try_from(seed).context("a seed past i64")?));
                    let config = config::resolve(Some(game), Some(preset), None, &overrides).with_context(|| format!("run {name}"))?;
                    if runs.iter().any(|(run, _)| run.name == name) {
                        bail!("run {name} comes twice: a list of the sweep repeats a value");
                    }
                    let run = SweepRun { name, game, preset: preset.clone(), seed, total_steps: config.total_steps };
                    runs.push((run, config));
                }
            }
        }
    }
    Ok(runs)
}

/// Every list in `table` (nested tables walked), as (dotted key, values).
fn list_axes(table: &Table, prefix: &str, axes: &mut Vec<(String, Vec<Value>)>) {
    for (key, value) in table {
        match value {
            Value::Array(values) => axes.push((format!("{prefix}{key}"), values.clone())),
            Value::Table(inner) => list_axes(inner, &format!("{prefix}{key}."), axes),
            _ => {}
        }
    }
}

/// Every combination of one value per axis (one empty combination without axes).
fn product(axes: &[(String, Vec<Value>)]) -> Vec<Vec<Value>> {
    axes.iter().fold(vec![Vec::new()], |combos, (_, values)| {
        combos.iter().flat_map(|combo| values.iter().map(move |v| [combo.clone(), vec![v.clone()]].concat())).collect()
    })
}

fn set(table: &mut Table, dotted: &str, value: Value) {
    match dotted.split_once('.') {
        Some((head, rest)) => {
            if let Some(Value::Table(inner)) = table.get_mut(head) {
                set(inner, rest, value);
            }
        }
        None => {
            table.insert(dotted.into(), value);
        }
    }
}

fn value_name(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Each run's folder with its resolved config, and the manifest; a folder that already holds a run
/// of another config is refused, so that a sweep file changed by mistake cannot mix runs. Configs
/// are compared as configs, not as text: a folder written before a key with a default existed
/// holds the same config as one that writes that key.
fn write(out: &Path, runs: &[(SweepRun, TrainConfig)]) -> Result<()> {
    for (run, config) in runs {
        if let Ok(existing) = std::fs::read_to_string(out.join(&run.name).join(RUN_CONFIG)) {
            if TrainConfig::from_toml(&existing).ok().as_ref() != Some(config) {
                bail!("{} holds run {} with another config: choose another --out, or remove it", out.display(), run.name);
            }
        }
    }
    for (run, config) in runs {
        let dir = out.join(&run.name);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        persist::write_atomic(&dir.join(RUN_CONFIG), config.to_toml().as_bytes())?;
    }
    let manifest: Vec<&SweepRun> = runs.iter().map(|(run, _)| run).collect();
    persist::write_atomic(&out.join(MANIFEST), serde_json::to_string_pretty(&manifest)?.as_bytes())
}

pub fn read_manifest(dir: &Path) -> Result<Vec<SweepRun>> {
    let path = dir.join(MANIFEST);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {} (is {} a sweep's folder?)", path.display(), dir.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}", path.display()))
}

/// A command that runs this very binary. On Linux its program is `/proc/self/exe`, which runs it
/// even after a build has replaced its file: a sweep that outlives a rebuild starts each of its runs
/// with the code it started with, where the file's path would name a binary that is gone. Its
/// argv[0] stays this process's, for `ps` and the trainer's messages.
fn this_binary() -> Result<Command> {
    #[cfg(target_os = "linux")]
    {
        let own = Path::new("/proc/self/exe");
        if own.exists() {
            let mut command = Command::new(own);
            if let Some(name) = std::env::args_os().next() {
                std::os::unix::process::CommandExt::arg0(&mut command, name);
            }
            return Ok(command);
        }
    }
    Ok(Command::new(std::env::current_exe().context("finding the train binary")?))
}

/// The trainer's command line for one run: resume it when it has started, else start it.
fn task(dir: &Path, run: &SweepRun) -> Result<Command> {
    let mut command = this_binary()?;
    if dir.join(crate::config::RUN_CONFIG_FILE).exists() {
        command.arg("--resume").arg(dir);
    } else {
        command.args(["--game", run.game.name(), "--preset", &run.preset, "--config"]).arg(dir.join(RUN_CONFIG)).arg("--out").arg(dir);
    }
    command.arg("--quiet");
    Ok(command)
}

/// Runs every unfinished run here, `parallel` at a time, the cores split between them.
///
/// A run another trainer holds (another sweep of the same folder, here or on a machine that shares
/// it) is left to it and the next one taken, so two sweeps of one folder split its runs; each run is
/// looked at again just before it starts, so a run taken meanwhile is not started twice.
///
/// Ctrl-C or SIGTERM stops the sweep as it stops `train`: each running run is passed the signal and
/// stops with a checkpoint of its step, no run starts after it, and the same command continues the
/// sweep. The runs sit in process groups of their own, so that a terminal's Ctrl-C reaches each of
/// them once, from the sweep (a second signal would end a run before its checkpoint). A run stopped
/// by a signal sent to it alone also starts no further run.
fn run_local(out: &Path, runs: &[SweepRun], parallel: usize) -> Result<ExitCode> {
    crate::interrupt::install();
    // QRL_THREADS, when set, is each run's: two sweeps side by side on one machine can share it.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = crate::threads::requested()?.unwrap_or((cores / parallel).max(1));
    let todo: Vec<&SweepRun> = runs.iter().filter(|run| state(&out.join(&run.name)).map_or(true, |s| !s.is_done())).collect();
    let bar = ProgressBar::new(runs.len() as u64);
    bar.set_style(ProgressStyle::with_template("runs {pos}/{len} done  {msg}").expect("a valid template"));
    bar.set_position((runs.len() - todo.len()) as u64);
    let mut queue = todo.into_iter();
    let mut running: Vec<(String, std::process::Child)> = Vec::new();
    let (mut failed, mut stopped, mut held) = (Vec::new(), Vec::new(), Vec::new());
    // The signal that stopped the sweep, and whether it was the sweep's own, passed on to its runs.
    let (mut stop_signal, mut passed_on): (Option<i32>, bool) = (None, false);
    loop {
        if let (false, Some(signal)) = (passed_on, crate::interrupt::requested()) {
            for (_, child) in &running {
                crate::interrupt::pass_on(child, signal);
            }
            stop_signal.get_or_insert(signal);
            passed_on = true;
        }
        while stop_signal.is_none() && running.len() < parallel {
            let Some(run) = queue.next() else { break };
            let dir = out.join(&run.name);
            if let Ok(RunState::Training { .. }) = state(&dir) {
                held.push(run.name.clone());
                continue;
            }
            let log = open_log(&dir)?;
            let mut command = task(&dir, run)?;
            command
                .env(qrl_core::parallel::THREADS_VARIABLE, threads.to_string())
                .stdout(log.try_clone()?)
                .stderr(log)
                .stdin(Stdio::null());
            #[cfg(unix)]
            std::os::unix::process::CommandExt::process_group(&mut command, 0);
            let child = command.spawn().with_context(|| format!("starting {}", run.name))?;
            running.push((run.name.clone(), child));
        }
        if running.is_empty() {
            break;
        }
        let names = running.iter().map(|(name, _)| name.as_str()).collect::<Vec<_>>().join(", ");
        bar.set_message(match (stop_signal, passed_on) {
            (None, _) => names,
            (Some(_), true) => format!("stopping: {names} writing a checkpoint"),
            (Some(_), false) => format!("{names}; no run starts after the stop of {}", stopped.join(", ")),
        });
        std::thread::sleep(std::time::Duration::from_millis(200));
        let mut still = Vec::new();
        for (name, mut child) in running {
            match child.try_wait()? {
                Some(status) => match status.code().and_then(crate::interrupt::stopped_by) {
                    Some(signal) => {
                        stop_signal.get_or_insert(signal);
                        stopped.push(name);
                    }
                    None if status.success() => bar.inc(1),
                    None => failed.push(name),
                },
                None => still.push((name, child)),
            }
        }
        running = still;
    }
    bar.finish_and_clear();
    if !failed.is_empty() {
        bail!("{} of {} runs failed: {} (each folder's {RUN_LOG} says why)", failed.len(), runs.len(), failed.join(", "));
    }
    if let Some(signal) = stop_signal {
        let which = match stopped.is_empty() {
            true => String::new(),
            false => format!(" ({} stopped with a checkpoint of its step)", stopped.join(", ")),
        };
        eprintln!("interrupted{which}: the same command continues the sweep in {}", out.display());
        return Ok(ExitCode::from(crate::interrupt::exit_code(signal)));
    }
    if !held.is_empty() {
        eprintln!(
            "{} of {} runs done in {}; another trainer holds {}, left to it",
            runs.len() - held.len(),
            runs.len(),
            out.display(),
            held.join(", ")
        );
        return Ok(ExitCode::SUCCESS);
    }
    eprintln!("{} runs done in {}", runs.len(), out.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    Pending,
    /// A trainer holds the run's folder now; its train.csv's last row was at `step`, at `steps_per_s`.
    Training {
        step: u64,
        steps_per_s: Option<f64>,
    },
    Stopped {
        step: u64,
    },
    Done,
    /// Ended at `step` by `stop_dead_after`: its conv stack had been dead since env step `since`.
    StackDied {
        step: u64,
        since: u64,
    },
    Failed(String),
}

impl RunState {
    /// Whether the run has ended as its config says it should: at `total_steps`, or earlier by
    /// `stop_dead_after`.
    pub fn is_done(&self) -> bool {
        matches!(self, RunState::Done | RunState::StackDied { .. })
    }
}

/// The environment step and speed of the last row of a run's train.csv, if it has one.
fn last_logged(dir: &Path) -> Option<(u64, Option<f64>)> {
    let table = CsvFile::read(&dir.join("train.csv")).ok()?;
    let row = table.rows.last()?;
    let step = table.number(row, table.column("env_step").ok()?).ok()??;
    let speed = table.column("steps_per_s").ok().and_then(|c| table.number(row, c).ok().flatten());
    Some((step as u64, speed))
}

/// What a run's folder says of it.
pub fn state(dir: &Path) -> Result<RunState> {
    if !dir.join(crate::config::RUN_CONFIG_FILE).exists() {
        return Ok(RunState::Pending);
    }
    if dir.join(persist::LOCK_FILE).exists() && persist::lock_run_folder(dir).is_err() {
        let (step, steps_per_s) = last_logged(dir).unwrap_or((0, None));
        return Ok(RunState::Training { step, steps_per_s });
    }
    let config = TrainConfig::read_run(dir)?;
    let step = persist::newest_checkpoint_step(dir).unwrap_or(0);
    if step >= config.total_steps {
        return Ok(RunState::Done);
    }
    if let Some(since) = stack_died_since(dir, &config) {
        return Ok(RunState::StackDied { step, since });
    }
    let last_error = std::fs::read_to_string(dir.join(RUN_LOG))
        .ok()
        .and_then(|log| log.lines().rev().find(|l| l.starts_with("error:")).map(String::from));
    Ok(match last_error {
        Some(error) => RunState::Failed(error),
        None => RunState::Stopped { step },
    })
}

/// The env step since which the newest checkpoint's conv stack had been dead, when that ended the
/// run (`stop_dead_after`).
pub fn stack_died_since(dir: &Path, config: &TrainConfig) -> Option<u64> {
    if config.stop_dead_after == 0 {
        return None;
    }
    let (_, checkpoint) = persist::newest_checkpoint(dir)?;
    let counters = crate::state::read_counters(&std::fs::read(checkpoint.join(persist::STATE_FILE)).ok()?).ok()?;
    counters.dead_since_for(config.stop_dead_after)
}

/// Slurm's word on one task of a submitted sweep.
struct SlurmState {
    /// PENDING, RUNNING, TIMEOUT, ... (without sacct's "by <uid>").
    state: String,
    /// In the queue (`squeue`'s word) rather than finished (`sacct`'s).
    queued: bool,
}

/// Slurm's word on each task of the sweep's job array, by task index, when the sweep was submitted:
/// `squeue`'s while a task is queued or running, else `sacct`'s last record of it (a requeued task
/// has several) where the cluster keeps accounting. Empty where neither answers.
fn slurm_states(dir: &Path) -> std::collections::HashMap<usize, SlurmState> {
    let mut states = std::collections::HashMap::new();
    let Ok(job) = std::fs::read_to_string(dir.join("slurm-job")) else { return states };
    let job = job.trim();
    let answer = |program: &str, args: &[&str]| {
        Command::new(program)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let finished = answer("sacct", &["-n", "-P", "-X", "-j", job, "-o", "JobID,State"]).unwrap_or_default();
    let queued = answer("squeue", &["-h", "-r", "-j", job, "-o", "%i|%T"]).unwrap_or_default();
    for (text, in_queue) in [(finished, false), (queued, true)] {
        for (id, state) in text.lines().filter_map(|line| line.split_once('|')) {
            let Some(index) = id.rsplit_once('_').and_then(|(_, index)| index.parse().ok()) else { continue };
            let state = state.split_whitespace().next().unwrap_or_default().to_string();
            states.insert(index, SlurmState { state, queued: in_queue });
        }
    }
    states
}

/// `20 min` or `41.2 h`.
fn duration(seconds: f64) -> String {
    let hours = seconds / 3600.0;
    if hours < 1.0 {
        format!("{:.0} min", hours * 60.0)
    } else {
        format!("{hours:.1} h")
    }
}

/// The runs of a sweep counted by state, and the environment steps they have left.
#[derive(Default)]
struct Tally {
    done: usize,
    training: usize,
    waiting: usize,
    failed: usize,
    steps_left: u64,
    /// The runs training now, together.
    steps_per_s: f64,
}

impl Tally {
    fn add(&mut self, state: &RunState, total_steps: u64) {
        match state {
            RunState::Done | RunState::StackDied { .. } => self.done += 1,
            RunState::Training { step, steps_per_s } => {
                self.training += 1;
                self.steps_left += total_steps.saturating_sub(*step);
                self.steps_per_s += steps_per_s.unwrap_or(0.0);
            }
            RunState::Stopped { step } => {
                self.waiting += 1;
                self.steps_left += total_steps.saturating_sub(*step);
            }
            RunState::Pending => {
                self.waiting += 1;
                self.steps_left += total_steps;
            }
            // Left out of the steps: a failed run trains no further until it is mended.
            RunState::Failed(_) => self.failed += 1,
        }
    }

    /// `2 training, 3 to go, 0 done, 0 failed: 17.4M environment steps left, about 41 h at the 117
    /// steps/s of the runs training now`: the estimate holds while as many runs train side by side.
    fn summary(&self) -> String {
        let mut line = format!(
            "{} training, {} to go, {} done, {} failed: {} environment steps left",
            self.training,
            self.waiting,
            self.done,
            self.failed,
            if self.steps_left >= 1_000_000 { format!("{:.1}M", self.steps_left as f64 / 1e6) } else { self.steps_left.to_string() }
        );
        if self.steps_left > 0 && self.steps_per_s > 0.0 {
            let time = duration(self.steps_left as f64 / self.steps_per_s);
            line += &format!(", about {time} at the {:.0} steps/s of the runs training now", self.steps_per_s);
        }
        line
    }
}

fn status(dir: &Path) -> Result<()> {
    let slurm = slurm_states(dir);
    let mut tally = Tally::default();
    for (index, run) in read_manifest(dir)?.into_iter().enumerate() {
        let folder = state(&dir.join(&run.name))?;
        tally.add(&folder, run.total_steps);
        // Read while the run writes: a half-written last line shows no means rather than an error.
        let returns = match crate::table::figures(&dir.join(&run.name)) {
            Ok(Some(figures)) => format!("mean_10 {:.1}, best {:.1}", figures.final_mean, figures.best_mean),
            _ => String::new(),
        };
        let task = slurm.get(&index);
        if let Some(SlurmState { state, queued: true }) = task {
            if state != "RUNNING" {
                println!("{:<40} {returns:<24} {} in Slurm", run.name, state.to_lowercase());
                continue;
            }
        }
        let mut line = match &folder {
            RunState::Pending => "pending".to_string(),
            RunState::Training { step, steps_per_s } => {
                let left = run.total_steps.saturating_sub(*step) as f64;
                let speed = match steps_per_s {
                    Some(v) if *v > 0.0 => format!(", {v:.0} steps/s: about {} to go", duration(left / v)),
                    Some(v) => format!(", {v:.0} steps/s"),
                    None => String::new(),
                };
                format!("training at step {step} of {}{speed}", run.total_steps)
            }
            RunState::Stopped { step } => format!("stopped at step {step} of {}", run.total_steps),
            RunState::Done => "done".to_string(),
            RunState::StackDied { step, since } => {
                format!("done at step {step} of {}: its conv stack was dead from step {since} (stop_dead_after)", run.total_steps)
            }
            RunState::Failed(error) => format!("failed: {error}"),
        };
        // Why a task that left the queue left its run unfinished: a time limit, memory, a node.
        if let Some(SlurmState { state, queued: false }) = task {
            if !folder.is_done() && state != "COMPLETED" {
                line.push_str(&format!(" (Slurm: {})", state.to_lowercase()));
            }
        }
        println!("{:<40} {returns:<24} {line}", run.name);
    }
    println!("{}", tally.summary());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tally_counts_the_steps_left_and_times_them_at_the_speed_of_the_runs_training_now() {
        let mut tally = Tally::default();
        for (state, total) in [
            (RunState::Training { step: 1_000_000, steps_per_s: Some(50.0) }, 4_000_000),
            (RunState::Training { step: 1_000_000, steps_per_s: Some(70.0) }, 4_000_000),
            (RunState::Pending, 4_000_000),
            (RunState::Stopped { step: 2_000_000 }, 4_000_000),
            (RunState::Done, 4_000_000),
            (RunState::StackDied { step: 300_000, since: 100_000 }, 4_000_000),
            (RunState::Failed("a damaged state".into()), 4_000_000),
        ] {
            tally.add(&state, total);
        }
        // 3M + 3M + 4M + 2M steps at 120 steps/s: 27.8 hours.
        assert_eq!(
            tally.summary(),
            "2 training, 2 to go, 2 done, 1 failed: 12.0M environment steps left, about 27.8 h at the 120 steps/s of the runs training now"
        );
        let mut nearly = Tally::default();
        nearly.add(&RunState::Training { step: 3_880_000, steps_per_s: Some(100.0) }, 4_000_000);
        assert!(nearly.summary().ends_with("120000 environment steps left, about 20 min at the 100 steps/s of the runs training now"));
        let mut stopped = Tally::default();
        stopped.add(&RunState::Stopped { step: 0 }, 1_500);
        assert_eq!(stopped.summary(), "0 training, 1 to go, 0 done, 0 failed: 1500 environment steps left", "no speed, no time");
    }
}
