//! `qrl-wasm`: the WebAssembly face of `qrl-core` for the playground page (`web/`).
//!
//! Nothing here computes: every function hands its arguments to the very code the native trainer
//! runs and returns the result in a shape JavaScript can draw. Every failure reaches JavaScript
//! as an exception whose message names the problem; nothing panics.

#![forbid(unsafe_code)]

mod draw;
mod live;
pub use draw::{draw_observation, draw_screen};
pub use live::{identify_rom, Explorer, LiveGame};

use draw::{ConvGrids, ConvSummary};
use qrl_core::dqn::{Batch, DqnConfig, Learner};
use qrl_core::model::{ConvActivations, QNetwork};
use qrl_core::noise::{DensityMatrix, Measurement, Noise};
use qrl_core::observation::OBS_LEN;
use qrl_core::optim::LearningRates;
use qrl_core::recording::{FrameCache, Recording};
use qrl_core::replay::ReplayMemory;
use qrl_core::rng::Rng;
use qrl_core::stats::BoxStats;
use qrl_core::{checkpoint, circuit, diagram};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};
use wasm_bindgen::prelude::*;
use web_sys::CanvasRenderingContext2d;

fn to_js<T: serde::Serialize>(value: &T) -> Result<JsValue, JsError> {
    value.serialize(&serde_wasm_bindgen::Serializer::json_compatible()).map_err(|e| JsError::new(&e.to_string()))
}

/// The learning-rate groups, in the trainer's order (`qrl_core::optim::GROUPS`): the fine-tune
/// panel offers these.
#[wasm_bindgen(js_name = learningRateGroups)]
pub fn learning_rate_groups() -> Vec<String> {
    qrl_core::optim::GROUPS.iter().map(|group| group.to_string()).collect()
}

/// The paper's parametrized quantum circuit of `qubits` qubits and `layers` layers.
#[wasm_bindgen]
pub struct Circuit {
    inner: circuit::Circuit,
}

#[wasm_bindgen]
impl Circuit {
    #[wasm_bindgen(constructor)]
    pub fn new(qubits: usize, layers: usize) -> Result<Circuit, JsError> {
        Ok(Circuit { inner: circuit::Circuit::new(qubits, layers)? })
    }

    #[wasm_bindgen(getter)]
    pub fn qubits(&self) -> usize {
        self.inner.qubits()
    }

    #[wasm_bindgen(getter)]
    pub fn layers(&self) -> usize {
        self.inner.layers()
    }

    /// 3n(L+1): the number of variational angles theta.
    #[wasm_bindgen(getter, js_name = numTheta)]
    pub fn num_theta(&self) -> usize {
        self.inner.num_theta()
    }

    /// nL: the number of encoded inputs.
    #[wasm_bindgen(getter, js_name = numInputs)]
    pub fn num_inputs(&self) -> usize {
        self.inner.num_inputs()
    }

    /// Angles theta for the circuit page: `ramp` (theta_j = 0.01 (j+1), the first cirq test
    /// case), `init` (the paper's initialisation, as a new model gets it) or `random` (each
    /// N(0, 1)), the last two drawn from `seed`.
    #[wasm_bindgen(js_name = presetTheta)]
    pub fn preset_theta(&self, preset: &str, seed: u64) -> Result<Vec<f64>, JsError> {
        let mut rng = Rng::stream(seed, "circuit page");
        let n = self.inner.num_theta();
        match preset {
            "ramp" => Ok((0..n).map(|j| 0.01 * (j + 1) as f64).collect()),
            "init" => Ok(self.inner.initial_theta(&mut rng)),
            "random" => Ok((0..n).map(|_| rng.normal()).collect()),
            _ => Err(JsError::new(&format!("no theta preset {preset:?}: ramp, init or random"))),
        }
    }

    /// `{expectations, jacobian_theta, jacobian_inputs}` of one sample, as `train circuit eval` prints it.
    pub fn evaluate(&self, theta: &[f64], inputs: &[f64]) -> Result<JsValue, JsError> {
        to_js(&self.inner.jacobians(theta, inputs)?)
    }

