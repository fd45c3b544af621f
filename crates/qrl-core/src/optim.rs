//! Adam as Keras implements it, with one learning rate per named group of parameters.
//!
//! Per step t, for a parameter w with gradient g:
//!   alpha = lr * sqrt(1 - beta2^t) / (1 - beta1^t)
//!   m += (1 - beta1) (g - m);   v += (1 - beta2) (g^2 - v)
//!   w -= alpha * m / (sqrt(v) + epsilon)
//! (epsilon is added to the uncorrected sqrt(v), as in Keras and TensorFlow). A group's rate of 0
//! freezes it.

use crate::layers::Param;
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

/// The learning rate of every group of the paper's models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(deny_unknown_fields)]
pub struct LearningRates {
    /// Learning rate of the first conv layer
    pub conv1: f64,
    /// Learning rate of the second conv layer
    pub conv2: f64,
    /// Learning rate of the third conv layer
    pub conv3: f64,
    /// Learning rate of the linear pre-processing layer (hybrid) or bottleneck (classical): conv
    /// features to the n*L latent features
    pub pre: f64,
    /// Learning rate of the circuit's angles theta
    pub pqc: f64,
    /// Learning rate of the 512-unit hidden layer (classical, mnih)
    pub hidden: f64,
    /// Learning rate of the final layer, to the Q-values: the one the paper varies
    pub post: f64,
}

/// The groups' names, in the order of the fields above (the config keys `lr.conv1`, ...).
pub const GROUPS: &[&str] = <LearningRates as DocumentedFields>::FIELD_NAMES;

impl LearningRates {
    pub fn uniform(rate: f64) -> Self {
        Self { conv1: rate, conv2: rate, conv3: rate, pre: rate, pqc: rate, hidden: rate, post: rate }
    }

    /// The rates in the order of [`GROUPS`].
    pub fn to_array(&self) -> [f64; 7] {
        let Self { conv1, conv2, conv3, pre, pqc, hidden, post } = *self;
        [conv1, conv2, conv3, pre, pqc, hidden, post]
    }

    pub fn get(&self, group: &str) -> Option<f64> {
        GROUPS.iter().position(|g| *g == group).map(|i| self.to_array()[i])
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(deny_unknown_fields)]
pub struct AdamConfig {
    /// Adam's decay rate of the first moment
    pub beta1: f64,
    /// Adam's decay rate of the second moment
    pub beta2: f64,
    /// Adam's epsilon, added to the uncorrected sqrt(v) (TensorFlow's default)
    pub epsilon: f64,
}

impl Default for AdamConfig {
    /// Keras' defaults.
    fn default() -> Self {
        Self { beta1: 0.9, beta2: 0.999, epsilon: 1e-7 }
    }
}

/// Adam's state: the step count and both moments of every parameter, in the model's `params()` order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub config: AdamConfig,
    pub rates: LearningRates,
    pub step: u64,
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    pub fn new(params: &[&Param], rates: LearningRates, config: AdamConfig) -> Self {
        let zeros = || params.iter().map(|p| vec![0.0; p.value.len()]).collect();
        Self { config, rates, step: 0, m: zeros(), v: zeros() }
    }

