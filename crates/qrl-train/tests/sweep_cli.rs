//! `train sweep`: a sweep file expands to the product of its lists, every run's config is checked
//! before anything is written, `--local` runs them all here, and `train sweep status` reads each
//! run's state back from its folder.

mod common;

use common::{kill_conv_stack, train, SMALL_RUN};
use qrl_train::sweep::{plan, read_manifest, state, RunState};
use std::fs;

/// `common::SMALL_RUN` as a sweep's config keys (`--warmup-steps 300` is `warmup_steps = 300`),
/// for 1,500 steps.
fn small_run() -> String {
    let flags: Vec<&str> = SMALL_RUN.iter().copied().filter(|&flag| flag != "--quiet").collect();
    let keys: String =
        flags.chunks(2).map(|pair| format!("{} = {}\n", pair[0].trim_start_matches("--").replace('-', "_"), pair[1])).collect();
    format!("total_steps = 1500\n{keys}")
}

#[test]
fn a_sweep_is_the_product_of_its_lists_and_each_run_has_its_config() {
    let text = "games = [\"pong\", \"breakout\"]\npresets = [\"q-baseline\", \"c-baseline\"]\nseeds = [1, 2, 3]\n\
                [config]\ntotal_steps = 5000\nlr.post = [0.001, 0.01]\n";
    let runs = plan(text).unwrap();
    assert_eq!(runs.len(), 2 * 2 * 3 * 2);
    let (run, config) = &runs[1];
    assert_eq!(run.name, "pong-q-baseline-seed1-lr.post=0.01");
    assert_eq!((config.seed, config.preset.as_str(), config.total_steps, config.dqn.lr.post), (1, "q-baseline", 5000, 0.01));
    let (last, config) = runs.last().unwrap();
    assert_eq!(last.name, "breakout-c-baseline-seed3-lr.post=0.01");
    assert_eq!((config.game.name(), config.seed), ("breakout", 3));
    let names: std::collections::HashSet<&str> = runs.iter().map(|(r, _)| r.name.as_str()).collect();
    assert_eq!(names.len(), runs.len(), "every run has its own folder");
}

#[test]
fn the_papers_table_is_fourteen_settings_five_seeds_two_games_at_the_papers_budget() {
    let runs = plan(include_str!("../../../sweeps/paper-table.toml")).unwrap();
    assert_eq!(runs.len(), 14 * 5 * 2);
    let presets: std::collections::BTreeSet<&str> = runs.iter().map(|(r, _)| r.preset.as_str()).collect();
    let known: std::collections::BTreeSet<&str> =
        qrl_train::config::PRESETS.iter().map(|(name, _)| *name).filter(|&n| n != "mnih").collect();
    assert_eq!(presets, known, "every setting of the paper's table but the classical mnih network");
    for (run, config) in &runs {
        let budget = match config.game.name() {
            "pong" => 4_000_000,
            _ => 10_000_000,
        };
        assert_eq!(run.total_steps, budget, "{}", run.name);
    }
}

/// Issue 37's sweeps: the paper's seeds (five; three classical) and budget, in the paper's game, each
/// run checkpointed often enough to lose little of a session.
#[test]
fn the_reproduction_sweeps_train_their_seeds_to_the_papers_budget() {
    let sweeps = [
        (include_str!("../../../sweeps/reproduce-pong.toml"), "pong", "q-baseline", 5, 4_000_000),
        (include_str!("../../../sweeps/reproduce-pong-classical.toml"), "pong", "c-baseline", 3, 4_000_000),
        (include_str!("../../../sweeps/reproduce-breakout.toml"), "breakout", "q-baseline", 2, 10_000_000),
    ];
    for (text, game, preset, seeds, budget) in sweeps {
        let runs = plan(text).unwrap();
        let seen: Vec<u64> = runs.iter().map(|(_, config)| config.seed).collect();
        assert_eq!(seen, (1..=seeds).collect::<Vec<u64>>(), "{game} {preset}");
        for (run, config) in &runs {
            assert_eq!((config.game.name(), config.preset.as_str(), run.total_steps), (game, preset, budget), "{}", run.name);
            assert_eq!(config.checkpoint_every, 50_000, "{}", run.name);
        }
    }
}