    /// One sample under hardware noise (`{depolarizing, depolarizing_2q, amplitude_damping,
    /// readout}`, each 0 when left out), simulated exactly on a density matrix:
    /// `{expectations, bloch}`, the Bloch vectors flat as [`Circuit::bloch`] gives them.
    #[wasm_bindgen(js_name = evaluateNoisy)]
    pub fn evaluate_noisy(&self, theta: &[f64], inputs: &[f64], noise: JsValue) -> Result<JsValue, JsError> {
        let noise: Noise = serde_wasm_bindgen::from_value(noise).map_err(|e| JsError::new(&format!("noise: {e}")))?;
        let rho = DensityMatrix::run(&self.inner, theta, inputs, 1, &noise)?;
        #[derive(Serialize)]
        struct Noisy {
            expectations: Vec<f64>,
            bloch: Vec<f64>,
        }
        to_js(&Noisy { expectations: rho.expectations(noise.readout), bloch: rho.bloch_vectors(0).concat() })
    }

    /// Each qubit's Bloch vector, flat: `[x0, y0, z0, x1, y1, z1, ...]`.
    pub fn bloch(&self, theta: &[f64], inputs: &[f64]) -> Result<Vec<f64>, JsError> {
        Ok(self.inner.bloch_vectors(theta, inputs)?.concat())
    }

    /// Every gate in the order the simulation applies it, with the diagram column to draw it in:
    /// `{column, gate: "rotation", axis, qubit, angle: {source, index}}` or `{column, gate: "cz", control, target}`.
    pub fn layout(&self) -> Result<JsValue, JsError> {
        to_js(&diagram::layout(&self.inner))
    }

    /// The text diagram `train circuit draw` prints.
    pub fn diagram(&self) -> String {
        diagram::draw(&self.inner)
    }
}

/// Step `.1` of the recording `.0` (a [`Replay`]'s `id`).
type ReplayStep = (u64, usize);

/// A Q-network loaded from checkpoint bytes, as the trainer wrote them.
#[wasm_bindgen]
pub struct Model {
    net: QNetwork,
    /// `net` again with activations of its own: it analyses a recording's next step while the page
    /// waits ([`Model::analyze_ahead`]) and changes places with `net` when the page shows that step.
    ahead: QNetwork,
    /// The step of a recording that `net`'s and `ahead`'s last forward passes analysed, if they analysed one.
    net_step: Option<ReplayStep>,
    ahead_step: Option<ReplayStep>,
    /// Shots make each forward pass a draw of its own, in the order the page shows the steps, so
    /// nothing is analysed ahead under them.
    shots: bool,
    info: checkpoint::CheckpointInfo,
    conv_grids: ConvGrids,
}

#[wasm_bindgen]
impl Model {
    /// Loads a checkpoint; a damaged or foreign file throws an Error that says what is wrong.
    #[wasm_bindgen(js_name = fromCheckpoint)]
    pub fn from_checkpoint(bytes: &[u8]) -> Result<Model, JsError> {
        let (net, info) = checkpoint::load(bytes)?;
        let ahead = net.clone();
        Ok(Model { net, ahead, net_step: None, ahead_step: None, shots: false, info, conv_grids: ConvGrids::default() })
    }

    /// `{model: {kind, qubits, layers, actions, ...}, game, preprocessing, step, seed}`.
    #[wasm_bindgen(getter)]
    pub fn info(&self) -> Result<JsValue, JsError> {
        to_js(&self.info)
    }

    /// The parameter groups the model has (of conv1, conv2, conv3, pre, pqc, hidden, post), in order:
    /// the groups fine-tuning can train.
    #[wasm_bindgen(getter)]
    pub fn groups(&self) -> Vec<String> {
        let mut groups: Vec<String> = Vec::new();
        for p in self.net.params() {
            if groups.last().map(String::as_str) != Some(p.group()) {
                groups.push(p.group().to_string());
            }
        }
        groups
    }

    #[wasm_bindgen(getter, js_name = parameterCount)]
    pub fn parameter_count(&self) -> usize {
        self.net.parameter_count()
    }

    /// Q-values of one observation (`84 * 84 * 4` bytes, frames on the last axis, newest last).
    pub fn forward(&mut self, observation: &[u8]) -> Result<Vec<f32>, JsError> {
        if observation.len() != OBS_LEN {
            return Err(JsError::new(&format!("an observation has {OBS_LEN} bytes, got {}", observation.len())));
        }
        self.net_step = None;
        Ok(self.net.forward(observation, 1)?.to_vec())
    }

