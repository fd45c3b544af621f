//! `train` as a user runs it: a short run, its files, resuming it, reproducing it, evaluating it.

mod common;

use common::{kill_conv_stack, train, SMALL_RUN};
use std::path::Path;
use std::process::{Command, Output};
use std::sync::LazyLock;

fn ok(out: Output) -> String {
    assert!(out.status.success(), "train failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// A small Breakout run: random Breakout episodes are short, so it sees several.
static SMALL: LazyLock<Vec<&str>> = LazyLock::new(|| [&["--game", "breakout"], SMALL_RUN].concat());

/// `train eval --json` of two episodes per checkpoint: a line each.
fn eval_two_episodes(checkpoints: &[&str], flags: &[&str]) -> Vec<serde_json::Value> {
    let out = ok(train(&[&["eval", "--episodes", "2", "--json", "--checkpoint"], checkpoints, flags].concat()));
    out.lines().map(|line| serde_json::from_str(line).unwrap()).collect()
}

fn small_run(dir: &Path, seed: &str, steps: &str) {
    let out = dir.to_str().unwrap();
    ok(train(&[&SMALL[..], &["--seed", seed, "--steps", steps, "--out", out]].concat()));
}

/// A trainer started in the background, killed when dropped, so that a failing test leaves no
/// process behind. Its stderr is the test's, so that a trainer that fails says why.
struct Background(std::process::Child);

impl Background {
    fn start(args: &[&str]) -> Self {
        Self(Command::new(env!("CARGO_BIN_EXE_train")).args(args).spawn().expect("train starts"))
    }
    fn running(&mut self) -> bool {
        self.0.try_wait().unwrap().is_none()
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        let _ = self.0.kill(); // SIGKILL
        let _ = self.0.wait();
    }
}

/// The CSV without the columns that measure time.
fn table(path: &Path, drop: &[&str]) -> Vec<Vec<String>> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let header = reader.headers().unwrap().clone();
    let keep: Vec<usize> = (0..header.len()).filter(|&i| !drop.contains(&&header[i])).collect();
    reader.records().map(|row| keep.iter().map(|&i| row.as_ref().unwrap()[i].to_string()).collect()).collect()
}

fn episodes(dir: &Path) -> Vec<Vec<String>> {
    table(&dir.join("episodes.csv"), &["wall_time"])
}

fn train_rows(dir: &Path) -> Vec<Vec<String>> {
    table(&dir.join("train.csv"), &["wall_time", "steps_per_s"])
}

fn latent_rows(dir: &Path) -> Vec<Vec<String>> {
    table(&dir.join("latent.csv"), &[])
}

/// How many rows a running trainer has written to latent.csv so far (0 before it exists).
fn latent_rows_written(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("latent.csv")).map_or(0, |t| t.lines().count().saturating_sub(1))
}