#[test]
fn a_bad_sweep_file_is_refused_naming_the_problem() {
    let base = "games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [1]\n";
    for (text, expected) in [
        (format!("{base}[config]\nbatch_sise = 8\n"), "unknown key `batch_sise`; did you mean `batch_size`?"),
        (format!("{base}[config]\nbatch_size = [8, \"many\"]\n"), "batch_size"),
        ("games = [\"pong\"]\npresets = [\"q-9\"]\nseeds = [1]\n".to_string(), "unknown preset \"q-9\""),
        ("games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = []\n".to_string(), "`seeds` is empty"),
        ("games = [\"tetris\"]\npresets = [\"q-baseline\"]\nseeds = [1]\n".to_string(), "tetris"),
        (format!("{base}sed = 3\n"), "line 4: unknown field `sed`"),
        ("games = [\"pong\"]\nseeds = [1\n".to_string(), "line 2: unclosed array"),
        (format!("{base}[config]\nsteps = 5\n"), "unknown key `steps`; did you mean `total_steps`?"),
        (format!("{base}[per_game.tetris]\ntotal_steps = 5\n"), "\"tetris\" is not a game"),
        ("games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [1, 2, 1]\n".into(), "run pong-q-baseline-seed1 comes twice"),
        (format!("{base}[config]\nbatch_size = [8, 8]\n"), "run pong-q-baseline-seed1-batch_size=8 comes twice"),
        (format!("{base}[config]\ngame = \"breakout\"\n"), "[config] sets `game`: a sweep names its games in `games`"),
        (format!("{base}[config]\npreset = [\"c-baseline\"]\n"), "[config] sets `preset`: a sweep names its presets in `presets`"),
        (format!("{base}[per_game.pong]\nseed = 3\n"), "[per_game.pong] sets `seed`: a sweep names its seeds in `seeds`"),
    ] {
        let error = format!("{:#}", plan(&text).unwrap_err());
        assert!(error.contains(expected), "{text:?}: {error}");
    }
}

#[test]
fn local_runs_every_run_and_a_second_call_leaves_finished_runs_alone() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("tiny.toml");
    fs::write(&file, format!("games = [\"pong\"]\npresets = [\"q-baseline\", \"c-baseline\"]\nseeds = [4]\n[config]\n{}", small_run()))
        .unwrap();
    let out = dir.path().join("out");
    let (file, out_arg) = (file.to_str().unwrap(), out.to_str().unwrap());

    let written = train(&["sweep", file, "--out", out_arg]);
    assert!(written.status.success(), "{}", String::from_utf8_lossy(&written.stderr));
    let runs = read_manifest(&out).unwrap();
    assert_eq!(runs.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["pong-q-baseline-seed4", "pong-c-baseline-seed4"]);
    assert!(runs.iter().all(|r| state(&out.join(&r.name)).unwrap() == RunState::Pending));
    let table = String::from_utf8_lossy(&train(&["table", out_arg]).stdout).into_owned();
    assert!(table.contains("2 of 2 runs have not started") && !table.contains("fewer than 10 episodes"), "{table}");

    let ran = train(&["sweep", file, "--out", out_arg, "--local", "2"]);
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    for run in &runs {
        let folder = out.join(&run.name);
        assert_eq!(state(&folder).unwrap(), RunState::Done, "{}", run.name);
        let config = qrl_train::config::TrainConfig::read_run(&folder).unwrap();
        assert_eq!((config.preset.as_str(), config.seed, config.total_steps), (run.preset.as_str(), 4, 1500));
    }
    let status = train(&["sweep", "status", out_arg]);
    let text = String::from_utf8_lossy(&status.stdout);
    assert_eq!(text.lines().filter(|l| l.ends_with(" done")).count(), 2, "{text}");
    assert_eq!(text.lines().last(), Some("0 training, 0 to go, 2 done, 0 failed: 0 environment steps left"), "{text}");

    let episodes = fs::read(out.join("pong-q-baseline-seed4/episodes.csv")).unwrap();
    let again = train(&["sweep", file, "--out", out_arg, "--local", "2"]);
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(fs::read(out.join("pong-q-baseline-seed4/episodes.csv")).unwrap(), episodes, "a finished run is not trained again");

    // A folder written before a key with a default existed holds the same config.
    let kept = out.join("pong-q-baseline-seed4/sweep-run.toml");
    let text = fs::read_to_string(&kept).unwrap();
    assert!(text.contains("stop_dead_after = 0\n"), "{text}");
    fs::write(&kept, text.replace("stop_dead_after = 0\n", "")).unwrap();
    let older = train(&["sweep", file, "--out", out_arg, "--local", "2"]);
    assert!(older.status.success(), "{}", String::from_utf8_lossy(&older.stderr));

    // The same folder with another config is refused before anything changes.
    fs::write(
        dir.path().join("other.toml"),
        format!(
            "games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [4]\n[config]\n{}",
            small_run().replace("batch_size = 8", "batch_size = 16")
        ),
    )
    .unwrap();
    let other = train(&["sweep", dir.path().join("other.toml").to_str().unwrap(), "--out", out_arg]);
    let error = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success() && error.contains("holds run pong-q-baseline-seed4 with another config"), "{error}");
}

