//! Every layer and every whole model against central finite differences, and the conv layer
//! against the textbook definition of a convolution.

use qrl_core::circuit::Circuit;
use qrl_core::layers::{
    relu_backward, relu_forward, tanh_pi_backward, tanh_pi_forward, CircuitGradient, Conv2d, ConvInput, Linear, PqcLayer,
};
use qrl_core::model::{LatentActivation, ModelConfig, ModelError, QNetwork};
use qrl_core::observation::OBS_LEN;
use qrl_core::optim::GROUPS as ALL_GROUPS;
use qrl_core::rng::Rng;

fn normals(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

/// Checks `analytic[i]` against central differences of `loss` in coordinate i of `values`.
fn check_elementwise(name: &str, values: &mut [f32], analytic: &[f32], h: f32, tolerance: f64, mut loss: impl FnMut(&[f32]) -> f64) {
    let scale = analytic.iter().fold(0.0f64, |m, g| m.max(g.abs() as f64)).max(1e-3);
    for i in 0..values.len() {
        let keep = values[i];
        values[i] = keep + h;
        let plus = loss(values);
        values[i] = keep - h;
        let minus = loss(values);
        values[i] = keep;
        let numeric = (plus - minus) / (2.0 * h as f64);
        let err = (numeric - analytic[i] as f64).abs() / scale;
        assert!(err < tolerance, "{name}[{i}]: analytic {} numeric {numeric} (relative error {err:e})", analytic[i]);
    }
}

/// conv(input) by its definition, in f64.
fn textbook_conv(conv: &Conv2d, input: &[f32], batch: usize) -> Vec<f64> {
    let (h, w, c, k, s, out_c) = (conv.in_h, conv.in_w, conv.in_c, conv.kernel, conv.stride, conv.out_c);
    let mut out = Vec::with_capacity(batch * conv.output_len());
    for n in 0..batch {
        for oy in 0..conv.out_h {
            for ox in 0..conv.out_w {
                for o in 0..out_c {
                    let mut sum = conv.bias.value[o] as f64;
                    for ky in 0..k {
                        for kx in 0..k {
                            for i in 0..c {
                                let x = input[((n * h + oy * s + ky) * w + ox * s + kx) * c + i];
                                sum += x as f64 * conv.weight.value[((ky * k + kx) * c + i) * out_c + o] as f64;
                            }
                        }
                    }
                    out.push(sum);
                }
            }
        }
    }
    out
}

/// (input h, w, c, output channels, kernel, stride, batch): a small odd one, and conv2 and conv1
/// of the models with batches that split into several pieces (the last one short), which take
/// the AVX-512 product where there is one.
const CONV_GEOMETRIES: [(usize, usize, usize, usize, usize, usize, usize); 3] =
    [(11, 9, 3, 5, 3, 2, 2), (20, 20, 32, 64, 4, 2, 5), (84, 84, 4, 32, 8, 4, 3)];

#[test]
fn conv2d_forward_is_the_textbook_convolution() {
    let mut rng = Rng::seed(1);
    for (h, w, c, out_c, k, s, batch) in CONV_GEOMETRIES {
        let mut conv = Conv2d::new("c", (h, w, c), out_c, k, s, &mut rng);
        conv.bias.value = normals(&mut rng, out_c);
        let input = normals(&mut rng, batch * h * w * c);
        let mut out = Vec::new();
        conv.forward(ConvInput::Floats(&input), batch, &mut out);
        let expected = textbook_conv(&conv, &input, batch);
        assert_eq!(out.len(), expected.len());
        for (i, (&got, &want)) in out.iter().zip(&expected).enumerate() {
            assert!((got as f64 - want).abs() < 1e-4 * (1.0 + want.abs()), "{h}x{w}x{c} -> {out_c} output {i}: {got} vs {want}");
        }
        // Bytes scaled on the fly give the same as floats scaled first.
        let bytes: Vec<u8> = (0..batch * h * w * c).map(|_| rng.below(256) as u8).collect();
        let scaled: Vec<f32> = bytes.iter().map(|&b| b as f32 / 255.0).collect();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        conv.forward(ConvInput::Floats(&scaled), batch, &mut a);
        conv.forward(ConvInput::Bytes(&bytes, 1.0 / 255.0), batch, &mut b);
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6));
    }
    assert_eq!(Conv2d::new("c", (11, 9, 3), 5, 3, 2, &mut rng).out_h, 5);
}

