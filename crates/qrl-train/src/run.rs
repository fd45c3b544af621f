//! One training run of the paper's DQN, top to bottom.
//!
//! Random play fills the replay memory for `warmup_steps`; from then on the agent acts
//! epsilon-greedily, learns from a minibatch every `train_every` steps and refreshes the target
//! network every `target_update` steps. Every episode is a row of `episodes.csv`, every
//! `log_every` steps a row of `train.csv`, both also as TensorBoard scalars; every
//! `latent_every` steps the latent features of the current observation, a row of `latent.csv`
//! (the paper's appendix H); every `checkpoint_every` steps, at the end, and at the step where
//! Ctrl-C stops it, a checkpoint holds all a resumed run needs to go on exactly as if it had
//! never stopped.

use crate::config::TrainConfig;
use crate::logs::{read_columns, truncate_tables, Logs};
use crate::persist::{self, MODEL_FILE, REPLAY_FILE, STATE_FILE};
use crate::state::{Counters, Interval, RunState, ShotsRngs, StateLayout, RECENT_RETURNS};
use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qrl_atari::AtariEnv;
use qrl_core::checkpoint::{self, CheckpointInfo};
use qrl_core::dqn::{Batch, Learner};
use qrl_core::model::{ModelKind, QNetwork};
use qrl_core::observation::{FrameStack, FRAME_LEN, OBS_LEN};
use qrl_core::replay::ReplayMemory;
use qrl_core::rng::Rng;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How [`Run::train`] ended; either way with a checkpoint of the step it ended at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// At `total_steps`.
    Finished,
    /// Before `total_steps`, asked to stop by this signal (see [`crate::interrupt`]).
    Interrupted { signal: i32 },
    /// Before `total_steps`: its conv stack had been dead since env step `since` for
    /// `stop_dead_after` steps.
    StackDied { since: u64 },
}

/// Where a run starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Start {
    /// A new run; the folder must not hold one.
    New,
    /// The run in the folder, from its latest checkpoint, or from the one of the given name
    /// (`step-NNNNNNNN`) inside its `checkpoints/`.
    Resume { checkpoint: Option<String> },
}

pub struct Run {
    config: TrainConfig,
    dir: PathBuf,
    env: AtariEnv,
    learner: Learner,
    replay: ReplayMemory,
    stack: FrameStack,
    explore: Rng,
    sample: Rng,
    counters: Counters,
    interval: Interval,
    batch: Batch,
    observation: Vec<u8>,
    /// Opened once the tables have been cut back to the step the run continues from.
    logs: Option<Logs>,
    session_start: Instant,
    /// Whether this session has already said that the conv stack died.
    warned_dead: bool,
    /// Held while the run lives: see [`persist::lock_run_folder`].
    _lock: std::fs::File,
}

/// Said once per session when a whole logging interval of updates saw no live conv feature: the
/// run goes on (unless `stop_dead_after` ends it), but it will not learn.
fn dead_stack_warning(step: u64, updates: u64) -> String {
    format!(
        "warning: at env step {step}, not one conv feature was above zero in the last {updates} minibatches \
         (features_active 0 in train.csv): the conv stack's ReLUs died, the Q-values no longer depend on the screen, \
         and no gradient reaches the conv layers. The c-baseline runs that stayed at -21 did this and did not \
         recover; consider stopping this run and trying another seed (stop_dead_after ends such a run by itself)."
    )
}