/// A run folder with its config and an episodes.csv whose 10-episode means are `means` (one
/// episode each, from the 10th on).
fn fake_run(dir: &std::path::Path, game: &str, preset: &str, seed: u64, means: &[f64]) {
    fake_run_with(dir, game, preset, seed, means, "");
}

/// [`fake_run`] with config keys (TOML, e.g. `shots = 10`) over the preset's; a run with any is
/// named `...-noisy`.
fn fake_run_with(dir: &std::path::Path, game: &str, preset: &str, seed: u64, means: &[f64], keys: &str) {
    let game: qrl_core::atari::Game = game.parse().unwrap();
    let mut config = qrl_train::config::resolve(Some(game), Some(preset), None, &toml::from_str(keys).unwrap()).unwrap();
    config.seed = seed;
    let folder = dir.join(format!("{game}-{preset}-seed{seed}{}", if keys.is_empty() { "" } else { "-noisy" }));
    fs::create_dir_all(&folder).unwrap();
    fs::write(folder.join("config.toml"), config.to_toml()).unwrap();
    let mut csv = String::from("episode,env_step,return,length,epsilon,mean_10,mean_100,wall_time\n");
    for k in 0..9 {
        csv.push_str(&format!("{},{},-21,100,1.0,-21.0,-21.0,1.0\n", k + 1, 100 * (k + 1)));
    }
    for (k, mean) in means.iter().enumerate() {
        csv.push_str(&format!("{},{},0,100,0.01,{mean},0.0,1.0\n", k + 10, 100 * (k + 10)));
    }
    fs::write(folder.join("episodes.csv"), csv).unwrap();
}