    /// The last forward pass's latent features (the circuit's encoding angles for a hybrid model).
    pub fn latent(&self) -> Vec<f32> {
        self.net.latent().to_vec()
    }

    /// The circuit's variational angles θ (empty for a classical model), as the simulation uses them.
    pub fn theta(&self) -> Vec<f64> {
        self.net.circuit_theta().map(|t| t.iter().map(|&v| v as f64).collect()).unwrap_or_default()
    }

    /// The last forward pass's <Z_i> of every qubit (empty for a classical model).
    pub fn expectations(&self) -> Vec<f64> {
        self.net.expectations().map(<[f64]>::to_vec).unwrap_or_default()
    }

    /// The last forward pass's conv layers after their ReLU, for its first observation: an array of
    /// `{name, height, width, channels, values, max, active, channel_max}`, `values` a Float32Array
    /// of `height x width x channels` (channels innermost), `active` the share of values above zero,
    /// `channel_max` a Float32Array of each map's largest value.
    #[wasm_bindgen(js_name = convMaps)]
    pub fn conv_maps(&self) -> Result<js_sys::Array, JsError> {
        self.conv_objects(|_, layer, _| Ok(Some(js_sys::Float32Array::from(layer.sample(0)))))
    }

    /// Draws each conv layer's maps of the last forward pass into its canvas (conv1, conv2, conv3
    /// in order) as a grid of `columns` tiles a row, and returns what [`Model::conv_maps`] does
    /// but the values, which stay in wasm.
    #[wasm_bindgen(js_name = drawConvMaps)]
    pub fn draw_conv_maps(&mut self, canvases: Vec<CanvasRenderingContext2d>, columns: usize) -> Result<js_sys::Array, JsError> {
        let layers = self.net.conv_activations().len();
        if canvases.len() != layers || columns == 0 {
            return Err(JsError::new(&format!(
                "the conv maps are drawn into {layers} canvases of at least one tile a row, got {} canvases of {columns}",
                canvases.len()
            )));
        }
        let mut grids = std::mem::take(&mut self.conv_grids);
        let maps =
            self.conv_objects(|index, layer, summary| grids.draw(index, layer, summary.max, columns, &canvases[index]).map(|()| None));
        self.conv_grids = grids;
        maps
    }

    /// Each conv layer's `{name, height, width, channels, max, active, channel_max}`, with
    /// `values` if `values` gives them.
    fn conv_objects(
        &self,
        mut values: impl FnMut(usize, &ConvActivations, &ConvSummary) -> Result<Option<js_sys::Float32Array>, JsError>,
    ) -> Result<js_sys::Array, JsError> {
        if self.net.batch() == 0 {
            return Err(JsError::new("no forward pass yet: call analyze or forward first"));
        }
        let set = |object: &js_sys::Object, key: &str, value: JsValue| {
            js_sys::Reflect::set(object, &key.into(), &value).map_err(|_| JsError::new("cannot build the conv maps object"))
        };
        let maps = js_sys::Array::new();
        for (index, layer) in self.net.conv_activations().into_iter().enumerate() {
            let summary = ConvSummary::of(&layer);
            let map = js_sys::Object::new();
            set(&map, "name", layer.name.into())?;
            set(&map, "height", layer.height.into())?;
            set(&map, "width", layer.width.into())?;
            set(&map, "channels", layer.channels.into())?;
            if let Some(array) = values(index, &layer, &summary)? {
                set(&map, "values", array.into())?;
            }
            set(&map, "max", summary.max.into())?;
            set(&map, "active", summary.active.into())?;
            set(&map, "channel_max", js_sys::Float32Array::from(&summary.channel_max[..]).into())?;
            maps.push(&map);
        }
        Ok(maps)
    }

    /// The model as checkpoint bytes, loadable by `train eval` and by this page.
    pub fn checkpoint(&self) -> Vec<u8> {
        checkpoint::save(&self.net, &self.info)
    }

    /// Everything the page shows of one observation:
    /// `{q, greedy, latent, expectations, bloch: [[x, y, z] per qubit]}`.
    pub fn analyze(&mut self, observation: &[u8]) -> Result<JsValue, JsError> {
        self.forward(observation)?;
        self.analysis()
    }