#[test]
fn a_resumed_run_continues_exactly_and_a_seed_reproduces() {
    let root = tempfile::tempdir().unwrap();
    let (whole, again, stopped, other) =
        (root.path().join("whole"), root.path().join("again"), root.path().join("stopped"), root.path().join("other"));
    small_run(&whole, "5", "1500");
    small_run(&again, "5", "1500");
    small_run(&other, "6", "1500");
    small_run(&stopped, "5", "600");
    // A run killed after its checkpoint at 600 has logged rows past it; resuming must drop them.
    let append = |file: &str, row: &str| {
        let path = stopped.join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, format!("{text}{row}\n")).unwrap();
    };
    append("episodes.csv", "99,650,5,50,0.5,1,1,9.9");
    append("train.csv", "800,125,0.1,0.1,0,0,0,0.2,0.5,100,9.9");
    append("latent.csv", &format!("750{}", ",0.5".repeat(16)));
    let out = train(&["--resume", stopped.to_str().unwrap(), "--steps", "1500", "--quiet"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming"), "{}", String::from_utf8_lossy(&out.stderr));
    ok(out);

    assert!(episodes(&whole).len() >= 4, "a 1500-step random Breakout run has several episodes");
    assert_eq!(episodes(&again), episodes(&whole), "the same seed gives the same episodes");
    assert_eq!(train_rows(&again), train_rows(&whole));
    assert_ne!(episodes(&other), episodes(&whole), "another seed gives other episodes");
    assert_eq!(episodes(&stopped), episodes(&whole), "resuming loses nothing and repeats nothing");
    assert_eq!(train_rows(&stopped), train_rows(&whole));
    assert_eq!(latent_rows(&stopped), latent_rows(&whole));
    assert_eq!(latent_rows(&again), latent_rows(&whole));
    // Every 250 steps the 16 latent features of the observation then (hybrid 4x4).
    let latent = latent_rows(&whole);
    assert_eq!(latent.iter().map(|r| r[0].as_str()).collect::<Vec<_>>(), ["250", "500", "750", "1000", "1250", "1500"]);
    for row in &latent {
        let values: Vec<f64> = row[1..].iter().map(|v| v.parse().unwrap()).collect();
        assert!(values.len() == 16 && values.iter().all(|v| v.is_finite()), "{row:?}");
    }
    assert_ne!(latent[0][1..], latent[5][1..], "other observations, another network: other features");
    let figure = root.path().join("latent.png");
    ok(train(&["plot", "--latent", whole.to_str().unwrap(), other.to_str().unwrap(), "--out", figure.to_str().unwrap()]));
    assert!(std::fs::read(&figure).unwrap().starts_with(b"\x89PNG"), "the figure is a PNG");
    std::fs::remove_file(other.join("latent.csv")).unwrap();
    let out = train(&["plot", "--latent", other.to_str().unwrap(), "--out", figure.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("has no latent.csv"), "{}", String::from_utf8_lossy(&out.stderr));
    let model = |d: &Path| std::fs::read(d.join("checkpoints/latest/model.safetensors")).unwrap();
    let first_difference =
        |a: &[u8], b: &[u8]| a.iter().zip(b).position(|(x, y)| x != y).or((a.len() != b.len()).then_some(a.len().min(b.len())));
    assert_eq!(first_difference(&model(&again), &model(&whole)), None, "the same seed ends with the very same weights");
    assert_eq!(first_difference(&model(&stopped), &model(&whole)), None, "the resumed run ends with the very same weights");
    assert!(std::fs::read_dir(stopped.join("tensorboard")).unwrap().count() == 2, "a new event file per session");

    let latest = whole.join("checkpoints/latest").to_str().unwrap().to_string();
    let [value] = &eval_two_episodes(&[&latest], &["--epsilon", "0.05"])[..] else { panic!("one checkpoint, one line") };
    assert_eq!(value["returns"].as_array().unwrap().len(), 2);
    assert_eq!((value["epsilon"].as_f64(), value["seed"].as_u64()), (Some(0.05), Some(0)), "the evaluation says how it was made");
    for key in ["mean", "std", "min", "max"] {
        assert!(value[key].is_number(), "{key}");
    }
    // Several checkpoints: one line each, each played on the same games as it would be alone.
    let checkpoints = ["step-00000600", "step-00001500"].map(|s| whole.join("checkpoints").join(s).to_str().unwrap().to_string());
    let lines = eval_two_episodes(&[&checkpoints[0], &checkpoints[1]], &["--epsilon", "0.05"]);
    assert_eq!(lines.iter().map(|l| l["checkpoint_step"].as_u64().unwrap()).collect::<Vec<_>>(), [600, 1500]);
    assert_eq!(lines[1]["returns"], value["returns"], "the last checkpoint (latest) scores as it did alone");
    assert_eq!(lines[1]["lengths"], value["lengths"]);
    let sticky = || eval_two_episodes(&[&checkpoints[1]], &["--sticky-actions", "0.25"]).remove(0);
    let (first, second) = (sticky(), sticky());
    assert_eq!(first["sticky_actions"], 0.25, "the evaluation says how it was made");
    assert_eq!((&first["returns"], &first["lengths"]), (&second["returns"], &second["lengths"]), "the same seed, the same sticky games");
    let bad = train(&["eval", "--checkpoint", &checkpoints[0], "/nonexistent/model.safetensors", "--json"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(bad.stdout.is_empty(), "a bad checkpoint is named before any is played");
    // Greedy, the emulator without sticky actions plays the same game every time; the cut is counted.
    // On hardware: under Skolik et al.'s noise and 100 shots, repeatable by seed.
    let hardware = ["--noise", "0.001,0.01,0.0003,0.01", "--shots", "100", "--max-steps", "300"];
    let noisy = eval_two_episodes(&[&latest], &hardware).remove(0);
    assert_eq!((noisy["noise"]["depolarizing_2q"].as_f64(), noisy["shots"].as_u64()), (Some(0.01), Some(100)), "{noisy}");
    assert_eq!(eval_two_episodes(&[&latest], &hardware).remove(0)["returns"], noisy["returns"], "the same seed, the same shots");
    for (flag, message) in [("0.1,2,0,0", "noise.depolarizing_2q must be a probability"), ("0.1,0.1", "expected four numbers")] {
        let out = train(&["eval", "--checkpoint", &latest, "--noise", flag]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.code() == Some(2) && stderr.contains(message), "{stderr}");
    }
    let greedy = eval_two_episodes(&[&latest], &["--epsilon", "0", "--max-steps", "200"]).remove(0);
    assert_eq!(greedy["lengths"], serde_json::json!([200, 200]), "{greedy}");
    assert_eq!(greedy["returns"][0], greedy["returns"][1], "{greedy}");
    assert_eq!((greedy["cut"].as_u64(), greedy["max_steps"].as_u64()), (Some(2), Some(200)), "{greedy}");
}

/// A run under hardware noise, and one under noise and shots, resumed from a checkpoint train
/// under them on, each network's shots drawn on from where they were: each ends with the very
/// weights of a run that never stopped.
#[test]
fn a_run_under_noise_and_shots_resumes_under_them_exactly() {
    let root = tempfile::tempdir().unwrap();
    for measurement in [&["--noise", "0.001,0.01,0.0003,0.01"][..], &["--noise", "0.001,0.01,0.0003,0.01", "--shots", "100"]] {
        let (whole, stopped) =
            (root.path().join(format!("whole{}", measurement.len())), root.path().join(format!("stopped{}", measurement.len())));
        for (dir, steps) in [(&whole, "900"), (&stopped, "500")] {
            let run = ["--seed", "5", "--steps", steps, "--out", dir.to_str().unwrap()];
            ok(train(&[&SMALL[..], measurement, &run].concat()));
        }
        ok(train(&["--resume", stopped.to_str().unwrap(), "--steps", "900", "--quiet"]));
        assert_eq!(train_rows(&stopped), train_rows(&whole), "{measurement:?}: the same losses and Q-values after the resume");
        let model = |d: &Path| std::fs::read(d.join("checkpoints/latest/model.safetensors")).unwrap();
        assert!(model(&stopped) == model(&whole), "{measurement:?}: the resumed run ends with the very same weights");
    }
}

#[test]
fn a_run_resumed_without_its_replay_memory_refills_it_before_it_learns() {
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("run");
    small_run(&run, "5", "600");
    std::fs::remove_file(run.join("checkpoints/step-00000600/replay.bin.gz")).unwrap();
    let out = train(&["--resume", run.to_str().unwrap(), "--steps", "1400", "--quiet"]);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(stderr.contains("has no replay memory; the resumed run refills it for 300 steps"), "{stderr}");
    ok(out);
    // `updates` is cumulative; SMALL learns every 4 steps once 300 frames are in memory.
    let updates: Vec<(u64, u64)> = train_rows(&run).iter().map(|r| (r[0].parse().unwrap(), r[1].parse().unwrap())).collect();
    let at = |step: u64| updates.iter().find(|(s, _)| *s == step).map(|(_, u)| *u).unwrap();
    assert_eq!(at(600), 75, "(600 - 300) / 4 updates before the checkpoint");
    assert_eq!(at(800), at(600), "no update while the memory refills: {updates:?}");
    assert!(at(1000) > at(800) && at(1400) - at(1000) == 100, "then learning every 4 steps again: {updates:?}");
}

#[test]
fn a_run_resumed_from_its_weights_alone_goes_on_from_their_step() {
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("run");
    small_run(&run, "5", "600");
    let before = episodes(&run);
    for file in ["state.safetensors", "replay.bin.gz"] {
        std::fs::remove_file(run.join("checkpoints/step-00000600").join(file)).unwrap();
    }
    let out = train(&["--resume", run.to_str().unwrap(), "--steps", "1400", "--quiet"]);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(stderr.contains("holds the weights only (no state.safetensors): the run goes on from step 600"), "{stderr}");
    assert!(stderr.contains("the replay memory refills for 300 steps"), "{stderr}");
    ok(out);
    let after = episodes(&run);
    assert_eq!(after[..before.len()], before[..], "the episodes before the checkpoint are kept");
    let next = &after[before.len()];
    assert_eq!(next[0], (before.len() + 1).to_string(), "episodes go on being counted: {next:?}");
    let (step, epsilon): (f64, f64) = (next[1].parse().unwrap(), next[4].parse().unwrap());
    // SMALL's schedule: from 1 to 0.01 over the 1000 steps after a warm-up of 300.
    let scheduled = 1.0 - 0.99 * (step - 300.0) / 1000.0;
    assert!(step > 600.0 && (epsilon - scheduled.max(0.01)).abs() < 2e-3, "epsilon goes on from step 600: {next:?}");
    let updates: Vec<(u64, u64)> = train_rows(&run).iter().map(|r| (r[0].parse().unwrap(), r[1].parse().unwrap())).collect();
    let at = |step: u64| updates.iter().find(|(s, _)| *s == step).map(|(_, u)| *u).unwrap();
    assert_eq!((at(600), at(800)), (75, 75), "updates are counted on, after the memory refilled: {updates:?}");
    assert_eq!(at(1400) - at(1000), 100, "{updates:?}");
}

#[test]
fn dry_run_prints_the_resolved_config_and_parameter_count() {
    let json = ok(train(&["--game", "pong", "--preset", "c-baseline", "--lr-post", "0.01", "--dry-run", "--json"]));
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(value["parameters"], 138_419);
    assert_eq!(value["model"], "classical");
    assert_eq!(value["lr"]["post"], 0.01);
    assert_eq!(value["total_steps"], 1_000_000);
    let text = ok(train(&["--game", "breakout", "--dry-run"]));
    assert!(text.contains("total_steps = 2500000") && text.contains("# parameters: 128251"), "{text}");
}

#[test]
fn bad_runs_exit_2_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("c.toml");
    for (contents, message) in [
        ("batch_sise = 3", "unknown key `batch_sise`; did you mean `batch_size`?"),
        ("total_steps = -1", "total_steps must be a whole number >= 0, got -1"),
        ("[lr]\npost = -1.0", "lr.post must be a number >= 0"),
        ("qubits = 0", "qubits must be between 1 and 12"),
        ("total_steps = 10\nthis is not toml", "the config file is not valid TOML: line 2: "),
    ] {
        std::fs::write(&config, contents).unwrap();
        let out = train(&["--game", "pong", "--config", config.to_str().unwrap(), "--dry-run"]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{contents}: {stderr}");
        assert!(stderr.contains(message), "{contents}: {stderr}");
    }
    let refused = dir.path().join("refused");
    let out = train(&["--game", "pong", "--seed", "2147483648", "--steps", "10", "--out", refused.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("seed 2147483648 is too large"), "{stderr}");
    assert!(!refused.join("config.toml").exists(), "a refused run leaves no config that would block the next try");
    let not_a_run = dir.path().to_str().unwrap();
    let plot = dir.path().join("plot.png");
    let checkpoint = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web/assets/pong.safetensors");
    let (checkpoint, recording) = (checkpoint.to_str().unwrap(), dir.path().join("empty.qrlrec"));
    let run_folder = tempfile::tempdir().unwrap(); // apart, or `dir` would hold a run
    std::fs::write(run_folder.path().join("config.toml"), "game = \"pong\"").unwrap();
    let run_folder = run_folder.path().to_str().unwrap();
    let missing_folder = dir.path().join("missing/file").to_str().unwrap().to_string();
    let sweep = tempfile::tempdir().unwrap();
    std::fs::create_dir(sweep.path().join("run")).unwrap();
    std::fs::write(sweep.path().join("run/config.toml"), "game = \"pong\"").unwrap();
    let sweep_folder = sweep.path().to_str().unwrap();
    for (args, message) in [
        (vec!["--resume", not_a_run], format!("{not_a_run} is not a run folder: it has no config.toml")),
        (vec!["plot", not_a_run, "--out", plot.to_str().unwrap()], format!("{not_a_run} is not a run folder: it has no config.toml")),
        (vec!["plot", not_a_run, "--window", "0", "--out", plot.to_str().unwrap()], "--window must be at least 1".into()),
        (vec!["eval", "--checkpoint", config.to_str().unwrap()], "not a readable checkpoint".into()),
        (
            vec!["eval", "--checkpoint", run_folder],
            format!("{run_folder} is a run folder: give one of its checkpoints, such as {run_folder}/checkpoints/latest"),
        ),
        (vec!["eval", "--checkpoint", checkpoint, "--episodes", "0"], "--episodes must be at least 1".into()),
        (vec!["eval", "--checkpoint", checkpoint, "--max-steps", "0"], "--max-steps must be at least 1".into()),
        (
            vec!["eval", "--checkpoint", checkpoint, "--sticky-actions", "1"],
            "sticky actions must be a probability from 0 up to (not including) 1, got 1".into(),
        ),
        (vec!["eval", "--checkpoint", checkpoint, "--shots", "0"], "0 shots measure nothing".into()),
        (vec!["eval", "--checkpoint", checkpoint, "--shots", "many"], "expected a whole number of shots".into()),
        (
            vec!["record", "--checkpoint", checkpoint, "--shots", "0", "--out", recording.to_str().unwrap()],
            "0 shots measure nothing".into(),
        ),
        (
            vec!["record", "--checkpoint", checkpoint, "--episodes", "0", "--out", recording.to_str().unwrap()],
            "--episodes must be at least 1".into(),
        ),
        (
            vec!["record", "--checkpoint", checkpoint, "--max-steps", "0", "--out", recording.to_str().unwrap()],
            "--max-steps must be at least 1".into(),
        ),
        // Before the game is played, not after it.
        (vec!["record", "--checkpoint", checkpoint, "--out", &missing_folder], format!("cannot write {missing_folder}")),
        (vec!["record", "--checkpoint", checkpoint, "--out", not_a_run], format!("{not_a_run} is a folder: give the file to write")),
        (vec!["table", sweep_folder, "--eval", "1", "--csv", &missing_folder], format!("cannot write {missing_folder}")),
    ] {
        let out = train(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(&message), "{args:?}: {stderr}");
    }
    assert!(!plot.exists() && !recording.exists(), "a refused command writes nothing");
}

#[test]
fn a_recording_replays_the_observations_and_q_values_of_the_game() {
    use qrl_core::recording::Recording;
    use std::io::Read;
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("run");
    small_run(&run, "8", "400");
    let file = root.path().join("game.qrlrec");
    let checkpoint = run.join("checkpoints/latest/model.safetensors");
    let printed = ok(train(&[
        "record",
        "--quiet",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--episodes",
        "2",
        "--epsilon",
        "0.1",
        "--out",
        file.to_str().unwrap(),
    ]));
    assert!(printed.contains("2 episodes"), "{printed}");
    let mut payload = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(&file).unwrap()).read_to_end(&mut payload).unwrap();
    let recording = Recording::parse(&payload).unwrap();
    assert_eq!((recording.info.game.as_str(), recording.info.episodes.len()), ("breakout", 2));
    assert!(recording.frame_count() > 4 * recording.steps(), "every emulator frame, FIRE steps too");
    let (mut net, _) = qrl_core::checkpoint::load(&std::fs::read(&checkpoint).unwrap()).unwrap();
    let mut cache = qrl_core::recording::FrameCache::default();
    let mut obs = vec![0u8; qrl_core::observation::OBS_LEN];
    for t in 0..recording.steps() {
        recording.observation(t, &mut cache, &mut obs);
        let q = net.forward(&obs, 1).unwrap();
        assert_eq!(q, &recording.q[t * 3..(t + 1) * 3], "step {t}: the rebuilt observation is not the one the agent saw");
    }
    assert!(recording.done.last().copied().unwrap());
    // A damaged file is an error, not a panic.
    for cut in [0, 7, 11, 100, payload.len() / 2, payload.len() - 1] {
        assert!(Recording::parse(&payload[..cut]).is_err(), "cut at {cut}");
    }
}

#[test]
fn a_recording_under_noise_and_shots_says_so_and_holds_what_the_noisy_model_computed() {
    use qrl_core::noise::{Measurement, Noise};
    use qrl_core::recording::Recording;
    use std::io::Read;
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("run");
    small_run(&run, "8", "400");
    let checkpoint = run.join("checkpoints/latest/model.safetensors");
    let file = root.path().join("noisy.qrlrec");
    let flags = ["--noise", "0.001,0.01,0.0003,0.01", "--shots", "100", "--max-steps", "40", "--seed", "3"];
    ok(train(
        &[&["record", "--quiet", "--checkpoint", checkpoint.to_str().unwrap(), "--out", file.to_str().unwrap()], &flags[..]].concat(),
    ));
    let mut payload = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(&file).unwrap()).read_to_end(&mut payload).unwrap();
    let recording = Recording::parse(&payload).unwrap();
    let hardware = Noise { depolarizing: 0.001, depolarizing_2q: 0.01, amplitude_damping: 0.0003, readout: 0.01 };
    let measurement = Measurement { noise: hardware, shots: Some(100) };
    assert_eq!(recording.info.measurement, measurement);

    // The same model read the same way, its shots drawn from the same seed, computes each recorded step.
    let bytes = std::fs::read(&checkpoint).unwrap();
    let (mut noisy, _) = qrl_core::checkpoint::load(&bytes).unwrap();
    noisy.set_measurement(measurement, 3).unwrap();
    let (mut exact, _) = qrl_core::checkpoint::load(&bytes).unwrap();
    let (mut cache, mut obs) = (qrl_core::recording::FrameCache::default(), vec![0u8; qrl_core::observation::OBS_LEN]);
    let mut differs = 0;
    for t in 0..recording.steps() {
        recording.observation(t, &mut cache, &mut obs);
        let recorded = &recording.q[t * 3..(t + 1) * 3];
        assert_eq!(noisy.forward(&obs, 1).unwrap(), recorded, "step {t}");
        differs += usize::from(exact.forward(&obs, 1).unwrap() != recorded);
    }
    assert!(
        differs > recording.steps() / 2,
        "the exact circuit gives the recorded Q on {} of {} steps",
        recording.steps() - differs,
        recording.steps()
    );
}

#[test]
fn evaluating_a_noise_trained_checkpoint_exactly_says_how_to_play_it_as_trained() {
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("noisy");
    ok(train(&[&SMALL[..], &["--steps", "400", "--noise", "0.001,0.01,0.0003,0.01", "--out", run.to_str().unwrap()]].concat()));
    let checkpoint = run.join("checkpoints/latest");
    let eval = |flags: &[&str]| {
        let out = train(&[&["eval", "--episodes", "1", "--max-steps", "50", "--checkpoint", checkpoint.to_str().unwrap()], flags].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let exact = eval(&[]);
    assert!(exact.contains("was trained on a noisy circuit") && exact.contains("add --noise 0.001,0.01,0.0003,0.01"), "{exact}");
    assert!(!eval(&["--noise", "0.001,0.01,0.0003,0.01"]).contains("note:"), "played as trained: no note");
}

#[test]
fn killing_the_trainer_at_random_moments_loses_and_corrupts_nothing() {
    use std::time::Instant;
    let root = tempfile::tempdir().unwrap();
    let (whole, killed) = (root.path().join("whole"), root.path().join("killed"));
    // SMALL, checkpointing every 150 steps.
    let config = |dir: &Path| -> Vec<String> {
        let mut args: Vec<String> = SMALL.iter().map(|s| s.to_string()).collect();
        let at = args.iter().position(|a| a == "--checkpoint-every").unwrap();
        args[at + 1] = "150".into();
        args.extend(["--seed", "11", "--steps", "1500", "--out", dir.to_str().unwrap()].map(String::from));
        args
    };
    let started = Instant::now();
    ok(train(&config(&whole).iter().map(String::as_str).collect::<Vec<_>>()));
    // Each life lasts 3% to 30% of an uninterrupted run, however fast the machine: at least four
    // lives, so at least three kills; asking for two leaves a margin for a machine whose load drops.
    let whole_run = started.elapsed();
    let mut rng = qrl_core::rng::Rng::seed(99);
    let start = |args: &[String]| Background::start(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut child = start(&config(&killed));
    let mut kills = 0;
    loop {
        std::thread::sleep(whole_run.mul_f64(0.03 + 0.27 * rng.uniform()));
        if !child.running() {
            break;
        }
        drop(child); // SIGKILL
        kills += 1;
        // Whatever the moment, the latest checkpoint loads and is whole.
        if let Ok(bytes) = std::fs::read(killed.join("checkpoints/latest/model.safetensors")) {
            qrl_core::checkpoint::load(&bytes).expect("checkpoints/latest always loads");
        }
        child = start(&["--resume", killed.to_str().unwrap(), "--quiet"].map(String::from));
    }
    assert!(child.0.wait().unwrap().success());
    assert!(kills >= 2, "the run should have been killed a few times, was {kills}");
    let rows = episodes(&killed);
    let numbers: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    assert_eq!(numbers, (1..=numbers.len() as u64).collect::<Vec<_>>(), "no episode missing or twice");
    assert_eq!(rows, episodes(&whole), "the killed and resumed run is the uninterrupted one");
    for entry in std::fs::read_dir(killed.join("checkpoints")).unwrap().flatten() {
        if entry.file_name().to_string_lossy().starts_with("step-") {
            let bytes = std::fs::read(entry.path().join("model.safetensors")).unwrap();
            qrl_core::checkpoint::load(&bytes).unwrap();
        }
    }
}

#[cfg(unix)]
#[test]
fn ctrl_c_stops_the_run_with_a_checkpoint_of_its_step_and_it_resumes_exactly() {
    use std::io::Read;
    let root = tempfile::tempdir().unwrap();
    let (whole, stopped) = (root.path().join("whole"), root.path().join("stopped"));
    small_run(&whole, "12", "3000");
    let args = [&SMALL[..], &["--seed", "12", "--steps", "3000", "--out", stopped.to_str().unwrap()]].concat();
    let mut child = Background(
        Command::new(env!("CARGO_BIN_EXE_train")).args(&args).stderr(std::process::Stdio::piped()).spawn().expect("train starts"),
    );
    // Its second row of latent.csv is written at step 500: past the warm-up of 300, and amid the
    // updates of train.csv's row at 600 (log_every 200), which the stop must not change.
    while latent_rows_written(&stopped) < 2 && child.running() {
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    // SAFETY: kill() on the pid of a child this test has not yet waited for.
    unsafe { libc::kill(child.0.id() as libc::pid_t, libc::SIGINT) };
    let status = child.0.wait().unwrap();
    let mut stderr = String::new();
    child.0.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    assert_eq!(status.code(), Some(130), "a run stopped by Ctrl-C exits as the shell expects: {stderr}");
    let step: u64 = stderr
        .split("interrupted at step ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the run says where it stopped: {stderr}"));
    assert!(stderr.contains(&format!("continue with: train --resume {}", stopped.display())), "{stderr}");
    assert!((500..3000).contains(&step), "stopped past step 500 and before its end, at {step}");
    let latest = std::fs::read_link(stopped.join("checkpoints/latest")).unwrap();
    assert!(latest.ends_with(format!("step-{step:08}")), "the latest checkpoint is the step it stopped at: {latest:?}");
    assert!(episodes(&stopped).iter().all(|row| row[1].parse::<u64>().unwrap() <= step));

    let out = train(&["--resume", stopped.to_str().unwrap(), "--quiet"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("resuming {} at step {step}", stopped.display())));
    ok(out);
    assert_eq!(episodes(&stopped), episodes(&whole), "nothing lost, nothing repeated (stopped at {step})");
    // Also the row of train.csv whose updates straddle the stop (log_every 200).
    assert_eq!(train_rows(&stopped), train_rows(&whole), "stopped at {step}");
    assert_eq!(latent_rows(&stopped), latent_rows(&whole));
    let model = |d: &Path| std::fs::read(d.join("checkpoints/latest/model.safetensors")).unwrap();
    assert!(model(&stopped) == model(&whole), "the same weights at the end (stopped at {step})");
}

/// Whether the process still catches `signal`, from its `SigCgt` mask in /proc.
#[cfg(target_os = "linux")]
fn catches(pid: u32, signal: libc::c_int) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let mask = status.lines().find_map(|l| l.strip_prefix("SigCgt:")).map(str::trim).unwrap_or("0");
    u64::from_str_radix(mask, 16).unwrap() & (1 << (signal - 1)) != 0
}

#[cfg(target_os = "linux")]
#[test]
fn a_second_signal_while_the_stop_checkpoint_is_written_ends_the_run_at_once() {
    use std::os::unix::process::ExitStatusExt;
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("run");
    let mut child = Background::start(&[&SMALL[..], &["--seed", "12", "--steps", "1000000", "--out", dir.to_str().unwrap()]].concat());
    // Past the periodic checkpoint at 600: latent.csv's third row is written at step 750.
    while latent_rows_written(&dir) < 3 {
        assert!(child.running(), "the trainer ended early");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    let pid = child.0.id();
    // SAFETY: kill() on the pid of a child this test has not yet waited for.
    unsafe { libc::kill(pid as libc::pid_t, libc::SIGINT) };
    // The first signal handled (both back to their default action), the second one before the
    // stop's checkpoint of the replay memory is written.
    while catches(pid, libc::SIGINT) || catches(pid, libc::SIGTERM) {
        assert!(child.running(), "the trainer ended before the second signal");
        std::thread::yield_now();
    }
    // SAFETY: as above.
    unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
    let status = child.0.wait().unwrap();
    assert_eq!(status.signal(), Some(libc::SIGTERM), "the second signal ends it as if unhandled, not {status:?}");
    let latest = std::fs::read_link(dir.join("checkpoints/latest")).unwrap();
    assert!(latest.ends_with("step-00000600"), "latest is still the periodic checkpoint: {latest:?}");
    let steps: Vec<String> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with("step-"))
        .collect();
    assert_eq!(steps, ["step-00000600"], "no checkpoint of the stop's step");
}

#[test]
fn a_second_trainer_on_a_folder_that_is_training_is_refused() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("busy");
    let out = dir.to_str().unwrap();
    let mut first = Background::start(&[&SMALL[..], &["--steps", "1000000", "--out", out]].concat());
    while !dir.join("config.toml").exists() {
        assert!(first.running(), "the first trainer ended early");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let config_before = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    for second in [vec!["--resume", out, "--quiet", "--steps", "20"], [&SMALL[..], &["--steps", "10", "--out", out]].concat()] {
        let refused = train(&second);
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert_eq!(refused.status.code(), Some(2), "{second:?}: {stderr}");
        assert!(stderr.contains("is in use: another trainer holds") && stderr.contains("busy/lock"), "{second:?}: {stderr}");
    }
    assert_eq!(std::fs::read_to_string(dir.join("config.toml")).unwrap(), config_before, "the refused trainers wrote nothing");
    drop(first); // SIGKILL: the system lets go of its lock all the same
    ok(train(&["--resume", out, "--quiet", "--steps", "1"]));
}

/// A disk that fills up, simulated with a file-size limit (`ulimit -f`, with SIGXFSZ ignored so
/// that writes fail with EFBIG as they would with ENOSPC): the checkpoint being written fails with a
/// message naming its file, nothing half-written is left, the previous checkpoint stays `latest`,
/// and once there is room again the run resumes to the same end as one that never failed.
#[test]
fn a_full_disk_stops_the_run_with_a_message_and_keeps_the_last_checkpoint() {
    let root = tempfile::tempdir().unwrap();
    let (run, whole) = (root.path().join("run"), root.path().join("whole"));
    small_run(&whole, "5", "1200");
    small_run(&run, "5", "600");
    let before = std::fs::read(run.join("checkpoints/latest/model.safetensors")).unwrap();
    // Far less than a checkpoint's model file, far more than a log line.
    let limited = Command::new("bash")
        .args(["-c", r#"trap "" XFSZ; ulimit -f 64; exec "$0" "$@""#, env!("CARGO_BIN_EXE_train")])
        .args(["--resume", run.to_str().unwrap(), "--steps", "1200", "--quiet"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&limited.stderr);
    assert_eq!(limited.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("model.safetensors") && stderr.contains("File too large"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let names: Vec<String> =
        std::fs::read_dir(run.join("checkpoints")).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.contains("tmp")), "a temporary checkpoint was left behind: {names:?}");
    assert!(!names.iter().any(|n| n == "step-00001200"), "{names:?}");
    assert_eq!(std::fs::read(run.join("checkpoints/latest/model.safetensors")).unwrap(), before, "latest is still step 600");
    ok(train(&["--resume", run.to_str().unwrap(), "--steps", "1200", "--quiet"]));
    assert_eq!(episodes(&run), episodes(&whole));
    assert_eq!(train_rows(&run), train_rows(&whole));
}

#[test]
fn an_unwritable_run_folder_is_an_error_naming_it() {
    // Root may write anywhere a mode bit forbids, but not under /proc.
    let out = train(&["--game", "pong", "--steps", "100", "--warmup-steps", "50", "--out", "/proc/qrl-run"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("creating the run folder /proc/qrl-run"), "{stderr}");
}

/// With `stop_dead_after`, a run whose conv stack has been dead that long ends there with a
/// checkpoint, as done (a sweep starts no other run in its place; its figure holds it to its end),
/// and stays ended when resumed until the key is set to 0.
#[test]
fn stop_dead_after_ends_a_run_whose_conv_stack_died_and_the_sweep_counts_it_done() {
    use qrl_train::sweep::{state, RunState};
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("run");
    let dir = run.to_str().unwrap();
    ok(train(&[&SMALL[..], &["--seed", "5", "--steps", "600", "--stop-dead-after", "300", "--out", dir]].concat()));
    assert_eq!(state(&run).unwrap(), RunState::Done, "a live stack: the run ended at its total_steps");
    kill_conv_stack(&run);

    // The first update on the dead stack is at step 604 (learning every 4 steps), 300 steps before 904.
    let dead = train(&["--resume", dir, "--steps", "2000", "--quiet"]);
    let stderr = String::from_utf8_lossy(&dead.stderr).into_owned();
    assert!(dead.status.success(), "{stderr}");
    assert!(
        stderr.contains("stopped at step 904 of 2000: not one conv feature was above zero in any minibatch since env step 604"),
        "{stderr}"
    );
    assert!(stderr.contains(&format!("train --resume {dir} --stop-dead-after 0")), "says how to go on: {stderr}");
    assert!(run.join("checkpoints/step-00000904").is_dir(), "a checkpoint of the step it ended at");
    assert_eq!(state(&run).unwrap(), RunState::StackDied { step: 904, since: 604 });
    assert!(state(&run).unwrap().is_done());
    let png = root.path().join("returns.png");
    let plotted = ok(train(&["plot", dir, "--out", png.to_str().unwrap()]));
    assert!(plotted.contains("its conv stack died; held at its last mean from step") && plotted.contains("to 2000, dashed"), "{plotted}");

    let rows = train_rows(&run);
    let again = train(&["--resume", dir, "--quiet"]);
    let stderr = String::from_utf8_lossy(&again.stderr).into_owned();
    assert!(again.status.success() && stderr.contains("stopped at step 904 of 2000"), "{stderr}");
    assert_eq!(train_rows(&run), rows, "resumed, it trains no further");

    let on = train(&["--resume", dir, "--stop-dead-after", "0", "--quiet"]);
    let stderr = String::from_utf8_lossy(&on.stderr).into_owned();
    assert!(on.status.success() && stderr.contains("done: 2000 steps"), "{stderr}");
    assert_eq!(state(&run).unwrap(), RunState::Done);
    let refused = train(&["--resume", dir, "--batch-size", "4"]);
    let stderr = String::from_utf8_lossy(&refused.stderr).into_owned();
    assert!(stderr.contains("only --steps and --stop-dead-after may change it"), "{stderr}");
}

/// A conv stack whose ReLUs all died cannot recover (no gradient reaches it), so the trainer says
/// so, once, and goes on; a healthy run says nothing.
#[test]
fn a_conv_stack_that_died_is_reported_once_and_the_run_goes_on() {
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("run");
    let healthy = train(&[&SMALL[..], &["--seed", "5", "--steps", "600", "--out", run.to_str().unwrap()]].concat());
    let stderr = String::from_utf8_lossy(&healthy.stderr).into_owned();
    assert!(healthy.status.success() && !stderr.contains("warning"), "{stderr}");
    kill_conv_stack(&run);
    let dead = train(&["--resume", run.to_str().unwrap(), "--steps", "1400", "--quiet"]);
    let stderr = String::from_utf8_lossy(&dead.stderr).into_owned();
    assert!(dead.status.success(), "{stderr}");
    let warning = "warning: at env step 800, not one conv feature was above zero in the last 50 minibatches";
    assert!(stderr.contains(warning), "{stderr}");
    assert_eq!(stderr.matches("warning").count(), 1, "said once a session: {stderr}");
    let column = qrl_train::logs::TRAIN_COLUMNS.iter().position(|&c| c == "features_active").unwrap();
    let active: Vec<(u64, f64)> = table(&run.join("train.csv"), &[])
        .iter()
        .filter(|r| !r[column].is_empty())
        .map(|r| (r[0].parse().unwrap(), r[column].parse().unwrap()))
        .collect();
    assert!(active.iter().all(|&(step, share)| (step <= 600) == (share > 0.0)), "features_active in train.csv: {active:?}");
    assert_eq!(active.len(), 6, "one row every 200 steps once updates begin at 300: {active:?}");
}

/// `train bench peak` measures the FP32 peak on one thread and on all, and says whether the
/// processor has AMX-BF16 (its speed is a benchmark's figure, not a test's: only the form is checked).
#[test]
fn bench_peak_prints_the_fp32_peak_per_thread_count_and_the_amx_answer() {
    let rows: Vec<serde_json::Value> = ok(train(&["bench", "peak"])).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let fp32: Vec<&serde_json::Value> = rows.iter().filter(|r| r["name"] == "peak_fp32_fma").collect();
    assert_eq!(fp32.len(), 2, "{rows:?}");
    assert_eq!(fp32[0]["threads"], 1);
    for row in &fp32 {
        // A processor without AVX2 and FMA has no vector kernel, and then no probe.
        assert!(row["gflops"].is_null() || row["gflops"].as_f64().unwrap() > 0.0, "{row}");
    }
    let amx = rows.iter().find(|r| r["name"] == "peak_amx_bf16").expect("an AMX row");
    assert!(amx["note"].as_str().unwrap().contains("AMX-BF16"), "{amx}");
}

#[test]
fn a_run_under_noise_and_shots_learns_and_its_checkpoint_records_how() {
    let root = tempfile::tempdir().unwrap();
    let run = root.path().join("noisy");
    let flags = ["--seed", "3", "--steps", "400", "--noise-depolarizing", "0.01", "--noise-depolarizing-2q", "0.02", "--shots", "50"];
    ok(train(&[&SMALL[..], &flags, &["--out", run.to_str().unwrap()]].concat()));
    let bytes = std::fs::read(run.join("checkpoints/latest/model.safetensors")).unwrap();
    let (_, info) = qrl_core::checkpoint::load(&bytes).unwrap();
    assert_eq!(
        (info.measurement.noise.depolarizing, info.measurement.noise.depolarizing_2q, info.measurement.shots),
        (0.01, 0.02, Some(50))
    );
    let [updates, loss] = qrl_train::logs::read_columns(&run.join("train.csv"), ["updates", "loss"]).unwrap();
    assert!(
        updates.last().is_some_and(|&u| u > 0.0) && loss.iter().filter(|l| l.is_finite()).count() > 0,
        "it learned: {updates:?} {loss:?}"
    );
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("shots = 50") && config.contains("depolarizing_2q = 0.02"), "{config}");
}