    /// One update of every parameter from its `grad`.
    pub fn update(&mut self, params: Vec<&mut Param>) {
        assert_eq!(params.len(), self.m.len(), "Adam: the model has other parameters than the optimiser");
        self.step += 1;
        let AdamConfig { beta1, beta2, epsilon } = self.config;
        let t = self.step as i32;
        let correction = (1.0 - beta2.powi(t)).sqrt() / (1.0 - beta1.powi(t));
        let (b1, b2, eps) = ((1.0 - beta1) as f32, (1.0 - beta2) as f32, epsilon as f32);
        // Every weight is updated alone, so the work splits into chunks that run on all cores.
        let mut chunks = Vec::new();
        for ((p, m), v) in params.into_iter().zip(&mut self.m).zip(&mut self.v) {
            let rate = self.rates.get(p.group()).unwrap_or_else(|| panic!("no learning rate for {}", p.name));
            if rate == 0.0 {
                continue;
            }
            let alpha = (rate * correction) as f32;
            let parts = p.value.chunks_mut(CHUNK).zip(p.grad.chunks(CHUNK)).zip(m.chunks_mut(CHUNK)).zip(v.chunks_mut(CHUNK));
            chunks.extend(parts.map(|(((w, g), m), v)| (alpha, w, g, m, v)));
        }
        crate::parallel::for_each(chunks.into_iter(), &mut Vec::<()>::new(), |(alpha, w, g, m, v), _| {
            for (((w, &g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = flush_subnormal(*m + (g - *m) * b1);
                *v = flush_subnormal(*v + (g * g - *v) * b2);
                *w -= alpha * *m / (v.sqrt() + eps);
            }
        });
    }
}

/// 0 for a subnormal float. A weight whose gradient stays 0 (an input a ReLU keeps at 0) decays its
/// moments into the subnormal range, where they stick (m - m/10 rounds back to m at 4 units of
/// the last place) and every later step computes on them about 60 times slower: the Mnih model's
/// 1.6M hidden weights spent a quarter of training there. TensorFlow, which the paper used, runs
/// its CPU kernels with subnormals flushed to zero; a moment below 1.2e-38 moves no weight anyway
/// (it is divided by at least epsilon = 1e-7 and scaled by the learning rate).
fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// Weights per piece of Adam's work.
const CHUNK: usize = 16 * 1024;

#[cfg(test)]
mod tests {
    use super::*;

    fn param(group: &str, value: f32, grad: f32) -> Param {
        let mut p = Param::zeros(format!("{group}.weight"), vec![1]);
        p.value[0] = value;
        p.grad[0] = grad;
        p
    }

    #[test]
    fn each_group_name_reads_its_own_rate() {
        let rates = LearningRates { conv1: 1.0, conv2: 2.0, conv3: 3.0, pre: 4.0, pqc: 5.0, hidden: 6.0, post: 7.0 };
        let json = serde_json::to_value(&rates).unwrap();
        assert_eq!(GROUPS.len(), json.as_object().unwrap().len());
        for group in GROUPS {
            assert_eq!(rates.get(group), json[group].as_f64(), "{group}");
        }
        assert_eq!(rates.get("conv4"), None);
    }

    #[test]
    fn moments_of_a_weight_without_gradient_reach_zero_not_a_subnormal() {
        let mut p = param("pre", 1.0, 1e-3);
        let mut adam = Adam::new(&[&p], LearningRates::uniform(0.1), AdamConfig::default());
        adam.update(vec![&mut p]);
        p.grad[0] = 0.0;
        // Unflushed, m falls by a tenth a step and sticks at 6e-45 (4 units of the last place) after 877.
        for _ in 0..1000 {
            adam.update(vec![&mut p]);
            assert!(adam.m[0][0] == 0.0 || adam.m[0][0].is_normal(), "m = {:e}", adam.m[0][0]);
        }
        assert_eq!(adam.m[0][0], 0.0);
        assert!(adam.v[0][0].is_normal(), "v decays by 0.999 a step: still normal, {:e}", adam.v[0][0]);

        adam.m[0][0] = 1e-40;
        adam.v[0][0] = 1e-41;
        let w = p.value[0];
        adam.update(vec![&mut p]);
        assert_eq!((adam.m[0][0], adam.v[0][0], p.value[0]), (0.0, 0.0, w));
    }

    #[test]
    fn two_steps_by_hand() {
        // lr 0.1, w = 1, g = 0.5 then g = -0.25. By hand (Keras' formula):
        // t=1: m = 0.05, v = 0.00025, alpha = 0.1 sqrt(0.001) / 0.1 = 0.0316227766,
        //      w = 1 - 0.0316227766 * 0.05 / (0.0158113883 + 1e-7) = 0.9000006325
        // t=2: m = 0.045 - 0.025 = 0.02, v = 0.00024975 + 0.0000625 = 0.00031225,
        //      alpha = 0.1 sqrt(1 - 0.998001) / (1 - 0.81) = 0.0235320... ,
        //      w = 0.9000006325 - alpha * 0.02 / (sqrt(0.00031225) + 1e-7)
        let mut p = param("post", 1.0, 0.5);
        let mut frozen = param("conv1", 1.0, 0.5);
        let mut rates = LearningRates::uniform(0.1);
        rates.conv1 = 0.0;
        let mut adam = Adam::new(&[&p, &frozen], rates, AdamConfig::default());
        adam.update(vec![&mut p, &mut frozen]);
        assert!((p.value[0] - 0.900_000_63).abs() < 1e-6, "{}", p.value[0]);
        assert!((adam.m[0][0] - 0.05).abs() < 1e-8 && (adam.v[0][0] - 0.000_25).abs() < 1e-9, "{:?} {:?}", adam.m, adam.v);
        p.grad[0] = -0.25;
        adam.update(vec![&mut p, &mut frozen]);
        let alpha2 = 0.1 * (1.0f64 - 0.999f64.powi(2)).sqrt() / (1.0 - 0.9f64.powi(2));
        let expected = 0.900_000_632_5 - alpha2 * 0.02 / (0.000_312_25f64.sqrt() + 1e-7);
        assert!((p.value[0] as f64 - expected).abs() < 1e-6, "{} vs {expected}", p.value[0]);
        assert!((expected - 0.873_367).abs() < 1e-5, "the hand value itself: {expected}");
        assert_eq!(frozen.value[0], 1.0, "a rate of 0 freezes the group");
    }

    #[test]
    fn first_step_moves_every_weight_by_about_the_learning_rate() {
        let mut p = Param::zeros("pre.weight".into(), vec![3]);
        p.grad = vec![0.1, -2.0, 50.0];
        let mut adam = Adam::new(&[&p], LearningRates::uniform(2.5e-4), AdamConfig::default());
        adam.update(vec![&mut p]);
        for (w, g) in p.value.iter().zip(&p.grad) {
            assert!((w + 2.5e-4 * g.signum()).abs() < 1e-7, "{w}");
        }
    }

    #[test]
    fn a_parameter_of_several_chunks_moves_every_weight_as_a_single_one_would() {
        let len = 2 * CHUNK + 5;
        let mut big = Param::zeros("conv2.weight".into(), vec![len]);
        big.value = (0..len).map(|i| (i % 7) as f32 - 3.0).collect();
        big.grad = (0..len).map(|i| ((i * 13) % 11) as f32 - 5.0).collect();
        let mut adam = Adam::new(&[&big], LearningRates::uniform(0.01), AdamConfig::default());
        let before = big.clone();
        adam.update(vec![&mut big]);
        for i in [0, CHUNK - 1, CHUNK, 2 * CHUNK, len - 1] {
            let mut one = param("conv2", before.value[i], before.grad[i]);
            let mut single = Adam::new(&[&one], LearningRates::uniform(0.01), AdamConfig::default());
            single.update(vec![&mut one]);
            assert_eq!(big.value[i], one.value[0], "weight {i}");
            assert_eq!((adam.m[0][i], adam.v[0][i]), (single.m[0][0], single.v[0][0]), "moments of weight {i}");
        }
    }
}