    /// [`Model::analyze`] of step `step` of `replay`: what [`Model::analyze_ahead`] made of it,
    /// if it did, or a forward pass of its observation now.
    #[wasm_bindgen(js_name = analyzeStep)]
    pub fn analyze_step(&mut self, replay: &mut Replay, step: usize) -> Result<JsValue, JsError> {
        replay.check_step(step)?;
        let wanted = Some((replay.id, step));
        if self.ahead_step == wanted {
            std::mem::swap(&mut self.net, &mut self.ahead);
            std::mem::swap(&mut self.net_step, &mut self.ahead_step);
        } else if self.net_step != wanted {
            self.forward(&replay.observation(step)?)?;
            self.net_step = wanted;
        }
        self.analysis()
    }

    /// Analyses the step of `replay` after the one [`Model::analyze_step`] showed last, so that
    /// showing it next finds it done: the page calls this while it waits between frames. Returns
    /// false when there was nothing to do (that step is analysed, the recording ends, the last
    /// step shown is not of `replay`, or shots are drawn).
    #[wasm_bindgen(js_name = analyzeAhead)]
    pub fn analyze_ahead(&mut self, replay: &mut Replay) -> Result<bool, JsError> {
        let Some((recording, shown)) = self.net_step.filter(|&(recording, _)| recording == replay.id && !self.shots) else {
            return Ok(false);
        };
        let next = Some((recording, shown + 1));
        if shown + 1 >= replay.rec.steps() || self.ahead_step == next {
            return Ok(false);
        }
        self.ahead_step = None;
        self.ahead.forward(&replay.observation(shown + 1)?, 1)?;
        self.ahead_step = next;
        Ok(true)
    }

    /// The last forward pass, as [`Model::analyze`] returns it.
    fn analysis(&self) -> Result<JsValue, JsError> {
        let q = self.net.q_values().to_vec();
        to_js(&Analysis {
            greedy: qrl_core::model::greedy(&q),
            q,
            latent: self.net.latent().to_vec(),
            expectations: self.expectations(),
            bloch: self.net.bloch_vectors(0).unwrap_or_default(),
        })
    }

    /// Runs the circuit from now on as `{noise: {depolarizing, depolarizing_2q, amplitude_damping,
    /// readout}, shots, seed}` says (each left out: none; `shots` null: exact ⟨Z⟩), as the trainer
    /// runs it under the same setting. A model without a circuit takes only the exact setting.
    #[wasm_bindgen(js_name = setMeasurement)]
    pub fn set_measurement(&mut self, settings: JsValue) -> Result<(), JsError> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Settings {
            #[serde(default)]
            noise: Noise,
            #[serde(default)]
            shots: Option<usize>,
            #[serde(default)]
            seed: u64,
        }
        let s: Settings = serde_wasm_bindgen::from_value(settings).map_err(|e| JsError::new(&format!("measurement: {e}")))?;
        let measurement = Measurement { noise: s.noise, shots: s.shots };
        self.net.set_measurement(measurement, s.seed)?;
        self.ahead.set_measurement(measurement, s.seed)?;
        (self.net_step, self.ahead_step, self.shots) = (None, None, s.shots.is_some());
        Ok(())
    }

    /// The Q-values of the last observation [`Model::forward`] or [`Model::analyze`] saw, read
    /// `draws` times, `[draws, actions]`: its conv features go through the head as a batch, so
    /// with shots each row draws its own, and otherwise they are all the same.
    #[wasm_bindgen(js_name = qDraws)]
    pub fn q_draws(&mut self, draws: usize) -> Result<Vec<f32>, JsError> {
        let features = self.net.features();
        if features.is_empty() {
            return Err(JsError::new("qDraws reads the last observation's features: call analyze first"));
        }
        let draws = draws.clamp(1, 100);
        let features = features[..features.len() / self.net.batch()].repeat(draws);
        // The head's pass overwrites the circuit's last expectations.
        self.net_step = None;
        Ok(self.net.forward_head(&features, draws)?)
    }

    /// Throws unless `replay` was recorded on this model's game with as many actions.
    #[wasm_bindgen(js_name = checkCompatible)]
    pub fn check_compatible(&self, replay: &Replay) -> Result<(), JsError> {
        if replay.rec.info.game != self.info.game {
            return Err(JsError::new(&format!("the recording is of {}, the model plays {}", replay.rec.info.game, self.info.game)));
        }
        if replay.rec.actions() != self.info.model.actions {
            return Err(JsError::new("the recording and the model have different action sets"));
        }
        Ok(())
    }

    /// The paper's Q-value surface: inputs `i` and `j` of the pre-processing layer swept over
    /// `low..=high` on a `resolution x resolution` grid (i along rows... j along columns), all
    /// other inputs held at `features`. Returns `[resolution, resolution, actions]`.
    #[wasm_bindgen(js_name = qSurface)]
    pub fn q_surface(&mut self, features: &[f32], i: usize, j: usize, low: f32, high: f32, resolution: usize) -> Result<Vec<f32>, JsError> {
        if i >= features.len()
            || j >= features.len()
            || !(2..=128).contains(&resolution)
            || !(low.is_finite() && high.is_finite() && low < high)
        {
            return Err(JsError::new("q_surface: inputs out of range"));
        }
        let n = resolution * resolution;
        let mut batch = Vec::with_capacity(n * features.len());
        let at = |k: usize| low + (high - low) * k as f32 / (resolution - 1) as f32;
        for row in 0..resolution {
            for col in 0..resolution {
                let start = batch.len();
                batch.extend_from_slice(features);
                batch[start + i] = at(row);
                batch[start + j] = at(col);
            }
        }
        self.net_step = None;
        Ok(self.net.forward_head(&batch, n)?)
    }
}