/// A conv layer of the given geometry, a random input, and the gradients of the loss
/// `<conv(input), r>` for a random `r`: (layer with its weight gradients, input, r, d/d input).
fn conv_with_gradients(
    rng: &mut Rng,
    (h, w, c, out_c, k, s, batch): (usize, usize, usize, usize, usize, usize, usize),
) -> (Conv2d, Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut conv = Conv2d::new("c", (h, w, c), out_c, k, s, rng);
    let input = normals(rng, batch * h * w * c);
    let r = normals(rng, batch * conv.output_len());
    let mut out = Vec::new();
    conv.forward(ConvInput::Floats(&input), batch, &mut out);
    let mut grad_input = Vec::new();
    conv.backward(ConvInput::Floats(&input), &r, Some(&mut grad_input));
    (conv, input, r, grad_input)
}

/// `<conv(input), r>`, the loss whose gradients `conv_with_gradients` takes.
fn conv_loss(conv: &mut Conv2d, input: &[f32], r: &[f32]) -> f64 {
    let mut out = Vec::new();
    conv.forward(ConvInput::Floats(input), r.len() / conv.output_len(), &mut out);
    dot(&out, r)
}

#[test]
fn conv2d_backward_matches_finite_differences() {
    let (conv, input, r, grad_input) = conv_with_gradients(&mut Rng::seed(2), (9, 8, 2, 3, 4, 2, 2));
    let (gw, gb) = (conv.weight.grad.clone(), conv.bias.grad.clone());
    // The layer is linear in each argument, so the differences are exact up to rounding.
    let loss = |conv: &mut Conv2d, input: &[f32]| conv_loss(conv, input, &r);
    let mut probe = conv.clone();
    check_elementwise("d/d input", &mut input.clone(), &grad_input, 0.5, 1e-4, |x| loss(&mut probe, x));
    let mut weights = conv.weight.value.clone();
    check_elementwise("d/d weight", &mut weights, &gw, 0.5, 1e-4, |wv| {
        probe.weight.value.copy_from_slice(wv);
        loss(&mut probe, &input)
    });
    probe.weight.value.copy_from_slice(&conv.weight.value);
    let mut bias = conv.bias.value.clone();
    check_elementwise("d/d bias", &mut bias, &gb, 0.5, 1e-4, |bv| {
        probe.bias.value.copy_from_slice(bv);
        loss(&mut probe, &input)
    });
}

/// The models' conv2 and conv1 geometries, whose batches split into pieces: the gradients along
/// a random direction of the weights and of the input against central differences (exact up to
/// rounding, the layer being linear in each).
#[test]
fn conv2d_backward_over_pieces_matches_directional_differences() {
    let mut rng = Rng::seed(4);
    for &geometry in &CONV_GEOMETRIES[1..] {
        let (h, w, c) = (geometry.0, geometry.1, geometry.2);
        let (conv, input, r, grad_input) = conv_with_gradients(&mut rng, geometry);
        let loss = |conv: &mut Conv2d, input: &[f32]| conv_loss(conv, input, &r);
        let along = |values: &[f32], d: &[f32], t: f32| -> Vec<f32> { values.iter().zip(d).map(|(v, d)| v + t * d).collect() };
        let mut probe = conv.clone();
        let d = normals(&mut rng, input.len());
        let numeric = (loss(&mut probe, &along(&input, &d, 0.5)) - loss(&mut probe, &along(&input, &d, -0.5))) / 1.0;
        let analytic = dot(&grad_input, &d);
        assert!((numeric - analytic).abs() < 1e-3 * analytic.abs().max(1.0), "{h}x{w}x{c} d/d input: {analytic} vs {numeric}");
        let d = normals(&mut rng, conv.weight.value.len());
        probe.weight.value = along(&conv.weight.value, &d, 0.5);
        let plus = loss(&mut probe, &input);
        probe.weight.value = along(&conv.weight.value, &d, -0.5);
        let minus = loss(&mut probe, &input);
        let analytic = dot(&conv.weight.grad, &d);
        assert!(
            ((plus - minus) - analytic).abs() < 1e-3 * analytic.abs().max(1.0),
            "{h}x{w}x{c} d/d weight: {analytic} vs {}",
            plus - minus
        );
    }
}