impl Run {
    /// A new run in `dir` (which must not hold one), or the run in `dir` continued from the
    /// checkpoint `start` names. A checkpoint that cannot be resumed is an error that leaves the
    /// folder as it was and names the checkpoint before it.
    pub fn open(config: TrainConfig, dir: &Path, start: Start) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating the run folder {}", dir.display()))?;
        let lock = persist::lock_run_folder(dir)?;
        let config_path = dir.join(crate::config::RUN_CONFIG_FILE);
        let checkpoint = match &start {
            Start::New if config_path.exists() => {
                bail!("{} already holds a run: resume it with --resume {0}, or choose another --out", dir.display())
            }
            Start::New => None,
            Start::Resume { checkpoint: None } => persist::latest_checkpoint(dir)?,
            Start::Resume { checkpoint: Some(name) } => Some(persist::named_checkpoint(dir, name)?),
        };
        let seed = config.seed;
        let env = AtariEnv::new(config.game, seed)?;
        let mut learner = Learner::from_config(config.model_config(), seed, config.update_config())?;
        // Each network draws its own shots.
        learner.online.set_measurement(config.measurement(), seed)?;
        learner.target_mut().set_measurement(config.measurement(), seed.wrapping_add(1))?;
        let replay = ReplayMemory::new(config.dqn.replay_capacity, FRAME_LEN);
        let mut run = Self {
            stack: FrameStack::new(&[0; FRAME_LEN]),
            explore: Rng::stream(seed, "exploration"),
            sample: Rng::stream(seed, "replay"),
            counters: Counters::default(),
            interval: Interval::default(),
            batch: Batch::default(),
            observation: vec![0; OBS_LEN],
            logs: None,
            session_start: Instant::now(),
            warned_dead: false,
            _lock: lock,
            config,
            dir: dir.to_path_buf(),
            env,
            learner,
            replay,
        };
        match checkpoint {
            Some(checkpoint) => run.restore(&checkpoint).map_err(|e| persist::resume_error(dir, &checkpoint, e))?,
            None => {
                // Nothing to continue from: start over, dropping rows a killed first session left.
                truncate_tables(dir, 0)?;
                let first = run.env.reset().to_vec();
                run.stack.reset(&first);
                run.replay.start_episode(&first);
            }
        }
        // Only now, with the checkpoint read and checked: a run that cannot start leaves its folder as it was.
        persist::write_atomic(&config_path, run.config.to_toml().as_bytes())?;
        let resumed_at = (run.counters.step > 0).then_some(run.counters.step);
        let model = run.config.model_config();
        let latent_features = if model.kind == ModelKind::Mnih { 0 } else { model.latent_features() };
        run.logs = Some(Logs::open(dir, resumed_at, latent_features)?);
        Ok(run)
    }

    fn logs(&mut self) -> &mut Logs {
        self.logs.as_mut().expect("logs are open once the run is")
    }

    /// Lets the run go on to `total` steps (a benchmark times the stretch after the warm-up).
    pub fn extend_to(&mut self, total: u64) {
        self.config.total_steps = total;
    }

    pub fn step(&self) -> u64 {
        self.counters.step
    }

    fn elapsed(&self) -> f64 {
        self.counters.elapsed + self.session_start.elapsed().as_secs_f64()
    }

    /// Whether the replay memory holds the warm-up's worth of frames. A fresh run always does past
    /// the warm-up; a run resumed without its memory refills it first (acting as it would, learning
    /// nothing), so that its first minibatches are not drawn from a handful of transitions.
    fn memory_ready(&self) -> bool {
        self.replay.len() as u64 >= self.frames_before_learning()
    }

    fn frames_before_learning(&self) -> u64 {
        self.config.dqn.warmup_steps.min(self.config.dqn.replay_capacity as u64)
    }

    /// Epsilon-greedy on the online network.
    fn act(&mut self, epsilon: f64) -> Result<usize> {
        crate::eval::act(&mut self.learner.online, &self.stack, &mut self.explore, epsilon, &mut self.observation)
    }

    /// Trains until `total_steps`, until [`crate::interrupt`] says a signal asked it to stop, or
    /// until its conv stack has been dead for `stop_dead_after` steps, showing progress when
    /// `progress`.
    pub fn train(&mut self, progress: bool) -> Result<Ending> {
        let config = self.config.clone();
        if let Some(since) = self.stack_died() {
            return Ok(Ending::StackDied { since });
        }
        let schedule = config.epsilon();
        let bar = if progress { ProgressBar::new(config.total_steps) } else { ProgressBar::hidden() };
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:32.cyan/blue}] {human_pos}/{human_len} steps  {rate}  ETA {eta}  {msg}")
                .expect("a valid template")
                .with_key("rate", |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.0} steps/s", state.per_sec());
                })
                .progress_chars("=> "),
        );
        bar.set_position(self.counters.step);
        bar.reset_eta();
        (self.interval.started, self.interval.start_step) = (Some(Instant::now()), self.counters.step);

        while self.counters.step < config.total_steps {
            let epsilon = schedule.at(self.counters.step);
            let action = self.act(epsilon)?;
            let outcome = self.env.step(action)?;
            self.replay.push(action, outcome.reward, outcome.done, self.env.frame())?;
            self.stack.push(self.env.frame());
            self.counters.episode_return += outcome.reward as f64;
            self.counters.episode_length += 1;
            self.counters.step += 1;
            let step = self.counters.step;

            if outcome.done {
                self.end_episode(epsilon)?;
            }
            if step > config.dqn.warmup_steps && self.memory_ready() && step.is_multiple_of(config.dqn.train_every) {
                self.replay.sample(&mut self.sample, config.dqn.batch_size, &mut self.batch)?;
                let stats = self
                    .learner
                    .update(&self.batch)
                    .map_err(|e| anyhow!("training stopped at env step {step}: {e}; the last checkpoint is kept"))?;
                self.counters.updates += 1;
                let interval = &mut self.interval;
                interval.updates += 1;
                interval.loss += stats.loss;
                interval.max_q += stats.mean_max_q;
                interval.active_features += stats.active_features;
                interval.dead_updates += u64::from(stats.active_features == 0.0);
                let dead_since = self.counters.dead_since.unwrap_or(step);
                self.counters.dead_since = (stats.active_features == 0.0).then_some(dead_since);
                let latent = self.learner.online.latent();
                if !latent.is_empty() {
                    if interval.latent_count == 0 {
                        (interval.latent_min, interval.latent_max) = (f32::INFINITY, f32::NEG_INFINITY);
                    }
                    interval.latent_sum += latent.iter().map(|&v| v as f64).sum::<f64>();
                    interval.latent_count += latent.len();
                    interval.latent_min = latent.iter().copied().fold(interval.latent_min, f32::min);
                    interval.latent_max = latent.iter().copied().fold(interval.latent_max, f32::max);
                }
            }
            if step.is_multiple_of(config.dqn.target_update) {
                self.learner.sync_target();
            }
            if step.is_multiple_of(config.log_every) {
                let interval = &self.interval;
                if !self.warned_dead && interval.updates > 0 && interval.dead_updates == interval.updates {
                    self.warned_dead = true;
                    bar.suspend(|| eprintln!("{}", dead_stack_warning(step, interval.updates)));
                }
                self.log_interval(epsilon)?;
            }
            if step.is_multiple_of(config.latent_every) {
                self.log_latent(step)?;
            }
            let checkpoint_due = step.is_multiple_of(config.checkpoint_every) || step == config.total_steps;
            if checkpoint_due {
                bar.set_message(format!("{}  saving checkpoint", self.status(epsilon)));
                self.checkpoint()?;
            }
            if step.is_multiple_of(100) || step == config.total_steps {
                bar.set_position(step);
                bar.set_message(self.status(epsilon));
            }
            // A signal in the last step finds the run done, and it ends as a finished one.
            if let Some(signal) = crate::interrupt::requested().filter(|_| step < config.total_steps) {
                if !checkpoint_due {
                    bar.set_position(step);
                    bar.set_message("stopping: saving a checkpoint of this step (interrupt again to quit without it)");
                    self.checkpoint()?;
                }
                bar.abandon();
                return Ok(Ending::Interrupted { signal });
            }
            if let Some(since) = self.stack_died() {
                if !checkpoint_due {
                    self.checkpoint()?;
                }
                bar.abandon();
                return Ok(Ending::StackDied { since });
            }
        }
        bar.finish();
        Ok(Ending::Finished)
    }

    /// The env step since which the conv stack has been dead, once that ends the run: before
    /// `total_steps`, after `stop_dead_after` steps of it.
    fn stack_died(&self) -> Option<u64> {
        let before_the_end = self.counters.step < self.config.total_steps;
        self.counters.dead_since_for(self.config.stop_dead_after).filter(|_| before_the_end)
    }

    fn status(&self, epsilon: f64) -> String {
        let mean = self.counters.mean_return(10);
        let mean = if mean.is_nan() { "-".to_string() } else { format!("{mean:.1}") };
        format!("episodes {}  mean return (10) {mean}  epsilon {epsilon:.3}", self.counters.episodes)
    }

    fn end_episode(&mut self, epsilon: f64) -> Result<()> {
        let c = &mut self.counters;
        c.episodes += 1;
        c.recent_returns.push_back(c.episode_return);
        if c.recent_returns.len() > RECENT_RETURNS {
            c.recent_returns.pop_front();
        }
        let (mean_10, mean_100) = (c.mean_return(10), c.mean_return(100));
        let row = [
            c.episodes.to_string(),
            c.step.to_string(),
            c.episode_return.to_string(),
            c.episode_length.to_string(),
            format!("{epsilon:.6}"),
            format!("{mean_10:.4}"),
            format!("{mean_100:.4}"),
            format!("{:.1}", c.elapsed + self.session_start.elapsed().as_secs_f64()),
        ];
        let c = &self.counters;
        let scalars = [
            ("episode/return", c.episode_return),
            ("episode/mean_10", mean_10),
            ("episode/mean_100", mean_100),
            ("episode/length", c.episode_length as f64),
        ];
        let step = c.step;
        let logs = self.logs();
        logs.episodes.row(&row)?;
        logs.events.scalars(step, &scalars)?;
        self.counters.episode_return = 0.0;
        self.counters.episode_length = 0;
        let first = self.env.reset().to_vec();
        self.stack.reset(&first);
        self.replay.start_episode(&first);
        Ok(())
    }

    /// A row of latent.csv: the online network's latent features of the current observation.
    fn log_latent(&mut self, step: u64) -> Result<()> {
        if self.logs().latent.is_none() {
            return Ok(());
        }
        self.stack.observation(&mut self.observation);
        self.learner.online.forward(&self.observation, 1)?;
        let row: Vec<String> =
            std::iter::once(step.to_string()).chain(self.learner.online.latent().iter().map(|v| format!("{v:.6}"))).collect();
        self.logs().latent.as_mut().expect("checked above").row(&row)
    }

    fn log_interval(&mut self, epsilon: f64) -> Result<()> {
        let step = self.counters.step;
        let interval =
            std::mem::replace(&mut self.interval, Interval { started: Some(Instant::now()), start_step: step, ..Default::default() });
        let seconds = interval.started.map(|t| t.elapsed().as_secs_f64()).unwrap_or(0.0);
        let steps_per_s = (step - interval.start_step) as f64 / seconds.max(1e-9);
        let per_update = |v: f64| if interval.updates == 0 { f64::NAN } else { v / interval.updates as f64 };
        let (loss, max_q, active) = (per_update(interval.loss), per_update(interval.max_q), per_update(interval.active_features));
        let latent = if interval.latent_count == 0 {
            [f64::NAN; 3]
        } else {
            [interval.latent_sum / interval.latent_count as f64, interval.latent_min as f64, interval.latent_max as f64]
        };
        let number = |v: f64| if v.is_nan() { String::new() } else { format!("{v:.6}") };
        let elapsed = self.elapsed();
        let updates = self.counters.updates;
        self.logs().train.row(&[
            step.to_string(),
            updates.to_string(),
            number(loss),
            number(max_q),
            number(latent[0]),
            number(latent[1]),
            number(latent[2]),
            number(active),
            format!("{epsilon:.6}"),
            format!("{steps_per_s:.1}"),
            format!("{elapsed:.1}"),
        ])?;
        let mut scalars = vec![("train/epsilon", epsilon), ("train/steps_per_s", steps_per_s)];
        for (tag, v) in [
            ("train/loss", loss),
            ("train/mean_max_q", max_q),
            ("latent/mean", latent[0]),
            ("latent/min", latent[1]),
            ("latent/max", latent[2]),
            ("features/active", active),
        ] {
            if !v.is_nan() {
                scalars.push((tag, v));
            }
        }
        self.logs().events.scalars(step, &scalars)
    }

    fn info(&self) -> CheckpointInfo {
        CheckpointInfo {
            model: self.config.model_config(),
            game: self.config.game.name().into(),
            preprocessing: self.config.preprocessing(),
            step: self.counters.step,
            seed: self.config.seed,
            measurement: self.config.measurement(),
        }
    }

    /// Writes the model, the state and (if configured) the replay memory for the current step.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        let model = checkpoint::save(&self.learner.online, &self.info());
        let state = self.state_bytes();
        let replay = &self.replay;
        let write_replay = |file: &mut std::fs::File| -> Result<()> {
            let mut gz = flate2::write::GzEncoder::new(std::io::BufWriter::new(file), flate2::Compression::fast());
            replay.write_to(&mut gz)?;
            gz.finish()?.into_inner().map_err(|e| e.into_error())?;
            Ok(())
        };
        let writer: Option<persist::WriteReplay> = if self.config.save_replay { Some(&write_replay) } else { None };
        persist::save_checkpoint(&self.dir, self.counters.step, &model, &state, writer)
    }

    /// The shapes a state of this run has, for weights at `step`.
    fn state_layout(&self, step: u64) -> StateLayout {
        let params = self.learner.online.params().iter().map(|p| (p.name.clone(), p.shape.clone())).collect();
        StateLayout { game: self.config.game, params, step }
    }

    fn state_bytes(&self) -> Vec<u8> {
        let mut counters = self.counters.clone();
        counters.elapsed = self.elapsed();
        let state = RunState {
            counters,
            interval: self.interval.clone(),
            explore: self.explore.clone(),
            sample: self.sample.clone(),
            adam_step: self.learner.adam.step,
            adam_m: self.learner.adam.m.clone(),
            adam_v: self.learner.adam.v.clone(),
            target: self.learner.target().params().iter().map(|p| p.value.clone()).collect(),
            env: self.env.save_state(),
            stack: self.stack.clone(),
            replay_saved: self.config.save_replay,
            shots: self.config.measurement().shots.and_then(|_| {
                let (online, target) = (self.learner.online.shots_rng()?, self.learner.target().shots_rng()?);
                Some(ShotsRngs { online: online.clone(), target: target.clone() })
            }),
        };
        state.encode(&self.state_layout(self.counters.step))
    }

    /// Continues from a checkpoint folder: weights, optimiser, target, RNGs, counters, the
    /// emulator mid-episode, the replay memory; the CSVs are cut back to the checkpoint's step.
    /// Every file is read and checked before any of it is used, so a damaged checkpoint changes
    /// nothing. A checkpoint of weights alone is continued by [`Run::restart_from_weights`].
    fn restore(&mut self, dir: &Path) -> Result<()> {
        let read = |file: &str| {
            let path = dir.join(file);
            std::fs::read(&path).with_context(|| format!("reading {}", path.display()))
        };
        let (online, info) = checkpoint::load_expecting(&read(MODEL_FILE)?, &self.config.model_config(), self.config.game.name())
            .map_err(|e| anyhow!("{MODEL_FILE}: {e}"))?;
        if !dir.join(STATE_FILE).exists() {
            return self.restart_from_weights(dir, online, info.step);
        }
        let state = RunState::decode(&read(STATE_FILE)?, &self.state_layout(info.step)).map_err(|e| anyhow!("{STATE_FILE}: {e}"))?;
        let replay = self.read_replay(dir, &state)?;

        self.install_online(online)?;
        if let Some(shots) = state.shots {
            self.learner.online.set_shots_rng(shots.online);
            self.learner.target_mut().set_shots_rng(shots.target);
        }
        self.learner.adam.step = state.adam_step;
        self.learner.adam.m = state.adam_m;
        self.learner.adam.v = state.adam_v;
        for (p, values) in self.learner.target_mut().params_mut().into_iter().zip(state.target) {
            p.value = values;
        }
        self.env.restore_state(&state.env)?;
        self.stack = state.stack;
        match replay {
            Some(replay) => self.replay = replay,
            None => {
                // Without the memory, the resumed run refills it: it continues, but not exactly.
                eprintln!(
                    "note: {} has no replay memory; the resumed run refills it for {} steps before it learns again",
                    dir.display(),
                    self.frames_before_learning()
                );
                self.replay.start_episode(self.env.frame());
            }
        }
        self.explore = state.explore;
        self.sample = state.sample;
        self.counters = state.counters;
        self.interval = state.interval;
        let step = self.counters.step;
        let [episodes, ..] = truncate_tables(&self.dir, step)?;
        if episodes as u64 != self.counters.episodes {
            eprintln!("note: episodes.csv holds {episodes} episodes up to step {step}, the checkpoint counted {}", self.counters.episodes);
        }
        Ok(())
    }

    /// The checkpoint's replay memory, if it has one, checked against this run and `state`.
    fn read_replay(&self, dir: &Path, state: &RunState) -> Result<Option<ReplayMemory>> {
        let path = dir.join(REPLAY_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let damaged = |problem: String| {
            anyhow!(
                "{REPLAY_FILE}: {problem} (to go on from this checkpoint without the memory, which the run then refills, \
                 move {} away)",
                path.display()
            )
        };
        let file = std::fs::File::open(&path).with_context(|| format!("opening {}", path.display()))?;
        let mut gz = flate2::read::GzDecoder::new(std::io::BufReader::new(file));
        let replay = ReplayMemory::read_from(&mut gz, self.config.model_config().actions).map_err(|e| damaged(e.to_string()))?;
        if replay.capacity() != self.config.dqn.replay_capacity || replay.frame_len() != FRAME_LEN {
            return Err(damaged(format!(
                "it holds {} frames of {} bytes, the run's config {} of {FRAME_LEN}",
                replay.capacity(),
                replay.frame_len(),
                self.config.dqn.replay_capacity
            )));
        }
        // Every step stores the environment's frame last, and so does every reset.
        if replay.newest() != Some(&state.env.parts().frame[..]) {
            return Err(damaged("its newest frame is not the saved environment's: it belongs to another step".into()));
        }
        Ok(Some(replay))
    }

    /// Makes `online`, read from a checkpoint, the online network, measured as the run's config
    /// says (a checkpoint's network is exact): under noise it trains under noise on from here too.
    /// Its shots are drawn afresh from the run's seed, unless the state kept where they were.
    fn install_online(&mut self, mut online: QNetwork) -> Result<()> {
        online.set_measurement(self.config.measurement(), self.config.seed)?;
        self.learner.online = online;
        Ok(())
    }

    /// Continues from a checkpoint that holds only its weights (`model.safetensors`: what
    /// `results/` keeps of a long run, so that it outlives its machine). The step is the
    /// checkpoint's, so the schedules go on from there; the target network is the online one,
    /// Adam starts again, the random generators are new streams of the seed for this step, the
    /// game starts a new episode and the replay memory refills before the run learns again. The
    /// episode count and the recent returns come from `episodes.csv`, cut back to the step.
    fn restart_from_weights(&mut self, dir: &Path, online: QNetwork, step: u64) -> Result<()> {
        let seed = self.config.seed;
        self.install_online(online)?;
        self.learner.sync_target();
        self.explore = Rng::stream(seed, &format!("exploration from step {step}"));
        self.sample = Rng::stream(seed, &format!("replay from step {step}"));
        let first = self.env.reset().to_vec();
        self.stack.reset(&first);
        self.replay.start_episode(&first);
        truncate_tables(&self.dir, step)?;
        let [returns, wall_time] = read_columns(&self.dir.join("episodes.csv"), ["return", "wall_time"])?;
        let [updates] = read_columns(&self.dir.join("train.csv"), ["updates"])?;
        self.counters = Counters {
            step,
            updates: updates.last().map_or(0, |&u| u as u64),
            episodes: returns.len() as u64,
            recent_returns: returns.iter().rev().take(RECENT_RETURNS).rev().copied().collect(),
            elapsed: wall_time.last().copied().filter(|t| t.is_finite()).unwrap_or(0.0),
            ..Counters::default()
        };
        eprintln!(
            "note: {} holds the weights only (no {STATE_FILE}): the run goes on from step {step} with the target network \
             set to these weights, Adam started again, a new episode and new random streams, and the replay memory \
             refills for {} steps before it learns again; it continues, but not as the run would have",
            dir.display(),
            self.frames_before_learning()
        );
        Ok(())
    }
}