/// The mean conv-stack output (the `pre` layer's inputs) over steps of a recording, which the
/// paper's Q-value surfaces hold fixed. It is summed a slice of steps at a time, so that the page
/// can show its progress over a long episode.
#[wasm_bindgen]
#[derive(Default)]
pub struct FeatureMean {
    sum: Vec<f64>,
    steps: usize,
}

/// Observations a forward pass of `FeatureMean::add` takes at once.
const FEATURE_BATCH: usize = 16;

#[wasm_bindgen]
impl FeatureMean {
    #[wasm_bindgen(constructor)]
    pub fn new() -> FeatureMean {
        FeatureMean::default()
    }

    /// Adds steps `from..to` of `replay`, as `model` sees them.
    pub fn add(&mut self, model: &mut Model, replay: &mut Replay, from: usize, to: usize) -> Result<(), JsError> {
        if from >= to || to > replay.rec.steps() {
            return Err(JsError::new(&format!("steps {from}..{to} are not a range of the recording's {} steps", replay.rec.steps())));
        }
        let mut observations = vec![0u8; FEATURE_BATCH * OBS_LEN];
        for start in (from..to).step_by(FEATURE_BATCH) {
            let batch = FEATURE_BATCH.min(to - start);
            for (k, observation) in observations.chunks_exact_mut(OBS_LEN).take(batch).enumerate() {
                replay.rec.observation(start + k, &mut replay.cache, observation);
            }
            model.net_step = None;
            model.net.forward(&observations[..batch * OBS_LEN], batch)?;
            let features = model.net.features();
            let width = features.len() / batch;
            self.sum.resize(width, 0.0);
            for row in features.chunks_exact(width) {
                self.sum.iter_mut().zip(row).for_each(|(s, &f)| *s += f as f64);
            }
        }
        self.steps += to - from;
        Ok(())
    }

    /// Steps added so far.
    #[wasm_bindgen(getter)]
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The mean of every feature over the steps added.
    pub fn mean(&self) -> Result<Vec<f32>, JsError> {
        if self.steps == 0 {
            return Err(JsError::new("no steps were added"));
        }
        Ok(self.sum.iter().map(|s| (s / self.steps as f64) as f32).collect())
    }
}

#[derive(Serialize)]
struct Analysis {
    q: Vec<f32>,
    greedy: usize,
    latent: Vec<f32>,
    expectations: Vec<f64>,
    bloch: Vec<[f64; 3]>,
}

/// A recorded game: raw frames and the native model's numbers per step.
#[wasm_bindgen]
pub struct Replay {
    rec: Recording,
    cache: FrameCache,
    /// Tells this recording from every other one the page loads, for the steps a model analysed.
    id: u64,
}

#[derive(Serialize)]
struct RecordedStep<'a> {
    action: u8,
    reward: f32,
    done: bool,
    episode_start: bool,
    screen: u32,
    q: &'a [f32],
    latent: &'a [f32],
    expectations: &'a [f32],
}