#[test]
fn linear_backward_matches_finite_differences() {
    let mut rng = Rng::seed(3);
    let (inputs, outputs, batch) = (7, 5, 3);
    let mut layer = Linear::new("l", inputs, outputs, &mut rng);
    layer.bias.value = normals(&mut rng, outputs);
    let input = normals(&mut rng, batch * inputs);
    let r = normals(&mut rng, batch * outputs);
    let mut out = Vec::new();
    layer.forward(&input, batch, &mut out);
    let expected0: f32 = layer.bias.value[0] + (0..inputs).map(|i| input[i] * layer.weight.value[i * outputs]).sum::<f32>();
    assert!((out[0] - expected0).abs() < 1e-5, "y = x W + b");
    let mut grad_input = Vec::new();
    layer.backward(&r, Some(&mut grad_input));
    let mut probe = layer.clone();
    let loss = |l: &mut Linear, x: &[f32]| {
        let mut out = Vec::new();
        l.forward(x, batch, &mut out);
        dot(&out, &r)
    };
    check_elementwise("d/d input", &mut input.clone(), &grad_input, 0.5, 1e-4, |x| loss(&mut probe, x));
    let mut weights = layer.weight.value.clone();
    check_elementwise("d/d weight", &mut weights, &layer.weight.grad, 0.5, 1e-4, |wv| {
        probe.weight.value.copy_from_slice(wv);
        loss(&mut probe, &input)
    });
    probe.weight.value.copy_from_slice(&layer.weight.value);
    let mut bias = layer.bias.value.clone();
    check_elementwise("d/d bias", &mut bias, &layer.bias.grad, 0.5, 1e-4, |bv| {
        probe.bias.value.copy_from_slice(bv);
        loss(&mut probe, &input)
    });
}

#[test]
fn activations_backward_match_finite_differences() {
    let mut rng = Rng::seed(4);
    // Keep ReLU inputs away from its kink, where no difference quotient is meaningful.
    let x: Vec<f32> = normals(&mut rng, 50).into_iter().map(|v| if v.abs() < 0.1 { v + 0.3 } else { v }).collect();
    let r = normals(&mut rng, 50);
    for (name, forward, backward) in
        [("relu", relu_forward as fn(&mut [f32]), relu_backward as fn(&[f32], &mut [f32])), ("tanh_pi", tanh_pi_forward, tanh_pi_backward)]
    {
        let mut y = x.clone();
        forward(&mut y);
        let mut g = r.clone();
        backward(&y, &mut g);
        check_elementwise(name, &mut x.clone(), &g, 1e-2, 1e-3, |xv| {
            let mut y = xv.to_vec();
            forward(&mut y);
            dot(&y, &r)
        });
    }
    let mut y = vec![0.5f32];
    tanh_pi_forward(&mut y);
    assert!((y[0] - std::f32::consts::PI * 0.5f32.tanh()).abs() < 1e-6);
}

#[test]
fn pqc_layer_backward_matches_finite_differences_with_both_gradient_methods() {
    for gradient in [CircuitGradient::Adjoint, CircuitGradient::ParameterShift] {
        let mut rng = Rng::seed(5);
        let batch = 3;
        let mut layer = PqcLayer::new("pqc", Circuit::new(3, 2).unwrap(), gradient, &mut rng);
        layer.theta.value = normals(&mut rng, layer.theta.value.len());
        let input = normals(&mut rng, batch * 6);
        let r = normals(&mut rng, batch * 3);
        let mut out = Vec::new();
        layer.forward(&input, batch, &mut out).unwrap();
        let mut grad_input = Vec::new();
        layer.backward(&r, &mut grad_input).unwrap();
        let mut probe = layer.clone();
        let loss = |l: &mut PqcLayer, x: &[f32]| {
            let mut out = Vec::new();
            l.forward(x, batch, &mut out).unwrap();
            dot(&out, &r)
        };
        check_elementwise("d/d input", &mut input.clone(), &grad_input, 1e-2, 1e-3, |x| loss(&mut probe, x));
        let mut theta = layer.theta.value.clone();
        check_elementwise("d/d theta", &mut theta, &layer.theta.grad, 1e-2, 1e-3, |t| {
            probe.theta.value.copy_from_slice(t);
            loss(&mut probe, &input)
        });
    }
}