#[test]
fn the_table_gives_each_presets_mean_and_spread_over_seeds_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    fake_run(dir.path(), "pong", "q-baseline", 1, &[-21.0, 19.0, 17.0]); // final 17, best 19: learned
    fake_run(dir.path(), "pong", "q-baseline", 2, &[-21.0, 5.0, 9.0]); // final 9, best 9
    fake_run(dir.path(), "pong", "c-baseline", 1, &[3.0]);
    fake_run(dir.path(), "breakout", "q-baseline", 1, &[]); // fewer than 10 episodes: left out

    // Not a third seed of q-baseline: its circuit was read under noise and from shots.
    fake_run_with(dir.path(), "pong", "q-baseline", 1, &[-15.0], "shots = 1000\n[noise]\ndepolarizing = 0.001\nreadout = 0.01\n");
    let csv = dir.path().join("table.csv");
    let out = train(&["table", dir.path().to_str().unwrap(), "--csv", csv.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("| pong | q-baseline | 2 | 13.0 ± 4.0 | 14.0 ± 5.0 | 1/2 at 1100 | 1200 |"), "{text}");
    assert!(text.contains("| pong | c-baseline | 1 | 3.0 ± 0.0 | 3.0 ± 0.0 | 0/1 | 1000 |"), "{text}");
    assert!(
        text.contains("| pong | q-baseline --noise 0.001,0,0,0.01 --shots 1000 | 1 | -15.0 ± 0.0 | -15.0 ± 0.0 | 0/1 | 1000 |"),
        "{text}"
    );
    assert!(text.contains("1 of 5 runs have fewer than 10 episodes"), "{text}");
    let lower = train(&["table", dir.path().to_str().unwrap(), "--learned-pong", "9"]);
    let lower = String::from_utf8_lossy(&lower.stdout);
    assert!(
        lower.contains("| pong | q-baseline | 2 | 13.0 ± 4.0 | 14.0 ± 5.0 | 2/2 at 1100, 1200 |"),
        "each seed's first episode at 9: {lower}"
    );
    let table = fs::read_to_string(&csv).unwrap();
    let png = dir.path().join("presets.png");
    let plot = |by: &str| {
        let out = train(&["plot", dir.path().to_str().unwrap(), "--out", png.to_str().unwrap(), "--by", by]);
        assert!(out.status.success() && png.exists(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let by_preset = plot("preset");
    assert!(by_preset.contains("pong q-baseline (2 runs)") && by_preset.contains("pong c-baseline (1 run)"), "{by_preset}");
    assert!(by_preset.contains("pong q-baseline --noise 0.001,0,0,0.01 --shots 1000 (1 run)"), "{by_preset}");
    let by_run = plot("run");
    assert!(by_run.contains("pong-q-baseline-seed1 (1 run)") && by_run.contains("pong-q-baseline-seed2 (1 run)"), "{by_run}");
    assert!(table.starts_with("game,preset,seeds,final_mean,final_std,best_mean,best_std,learned,learned_at,steps\n"), "{table}");
    assert!(table.contains("pong,q-baseline,2,13.0,4.0,14.0,5.0,1/2,1100,1200\n"), "{table}");
    assert!(table.contains("pong,\"q-baseline --noise 0.001,0,0,0.01 --shots 1000\",1,-15.0,"), "the setting is one quoted field: {table}");
}

#[test]
fn a_dry_run_estimates_core_hours_from_train_bench_env() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("sweep.toml");
    fs::write(&file, "games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [1, 2]\n[config]\ntotal_steps = 3600\n").unwrap();
    let bench = dir.path().join("bench.jsonl");
    fs::write(&bench, "{\"game\":\"pong\",\"name\":\"env_step\",\"steps_per_s\":1000.0}\n{\"name\":\"train_loop\",\"steps_per_s\":2.0}\n")
        .unwrap();
    let args = |bench: &std::path::Path| {
        let out = train(&[
            "sweep",
            file.to_str().unwrap(),
            "--out",
            dir.path().join("out").to_str().unwrap(),
            "--dry-run",
            "--bench",
            bench.to_str().unwrap(),
        ]);
        (String::from_utf8_lossy(&out.stdout).to_string(), String::from_utf8_lossy(&out.stderr).to_string())
    };
    let cores = std::thread::available_parallelism().unwrap().get();
    // 7,200 steps at 2 a second on every core: one hour per core.
    let (stdout, _) = args(&bench);
    assert!(stdout.contains("2 runs, 7200 environment steps in all"), "{stdout}");
    assert!(stdout.contains(&format!("about {cores} core-hours at 2 steps/s on {cores} cores")), "{stdout}");
    assert!(!dir.path().join("out").exists(), "a dry run writes nothing");
    fs::write(&bench, "{\"name\":\"env_step\",\"steps_per_s\":1000.0}\n").unwrap();
    let (_, stderr) = args(&bench);
    assert!(stderr.contains("has no train_loop line"), "{stderr}");
}

/// Stand-ins for Slurm's commands on PATH, each printing `output` (sacct needs a cluster that keeps
/// accounting, which the one-node Slurm of scripts/slurm-test does not).
fn fake_slurm(bin: &std::path::Path, squeue: &str, sacct: &str) {
    use std::os::unix::fs::PermissionsExt;
    fs::create_dir_all(bin).unwrap();
    for (name, output) in [("squeue", squeue), ("sacct", sacct)] {
        let path = bin.join(name);
        fs::write(&path, format!("#!/bin/sh\nprintf '{output}'\n")).unwrap();
        fs::set_permissions(&path, fs::Permissions::from_mode(0o755)).unwrap();
    }
}

/// A Pong q-baseline sweep of small runs of `seeds` (e.g. "1, 2"), written for Slurm and not
/// submitted, in `dir/out`: a manifest whose runs have not started.
fn a_written_sweep(dir: &std::path::Path, seeds: &str) -> std::path::PathBuf {
    let file = dir.join("sweep.toml");
    fs::write(&file, format!("games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [{seeds}]\n[config]\n{}", small_run())).unwrap();
    let out = dir.join("out");
    let written = train(&["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--slurm", "--no-submit"]);
    assert!(written.status.success(), "{}", String::from_utf8_lossy(&written.stderr));
    out
}

#[test]
fn status_says_why_slurm_ended_a_task_that_left_its_run_unfinished() {
    let dir = tempfile::tempdir().unwrap();
    let out = a_written_sweep(dir.path(), "1, 2, 3");
    fs::write(out.join("slurm-job"), "77\n").unwrap();
    // Task 0 hit its time limit after a requeue, task 1 finished, task 2 waits in the queue.
    let bin = dir.path().join("bin");
    fake_slurm(&bin, "77_2|PENDING\\n", "77_0|REQUEUED\\n77_0|TIMEOUT\\n77_1|COMPLETED\\n");
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["sweep", "status", out.to_str().unwrap()])
        .env("PATH", path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&status.stdout);
    let line = |run: &str| text.lines().find(|l| l.starts_with(run)).unwrap_or_else(|| panic!("no {run} in {text}")).to_string();
    assert!(line("pong-q-baseline-seed1").ends_with(" pending (Slurm: timeout)"), "{text}");
    assert!(line("pong-q-baseline-seed2").ends_with(" pending"), "{text}");
    assert!(line("pong-q-baseline-seed3").ends_with("pending in Slurm"), "{text}");
}

#[test]
fn status_gives_each_run_its_10_episode_means_and_a_training_one_its_time_to_go() {
    let dir = tempfile::tempdir().unwrap();
    let out = a_written_sweep(dir.path(), "1, 2, 3, 4");
    fake_run(&out, "pong", "q-baseline", 1, &[-21.0, 19.0, 17.0]);
    fake_run(&out, "pong", "q-baseline", 2, &[]); // nine episodes: no 10-episode mean yet
    fake_run(&out, "pong", "q-baseline", 4, &[-3.0]);
    let training = out.join("pong-q-baseline-seed4");
    fs::write(training.join("train.csv"), "env_step,updates,steps_per_s\n900,0,80.0\n1000,25,2.0\n").unwrap();
    let _trainer = qrl_train::persist::lock_run_folder(&training).unwrap();
    let status = train(&["sweep", "status", out.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&status.stdout);
    let line = |run: &str| text.lines().find(|l| l.starts_with(run)).unwrap_or_else(|| panic!("no {run} in {text}")).to_string();
    assert!(line("pong-q-baseline-seed1").contains(" mean_10 17.0, best 19.0 "), "{text}");
    assert!(!line("pong-q-baseline-seed2").contains("mean_10"), "{text}");
    assert!(line("pong-q-baseline-seed3").ends_with(" pending") && !line("pong-q-baseline-seed3").contains("mean_10"), "{text}");
    // 500 of its 1,500 steps left at 2 steps/s: 250 s.
    let four = line("pong-q-baseline-seed4");
    assert!(
        four.contains(" mean_10 -3.0, best -3.0 ") && four.ends_with("training at step 1000 of 1500, 2 steps/s: about 4 min to go"),
        "{text}"
    );
}

#[test]
fn the_table_evaluates_each_runs_newest_checkpoint_once_as_train_eval_does() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("breakout-c-baseline-seed1");
    let mut args = vec!["--game", "breakout", "--preset", "c-baseline", "--steps", "1800", "--out", run.to_str().unwrap()];
    args.extend_from_slice(common::SMALL_RUN);
    let trained = train(&args);
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    let checkpoint = run.join("checkpoints/step-00001800");
    let eval = train(&["eval", "--checkpoint", checkpoint.to_str().unwrap(), "--episodes", "2", "--json"]);
    let expected: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();

    let table = || {
        let out = train(&["table", dir.path().to_str().unwrap(), "--eval", "2"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let text = table();
    let mean = expected["mean"].as_f64().unwrap();
    assert!(mean < 40.0, "a run of 1800 steps does not play Breakout to 40: {mean}");
    assert!(text.contains(&format!(" {mean:.1} ± 0.0 (1/1, 0 learned) |")), "train eval's mean {mean} in\n{text}");
    let kept = fs::read_to_string(run.join("eval.jsonl")).unwrap();
    let line: serde_json::Value = serde_json::from_str(kept.lines().next().unwrap()).unwrap();
    assert_eq!((line["checkpoint_step"].as_u64(), &line["returns"]), (Some(1800), &expected["returns"]));
    assert_eq!(line["checkpoint"], "checkpoints/step-00001800", "named within the run, which may move");

    // Read back, not played again: a changed mean in the kept line is what the table shows.
    fs::write(run.join("eval.jsonl"), kept.replace(&format!("\"mean\":{}", line["mean"]), "\"mean\":123.0")).unwrap();
    assert!(table().contains(" 123.0 ± 0.0 (1/1, 1 learned) |"), "the kept evaluation is used, and reaches 40");
    let csv = dir.path().join("table.csv");
    let out = train(&["table", dir.path().to_str().unwrap(), "--eval", "2", "--csv", csv.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = fs::read_to_string(csv).unwrap();
    let (header, row) = (csv.lines().next().unwrap(), csv.lines().nth(1).unwrap());
    assert!(header.ends_with(",eval_mean,eval_std,evaluated,eval_learned") && row.ends_with(",123.0,0.0,1/1,1"), "{csv}");
    assert_eq!(fs::read_to_string(run.join("eval.jsonl")).unwrap().lines().count(), 1);
}

#[test]
fn the_table_plays_a_run_trained_under_noise_and_shots_as_it_was_trained() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("breakout-q-baseline-seed1-noisy");
    // Exploring all along (unlike SMALL_RUN), so that its 1800 steps hold the 10 episodes a run
    // needs to be in the table.
    let (noise, out) = ("0.001,0.01,0.0003,0.01", run.to_str().unwrap());
    let args = [
        "--game",
        "breakout",
        "--steps",
        "1800",
        "--noise",
        noise,
        "--shots",
        "10",
        "--out",
        out,
        "--quiet",
        "--warmup-steps",
        "300",
        "--batch-size",
        "8",
    ];
    let trained = train(&args);
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    let out = train(&["table", dir.path().to_str().unwrap(), "--eval", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let kept = fs::read_to_string(run.join("eval.jsonl")).unwrap();
    let line: serde_json::Value = serde_json::from_str(kept.lines().next().unwrap()).unwrap();
    assert_eq!(line["shots"], 10, "{line}");
    assert_eq!(line["noise"]["depolarizing_2q"], 0.01, "{line}");
}

#[test]
fn a_run_being_trained_shows_its_last_logged_step_and_speed() {
    let dir = tempfile::tempdir().unwrap();
    fake_run(dir.path(), "pong", "q-baseline", 1, &[]);
    let run = dir.path().join("pong-q-baseline-seed1");
    fs::write(run.join("train.csv"), "env_step,updates,steps_per_s\n1000,0,80.0\n2000,100,61.4\n").unwrap();
    let _trainer = qrl_train::persist::lock_run_folder(&run).unwrap();
    assert_eq!(state(&run).unwrap(), RunState::Training { step: 2000, steps_per_s: Some(61.4) });
}

/// A sweep file in `dir` of two Pong `q-baseline` runs (seeds 1 and 2) of 400 steps each.
fn two_short_runs(dir: &std::path::Path) -> std::path::PathBuf {
    let file = dir.join("two.toml");
    let config = small_run().replace("total_steps = 1500", "total_steps = 400");
    fs::write(&file, format!("games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [1, 2]\n[config]\n{config}")).unwrap();
    file
}

/// Each run of a local sweep works on its share of the cores, or on QRL_THREADS threads when that is
/// set (two sweeps side by side share a machine so), and says which as it starts; a QRL_THREADS that
/// is not a count is refused before anything is written.
#[test]
fn a_local_sweep_runs_on_its_share_of_the_cores_or_on_qrl_threads() {
    let dir = tempfile::tempdir().unwrap();
    let file = two_short_runs(dir.path());
    let sweep = |out: &std::path::Path, threads: Option<&str>| {
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_train"));
        command.args(["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--local", "2"]);
        match threads {
            Some(value) => command.env("QRL_THREADS", value),
            None => command.env_remove("QRL_THREADS"),
        };
        command.output().unwrap()
    };
    let cores = std::thread::available_parallelism().unwrap().get();
    for (asked, expected) in [(None, (cores / 2).max(1)), (Some("1"), 1), (Some("3"), 3)] {
        let out = dir.path().join(format!("out-{}", asked.unwrap_or("unset")));
        let ran = sweep(&out, asked);
        assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
        for seed in [1, 2] {
            let log = fs::read_to_string(out.join(format!("pong-q-baseline-seed{seed}/train.log"))).unwrap();
            let first = log.lines().next().unwrap_or_default();
            let on = format!(", on {}", qrl_train::threads::count(expected));
            assert!(first.starts_with("training pong q-baseline") && first.ends_with(&on), "QRL_THREADS {asked:?}: {log}");
        }
    }
    let out = dir.path().join("out-bad");
    let refused = sweep(&out, Some("two"));
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("QRL_THREADS=\"two\" is not a thread count"), "{stderr}");
    assert!(!out.exists(), "nothing is written");
}

/// Two sweeps of one folder split its runs: a local sweep leaves a run another trainer holds to it,
/// trains the rest, and says which it left.
#[test]
fn a_local_sweep_leaves_a_run_another_trainer_holds_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = two_short_runs(dir.path());
    let out = dir.path().join("out");
    let (file, out_arg) = (file.to_str().unwrap(), out.to_str().unwrap());
    assert!(train(&["sweep", file, "--out", out_arg]).status.success());
    let held = out.join("pong-q-baseline-seed1");
    fs::copy(held.join("sweep-run.toml"), held.join(qrl_train::config::RUN_CONFIG_FILE)).unwrap();
    let _other_trainer = qrl_train::persist::lock_run_folder(&held).unwrap();

    let ran = train(&["sweep", file, "--out", out_arg, "--local", "2"]);
    let stderr = String::from_utf8_lossy(&ran.stderr);
    assert!(ran.status.success(), "{stderr}");
    assert!(stderr.contains("1 of 2 runs done") && stderr.contains("another trainer holds pong-q-baseline-seed1"), "{stderr}");
    assert_eq!(state(&out.join("pong-q-baseline-seed2")).unwrap(), RunState::Done);
    assert!(!held.join("train.log").exists(), "the held run was not started");
}

/// `train sweep FILE --out OUT --local 1`, started, its stderr to `stderr`.
#[cfg(unix)]
fn local_sweep(file: &std::path::Path, out: &std::path::Path, stderr: std::process::Stdio) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--local", "1"])
        .stderr(stderr)
        .spawn()
        .unwrap()
}

/// Sends `signal` to `pid`: a process this test started, or a child of one, not yet waited for.
#[cfg(unix)]
fn signal(pid: u32, signal: libc::c_int) {
    // SAFETY: kill() touches no memory of ours, and a pid not yet waited for names no other process.
    unsafe { libc::kill(pid as libc::pid_t, signal) };
}

/// A local sweep of two long runs, one at a time, its first run trained past step 750 (past the
/// periodic checkpoint at 600), `keys` added to its config: the sweep and the two runs' folders.
#[cfg(unix)]
fn a_sweep_training_its_first_run(dir: &std::path::Path, keys: &str) -> (std::process::Child, std::path::PathBuf, std::path::PathBuf) {
    let file = dir.join("long.toml");
    let config = small_run().replace("total_steps = 1500", "total_steps = 1000000") + keys;
    fs::write(&file, format!("games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [5, 6]\n[config]\n{config}")).unwrap();
    let out = dir.join("out");
    let mut sweep = local_sweep(&file, &out, std::process::Stdio::piped());
    let first = out.join("pong-q-baseline-seed5");
    // latent.csv's third row is written at step 750.
    let latent_rows = || fs::read_to_string(first.join("latent.csv")).map_or(0, |t| t.lines().count().saturating_sub(1));
    while latent_rows() < 3 {
        assert!(sweep.try_wait().unwrap().is_none(), "the sweep ended early");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    (sweep, first, out.join("pong-q-baseline-seed6"))
}

/// Waits for the sweep; its exit code and stderr. A run that starts meanwhile fails the test at
/// once (the sweep and its trainers killed) instead of training on.
#[cfg(unix)]
fn ended(mut sweep: std::process::Child, must_not_start: &std::path::Path) -> (Option<i32>, String) {
    use std::io::Read;
    let status = loop {
        if let Some(status) = sweep.try_wait().unwrap() {
            break status;
        }
        if must_not_start.join(qrl_train::config::RUN_CONFIG_FILE).exists() {
            #[cfg(target_os = "linux")]
            for trainer in children_of(sweep.id()) {
                signal(trainer, libc::SIGKILL);
            }
            sweep.kill().unwrap();
            panic!("{} started after the stop", must_not_start.display());
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    let mut stderr = String::new();
    sweep.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    (status.code(), stderr)
}

/// The step a run says it stopped at with a checkpoint, as `train` does on Ctrl-C.
#[cfg(unix)]
fn stopped_at(run: &std::path::Path) -> u64 {
    let log = fs::read_to_string(run.join("train.log")).unwrap();
    log.split("interrupted at step ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the run stopped at a checkpoint, not by a kill: {log}"))
}

/// Ctrl-C on a local sweep reaches its running run once, which stops with a checkpoint of its step
/// as `train` does; the sweep waits for it, starts no other run, and exits as the trainer does.
#[cfg(unix)]
#[test]
fn ctrl_c_stops_a_local_sweep_at_its_runs_checkpoints_and_starts_no_other() {
    let dir = tempfile::tempdir().unwrap();
    let (sweep, first, second) = a_sweep_training_its_first_run(dir.path(), "");
    signal(sweep.id(), libc::SIGINT);
    let (code, stderr) = ended(sweep, &second);
    assert_eq!(code, Some(130), "{stderr}");
    assert!(stderr.contains("interrupted (pong-q-baseline-seed5 stopped with a checkpoint of its step)"), "{stderr}");
    let step = stopped_at(&first);
    assert!(step >= 750, "stopped at {step}");
    assert_eq!(state(&first).unwrap(), RunState::Stopped { step }, "the run ended, its newest checkpoint the step it stopped at");
    assert_eq!(state(&second).unwrap(), RunState::Pending, "no run starts after Ctrl-C");
}

/// The processes whose parent is `pid`, from /proc.
#[cfg(target_os = "linux")]
fn children_of(pid: u32) -> Vec<u32> {
    let parent = |stat: &str| stat.rsplit_once(") ").and_then(|(_, rest)| rest.split(' ').nth(1)?.parse::<u32>().ok());
    fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|entry| entry.file_name().to_str()?.parse::<u32>().ok())
        .filter(|child| fs::read_to_string(format!("/proc/{child}/stat")).ok().as_deref().and_then(parent) == Some(pid))
        .collect()
}

/// A run of a local sweep stopped on its own (SIGTERM to its trainer) is a stop too: the sweep starts
/// no run after it.
#[cfg(target_os = "linux")]
#[test]
fn a_run_stopped_on_its_own_starts_no_other_run_of_the_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let (sweep, first, second) = a_sweep_training_its_first_run(dir.path(), "");
    let trainers = children_of(sweep.id());
    assert_eq!(trainers.len(), 1, "one run at a time: {trainers:?}");
    signal(trainers[0], libc::SIGTERM);
    let (code, stderr) = ended(sweep, &second);
    assert_eq!(code, Some(143), "{stderr}");
    assert_eq!(state(&first).unwrap(), RunState::Stopped { step: stopped_at(&first) });
    assert_eq!(state(&second).unwrap(), RunState::Pending, "{stderr}");
}

/// A run that `stop_dead_after` ended is done for the sweep: the sweep goes on to its next run, and
/// `sweep status` says why the run ended before its total_steps.
#[cfg(unix)]
#[test]
fn a_run_its_dead_conv_stack_ended_is_done_and_the_sweep_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let (sweep, first, second) = a_sweep_training_its_first_run(dir.path(), "stop_dead_after = 300\n");
    signal(sweep.id(), libc::SIGINT);
    let (code, stderr) = ended(sweep, &second);
    assert_eq!(code, Some(130), "{stderr}");
    let stopped = stopped_at(&first);
    kill_conv_stack(&first);

    let file = dir.path().join("long.toml");
    let out = dir.path().join("out");
    let mut again = local_sweep(&file, &out, std::process::Stdio::null());
    // Stopped once its second run logs a row, so that the trainer catches the signal.
    let logged = || fs::read_to_string(second.join("train.csv")).map_or(0, |t| t.lines().count()) >= 2;
    while !logged() {
        assert!(again.try_wait().unwrap().is_none(), "the sweep ended before its second run");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    signal(again.id(), libc::SIGINT);
    assert_eq!(again.wait().unwrap().code(), Some(130));

    let RunState::StackDied { step, since } = state(&first).unwrap() else { panic!("{:?}", state(&first)) };
    // Its first update after the stop is dead; it learns every 4 steps.
    assert!(since > stopped && since <= stopped + 4 && step == since + 300, "stopped at {stopped}: dead from {since}, ended at {step}");
    let status = String::from_utf8_lossy(&train(&["sweep", "status", out.to_str().unwrap()]).stdout).into_owned();
    let line = format!("done at step {step} of 1000000: its conv stack was dead from step {since} (stop_dead_after)");
    assert!(status.lines().any(|l| l.starts_with("pong-q-baseline-seed5") && l.ends_with(&line)), "{status}");
}

/// A local sweep outlives a rebuild of its binary: the runs it starts after the file was replaced
/// run the binary it started with.
#[cfg(target_os = "linux")]
#[test]
fn a_local_sweep_starts_its_runs_after_its_binary_was_rebuilt() {
    let dir = tempfile::tempdir().unwrap();
    let binary = dir.path().join("train");
    fs::copy(env!("CARGO_BIN_EXE_train"), &binary).unwrap();
    let file = dir.path().join("two.toml");
    fs::write(&file, format!("games = [\"pong\"]\npresets = [\"q-baseline\"]\nseeds = [1, 2]\n[config]\n{}", small_run())).unwrap();
    let out = dir.path().join("out");
    let sweep = std::process::Command::new(&binary)
        .args(["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--local", "1"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let first = out.join("pong-q-baseline-seed1");
    while !first.join(qrl_train::config::RUN_CONFIG_FILE).exists() {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // As cargo does: the new build is a new file under the old name.
    fs::remove_file(&binary).unwrap();
    fs::write(&binary, "#!/bin/sh\nexit 3\n").unwrap();
    let output = sweep.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    for seed in [1, 2] {
        assert_eq!(state(&out.join(format!("pong-q-baseline-seed{seed}"))).unwrap(), RunState::Done, "seed {seed}");
    }
}