#[wasm_bindgen]
impl Replay {
    /// Parses a recording's payload (the page has already gunzipped the file).
    #[wasm_bindgen(js_name = fromBytes)]
    pub fn from_bytes(payload: &[u8]) -> Result<Replay, JsError> {
        static LOADED: AtomicU64 = AtomicU64::new(0);
        Ok(Replay { rec: Recording::parse(payload)?, cache: FrameCache::default(), id: LOADED.fetch_add(1, Ordering::Relaxed) })
    }

    #[wasm_bindgen(getter)]
    pub fn steps(&self) -> usize {
        self.rec.steps()
    }

    #[wasm_bindgen(getter, js_name = frameCount)]
    pub fn frame_count(&self) -> usize {
        self.rec.frame_count()
    }

    /// `{game, model, checkpoint_step, preprocessing, epsilon, seed, action_names, episodes}`, and
    /// `measurement` for a game played under noise or shots.
    #[wasm_bindgen(getter)]
    pub fn info(&self) -> Result<JsValue, JsError> {
        to_js(&self.rec.info)
    }

    fn check_step(&self, step: usize) -> Result<(), JsError> {
        if step < self.rec.steps() {
            Ok(())
        } else {
            Err(JsError::new(&format!("step {step} is past the recording's {} steps", self.rec.steps())))
        }
    }

    /// Frame `frame` as the emulator gave it: 210x160 palette indices.
    pub fn screen(&self, frame: usize) -> Result<Vec<u8>, JsError> {
        if frame >= self.rec.frame_count() {
            return Err(JsError::new(&format!("frame {frame} is past the recording's {} frames", self.rec.frame_count())));
        }
        Ok(self.rec.screen(frame))
    }

    /// Frame `frame` as 210x160 RGBA pixels.
    #[wasm_bindgen(js_name = screenRgba)]
    pub fn screen_rgba(&self, frame: usize) -> Result<Vec<u8>, JsError> {
        Ok(draw::screen_rgba(&self.screen(frame)?))
    }

    /// Draws frame `frame` into a canvas of 160x210: the pixels go from wasm memory into the
    /// canvas without a copy through JavaScript.
    #[wasm_bindgen(js_name = drawScreen)]
    pub fn draw_screen(&self, frame: usize, canvas: &CanvasRenderingContext2d) -> Result<(), JsError> {
        draw_screen(&self.screen(frame)?, canvas)
    }

    /// Step `step`'s observation, 84x84x4 bytes rebuilt from the raw frames by core's pipeline.
    pub fn observation(&mut self, step: usize) -> Result<Vec<u8>, JsError> {
        self.check_step(step)?;
        let mut out = vec![0u8; OBS_LEN];
        self.rec.observation(step, &mut self.cache, &mut out);
        Ok(out)
    }

    /// Makes the frames of the steps from `from` on that are not made yet, until `count` are made
    /// or the recording ends; returns the step to go on from (`steps` when every frame is made).
    /// The page calls this while it waits between frames, so that playing on shows made frames.
    pub fn prepare(&mut self, from: usize, count: usize) -> usize {
        let mut made = 0;
        let mut step = from;
        while step < self.rec.steps() && made < count {
            made += usize::from(self.rec.prepare(step, &mut self.cache));
            step += 1;
        }
        step
    }

    /// What was recorded at step `step`: `{action, reward, done, episode_start, screen, q, latent, expectations}`.
    pub fn recorded(&self, step: usize) -> Result<JsValue, JsError> {
        self.check_step(step)?;
        let r = &self.rec;
        let slice = |v: &'_ [f32], t: usize| -> std::ops::Range<usize> {
            let width = v.len() / r.steps();
            t * width..(t + 1) * width
        };
        to_js(&RecordedStep {
            action: r.action[step],
            reward: r.reward[step],
            done: r.done[step],
            episode_start: r.episode_start[step],
            screen: r.obs_frame[step],
            q: &r.q[slice(&r.q, step)],
            latent: &r.latent[slice(&r.latent, step)],
            expectations: &r.expectations[slice(&r.expectations, step)],
        })
    }

    /// Every recorded Q-value, `[steps, actions]` (for the timeline).
    #[wasm_bindgen(js_name = recordedQ)]
    pub fn recorded_q(&self) -> Vec<f32> {
        self.rec.q.clone()
    }

    /// Each latent feature's values over the recording, as the box of a box plot:
    /// `[{q1, median, q3, whisker_low, whisker_high, outliers}]`, one per feature (null for one
    /// without a finite value; none for `mnih`).
    #[wasm_bindgen(js_name = latentBoxes)]
    pub fn latent_boxes(&self) -> Result<JsValue, JsError> {
        let features = self.rec.latent.len() / self.rec.steps();
        let boxes: Vec<Option<BoxStats>> = (0..features)
            .map(|k| {
                let values: Vec<f64> = self.rec.latent.iter().skip(k).step_by(features).map(|&v| v as f64).collect();
                BoxStats::of(&values)
            })
            .collect();
        to_js(&boxes)
    }
}