/// Directional derivative of L = sum(r * Q) along a random unit direction in the parameters whose
/// group is in `groups`, against backward's gradient.
fn check_model_direction(config: ModelConfig, groups: &[&str], tolerance: f64) {
    let mut rng = Rng::seed(6);
    let batch = 2;
    let mut net = QNetwork::new(config.clone(), 9).unwrap();
    let obs: Vec<u8> = (0..batch * OBS_LEN).map(|_| rng.below(256) as u8).collect();
    let r = normals(&mut rng, batch * config.actions);
    net.zero_grad();
    net.forward(&obs, batch).unwrap();
    let other_batch = net.backward(&obs[..OBS_LEN], &r);
    assert!(
        matches!(other_batch, Err(ModelError::Observation { expected, got, batch: 2 }) if expected == 2 * OBS_LEN && got == OBS_LEN),
        "{other_batch:?}"
    );
    net.backward(&obs, &r).unwrap();
    let selected: Vec<usize> = (0..net.params().len()).filter(|&i| groups.contains(&net.params()[i].group())).collect();
    assert!(!selected.is_empty());
    // Along the gradient itself the change of the loss is largest, so f32 rounding in the forward
    // pass matters least; a wrong gradient (a sign, a missing term) still changes the answer.
    let mut direction: Vec<Vec<f32>> = selected.iter().map(|&i| net.params()[i].grad.clone()).collect();
    let norm = direction.iter().flatten().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt() as f32;
    direction.iter_mut().flatten().for_each(|v| *v /= norm);
    let analytic: f64 = selected.iter().zip(&direction).map(|(&i, d)| dot(&net.params()[i].grad, d)).sum();

    // Small enough that few ReLUs change sides (the classical hidden layer has 512 of them on
    // pre-activations of about 0.02), large enough that f32 rounding stays far below the change.
    let h = 1e-4f32;
    let shifted = |sign: f32| {
        let mut probe = net.clone();
        let mut params = probe.params_mut();
        for (&i, d) in selected.iter().zip(&direction) {
            for (v, dv) in params[i].value.iter_mut().zip(d) {
                *v += sign * h * dv;
            }
        }
        dot(probe.forward(&obs, batch).unwrap(), &r)
    };
    let numeric = (shifted(1.0) - shifted(-1.0)) / (2.0 * h as f64);
    let err = (numeric - analytic).abs() / analytic.abs().max(1e-6);
    assert!(
        err < tolerance && analytic.abs() > 1e-6,
        "{:?} {groups:?}: analytic {analytic:e} numeric {numeric:e} (relative error {err:e})",
        config.kind
    );
}

#[test]
fn hybrid_model_gradients_reach_through_the_circuit_into_the_conv_stack() {
    let config = ModelConfig::hybrid(4, 4, 3);
    for group in ALL_GROUPS.iter().filter(|g| !matches!(**g, "hidden")) {
        check_model_direction(config.clone(), &[group], 1e-2);
    }
    check_model_direction(config.clone(), ALL_GROUPS, 1e-2);
    let tanh = ModelConfig { latent_activation: LatentActivation::TanhPi, ..config };
    check_model_direction(tanh, &["conv1", "pre", "pqc"], 1e-2);
}

#[test]
fn classical_model_gradients_match_finite_differences() {
    let config = ModelConfig::classical(4, 4, 3);
    // Looser: the ReLU after the bottleneck puts many units near their kink (see `h`).
    for group in ALL_GROUPS.iter().filter(|g| !matches!(**g, "pqc")) {
        check_model_direction(config.clone(), &[group], 3e-2);
    }
}

#[test]
fn mnih_model_gradients_match_finite_differences() {
    check_model_direction(ModelConfig::mnih(3), &["conv1", "conv3", "hidden", "post"], 3e-2);
}

#[test]
fn parameter_counts_are_the_papers() {
    let count = |config| QNetwork::new(config, 0).unwrap().parameter_count();
    assert_eq!(count(ModelConfig::hybrid(4, 4, 3)), 128_251);
    assert_eq!(count(ModelConfig::classical(4, 4, 3)), 138_419);
    assert_eq!(count(ModelConfig::mnih(3)), 1_685_667);
    assert_eq!(count(ModelConfig::hybrid(6, 6, 3)), 77_984 + 3136 * 36 + 36 + 3 * 6 * 7 + 6 * 3 + 3);
}

#[test]
fn initialisation_follows_the_paper_and_the_seed() {
    let net = QNetwork::new(ModelConfig::hybrid(4, 4, 3), 1).unwrap();
    for p in net.params() {
        let max = p.value.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        match (p.group(), p.name.ends_with(".bias")) {
            (_, true) => assert_eq!(max, 0.0, "{} is zero", p.name),
            ("pqc", _) => {
                let sd = (p.value.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / p.value.len() as f64).sqrt();
                assert!((0.015..0.05).contains(&sd), "theta sd {sd}, expected about 0.01 pi");
            }
            _ => {
                let (fan_in, fan_out) = match p.shape[..] {
                    [k1, k2, i, o] => (k1 * k2 * i, k1 * k2 * o),
                    [i, o] => (i, o),
                    _ => unreachable!(),
                };
                let limit = (6.0 / (fan_in + fan_out) as f32).sqrt();
                assert!(max <= limit, "{}: max {max}, limit {limit}", p.name);
                if p.value.len() > 1000 {
                    assert!(max > 0.99 * limit, "{}: max {max} should nearly reach {limit}", p.name);
                }
            }
        }
    }
    let again = QNetwork::new(ModelConfig::hybrid(4, 4, 3), 1).unwrap();
    let other = QNetwork::new(ModelConfig::hybrid(4, 4, 3), 2).unwrap();
    assert_eq!(net.params()[0].value, again.params()[0].value);
    assert_ne!(net.params()[0].value, other.params()[0].value);
}

#[test]
fn the_head_alone_gives_the_whole_models_q_values_and_bloch_vectors_agree() {
    let mut rng = Rng::seed(12);
    let obs: Vec<u8> = (0..2 * OBS_LEN).map(|_| rng.below(256) as u8).collect();
    for config in [ModelConfig::hybrid(4, 4, 3), ModelConfig::classical(4, 4, 3), ModelConfig::mnih(3)] {
        let mut net = QNetwork::new(config.clone(), 3).unwrap();
        let q = net.forward(&obs, 2).unwrap().to_vec();
        let features = net.features().to_vec();
        if let (Some(z), Some(bloch)) = (net.expectations().map(|z| z.to_vec()), net.bloch_vectors(1)) {
            for (i, b) in bloch.iter().enumerate() {
                assert!((b[2] - z[4 + i]).abs() < 1e-6, "qubit {i}");
            }
        }
        assert_eq!(net.forward_head(&features, 2).unwrap(), q, "{:?}", config.kind);
    }
}

#[test]
fn the_conv_activations_shown_are_each_layer_applied_by_definition() {
    let mut rng = Rng::seed(13);
    let batch = 2;
    let obs: Vec<u8> = (0..batch * OBS_LEN).map(|_| rng.below(256) as u8).collect();
    let mut net = QNetwork::new(ModelConfig::hybrid(4, 4, 3), 4).unwrap();
    // Biases of both signs, so that every layer has live and dead outputs.
    for p in net.params_mut().into_iter().filter(|p| p.name.ends_with(".bias")) {
        p.value = normals(&mut rng, p.value.len()).iter().map(|v| 0.05 * v).collect();
    }
    net.forward(&obs, batch).unwrap();
    let layers = net.conv_activations();
    let shapes: Vec<_> = layers.iter().map(|l| (l.name, l.height, l.width, l.channels)).collect();
    assert_eq!(shapes, [("conv1", 20, 20, 32), ("conv2", 9, 9, 64), ("conv3", 7, 7, 64)]);
    let weights = |name: &str| net.params().into_iter().find(|p| p.name == name).unwrap().value.clone();
    // Each layer is checked on the model's own input to it, so errors do not compound.
    let mut input: Vec<f32> = obs.iter().map(|&b| b as f32 / 255.0).collect();
    let (mut in_h, mut in_w, mut in_c) = (84, 84, 4);
    for (layer, (kernel, stride)) in layers.iter().zip([(8, 4), (4, 2), (3, 1)]) {
        let mut conv = Conv2d::new("c", (in_h, in_w, in_c), layer.channels, kernel, stride, &mut rng);
        conv.weight.value = weights(&format!("{}.weight", layer.name));
        conv.bias.value = weights(&format!("{}.bias", layer.name));
        let expected = textbook_conv(&conv, &input, batch);
        assert_eq!(layer.values.len(), expected.len());
        assert_eq!(layer.sample(1), &layer.values[layer.len()..]);
        let live = layer.values.iter().filter(|&&v| v > 0.0).count();
        assert!(live > 0 && live < layer.values.len(), "{}: {live} of {} live", layer.name, layer.values.len());
        for (i, (&got, &want)) in layer.values.iter().zip(&expected).enumerate() {
            let want = want.max(0.0);
            assert!((got as f64 - want).abs() < 1e-4 * (1.0 + want.abs()), "{} output {i}: {got} vs {want}", layer.name);
        }
        input = layer.values.to_vec();
        (in_h, in_w, in_c) = (layer.height, layer.width, layer.channels);
    }
}