/// The trainer's DQN hyperparameters with their defaults (`qrl_core::dqn::DqnConfig`): the
/// fine-tune panel starts from these and sends them back, changed, to [`FineTuner::new`].
#[wasm_bindgen(js_name = dqnDefaults)]
pub fn dqn_defaults() -> Result<JsValue, JsError> {
    to_js(&DqnConfig::default())
}

/// What the page sets for fine-tuning: the trainer's hyperparameters, of which the replay and
/// exploration keys go unused (the transitions are the recording's).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FineTuneSettings {
    dqn: DqnConfig,
    #[serde(default)]
    seed: u64,
}

/// TD learning with a target network on a recording's transitions: the trainer's own update.
#[wasm_bindgen]
pub struct FineTuner {
    learner: Learner,
    info: checkpoint::CheckpointInfo,
    memory: ReplayMemory,
    rng: Rng,
    batch: Batch,
    batch_size: usize,
    target_every: u64,
    updates: u64,
}

#[wasm_bindgen]
impl FineTuner {
    #[wasm_bindgen(constructor)]
    pub fn new(model: &Model, replay: &Replay, settings: JsValue) -> Result<FineTuner, JsError> {
        model.check_compatible(replay)?;
        let s: FineTuneSettings =
            serde_wasm_bindgen::from_value(settings).map_err(|e| JsError::new(&format!("fine-tune settings: {e}")))?;
        s.dqn.validate()?;
        let memory = replay.rec.replay_memory();
        Ok(FineTuner {
            learner: Learner::new(model.net.clone(), s.dqn.update_config()),
            info: model.info.clone(),
            memory,
            rng: Rng::stream(s.seed, "fine-tune"),
            batch: Batch::default(),
            batch_size: s.dqn.batch_size,
            target_every: s.dqn.target_update_every(),
            updates: 0,
        })
    }

    /// Runs `n` updates; returns `{updates, loss, mean_max_q, active_features}` (means over the
    /// `n`; `active_features` is the share of conv features above zero, 0 once the stack has died).
    pub fn step(&mut self, n: usize) -> Result<JsValue, JsError> {
        let (mut loss, mut max_q, mut active) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            self.memory.sample(&mut self.rng, self.batch_size, &mut self.batch)?;
            let stats = self.learner.update(&self.batch)?;
            loss += stats.loss;
            max_q += stats.mean_max_q;
            active += stats.active_features;
            self.updates += 1;
            if self.updates.is_multiple_of(self.target_every) {
                self.learner.sync_target();
            }
        }
        #[derive(Serialize)]
        struct Progress {
            updates: u64,
            loss: f64,
            mean_max_q: f64,
            active_features: f64,
        }
        let mean = |sum: f64| sum / n.max(1) as f64;
        to_js(&Progress { updates: self.updates, loss: mean(loss), mean_max_q: mean(max_q), active_features: mean(active) })
    }

    /// Changes the learning rates (`{conv1, ..., post}`) without losing Adam's state.
    #[wasm_bindgen(js_name = setRates)]
    pub fn set_rates(&mut self, rates: JsValue) -> Result<(), JsError> {
        let rates: LearningRates = serde_wasm_bindgen::from_value(rates).map_err(|e| JsError::new(&format!("learning rates: {e}")))?;
        self.learner.adam.rates = rates;
        Ok(())
    }

    /// The fine-tuned model as checkpoint bytes (for the page's panels and for download).
    pub fn checkpoint(&self) -> Vec<u8> {
        checkpoint::save(&self.learner.online, &self.info)
    }
}
