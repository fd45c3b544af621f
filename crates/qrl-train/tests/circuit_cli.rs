//! `train circuit` as a user runs it: JSON in, JSON out, exit code 2 with a named problem.

use serde_json::{json, Value};
use std::io::Write;
use std::process::{Command, Output, Stdio};

fn train(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("train runs");
    child.stdin.take().unwrap().write_all(stdin.as_bytes()).unwrap();
    child.wait_with_output().unwrap()
}

fn cirq_cases() -> Vec<Value> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/pqc/cases.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn max_abs_diff(a: &Value, b: &Value) -> f64 {
    match (a, b) {
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(a.len(), b.len());
            a.iter().zip(b).map(|(x, y)| max_abs_diff(x, y)).fold(0.0, f64::max)
        }
        _ => (a.as_f64().unwrap() - b.as_f64().unwrap()).abs(),
    }
}

#[test]
fn eval_prints_what_cirq_computed() {
    for case in cirq_cases() {
        let input = json!({"qubits": case["qubits"], "layers": case["layers"], "theta": case["theta"], "inputs": case["inputs"]});
        for extra in [&[][..], &["--parameter-shift"][..]] {
            let out = train(&[&["circuit", "eval"], extra].concat(), &input.to_string());
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let got: Value = serde_json::from_slice(&out.stdout).unwrap();
            for key in ["expectations", "jacobian_theta", "jacobian_inputs"] {
                assert!(max_abs_diff(&got[key], &case[key]) < 1e-9, "{key} {extra:?}");
            }
        }
    }
}

#[test]
fn eval_with_noise_prints_what_cirqs_density_matrix_computed_and_shots_repeat_by_seed() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/noise/cases.json");
    let cases: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    for case in &cases {
        let input = json!({"qubits": case["qubits"], "layers": case["layers"], "theta": case["theta"], "inputs": case["inputs"], "noise": case["noise"]});
        let out = train(&["circuit", "eval"], &input.to_string());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(max_abs_diff(&got["expectations"], &case["expectations"]) < 1e-12);
    }
    let mut input = json!({"qubits": cases[3]["qubits"], "layers": cases[3]["layers"], "theta": cases[3]["theta"], "inputs": cases[3]["inputs"], "noise": cases[3]["noise"], "shots": 100, "seed": 4});
    let shots = |input: &Value| serde_json::from_slice::<Value>(&train(&["circuit", "eval"], &input.to_string()).stdout).unwrap();
    let (first, again) = (shots(&input), shots(&input));
    assert_eq!(first, again, "the same seed, the same shots");
    assert!(first["expectations"].as_array().unwrap().iter().all(|z| (z.as_f64().unwrap() * 100.0).fract() == 0.0), "{first}");
    input["seed"] = json!(5);
    assert_ne!(shots(&input), first, "another seed, other shots");
}

#[test]
fn bad_input_exits_2_with_one_line_naming_the_problem() {
    let cases = [
        ("{\"qubits\":2,\"layers\":1,\"theta\":[0],\"inputs\":[0,0]}", "theta has length 1, expected 12"),
        ("{\"qubits\":1,\"layers\":1,\"theta\":[0,0,0,0,0,0],\"inputs\":[1e999]}", "number out of range"),
        ("{\"qubits\":1,\"layers\":1,\"theta\":[0,0,0,0,0,NaN],\"inputs\":[0]}", "invalid circuit JSON"),
        ("{\"qubits\":13,\"layers\":1,\"theta\":[],\"inputs\":[]}", "qubits must be between 1 and 12"),
        ("{\"qubits\":1,\"layers\":0,\"theta\":[],\"inputs\":[]}", "layers must be between 1 and 16"),
        ("{\"qubits\":1,\"layers\":1,\"theta\":[],\"input\":[]}", "unknown field `input`"),
        ("[1, 2", "invalid circuit JSON"),
        (
            "{\"qubits\":1,\"layers\":1,\"theta\":[0,0,0,0,0,0],\"inputs\":[0],\"noise\":{\"readout\":2}}",
            "noise.readout must be a probability between 0 and 1, got 2",
        ),
        ("{\"qubits\":1,\"layers\":1,\"theta\":[0,0,0,0,0,0],\"inputs\":[0],\"noise\":{\"damping\":0.1}}", "unknown field `damping`"),
        ("{\"qubits\":1,\"layers\":1,\"theta\":[0,0,0,0,0,0],\"inputs\":[0],\"shots\":0}", "shots must be at least 1"),
    ];
    for (input, message) in cases {
        for command in ["eval", "qasm"] {
            let out = train(&["circuit", command], input);
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{input}");
            assert!(stderr.contains(message) && stderr.lines().count() == 1, "{input}: {stderr}");
            assert!(out.stdout.is_empty());
        }
    }
}

#[test]
fn draw_and_qasm_describe_the_same_circuit() {
    let out = train(&["circuit", "draw", "--qubits", "3", "--layers", "2"], "");
    let diagram = String::from_utf8(out.stdout).unwrap();
    assert_eq!(diagram.lines().filter(|l| l.starts_with('q')).count(), 3);
    assert_eq!(diagram.matches("Rx(x").count(), 6);
    assert_eq!(diagram.matches('●').count(), 2 * 3 * 2);

    let input = json!({"qubits": 3, "layers": 2, "theta": vec![0.5; 27], "inputs": vec![-0.25; 6]});
    let out = train(&["circuit", "qasm"], &input.to_string());
    let qasm = String::from_utf8(out.stdout).unwrap();
    assert_eq!(qasm.matches("rx(-0.25)").count(), 6);
    assert_eq!(qasm.matches("cz ").count(), 6);
    assert_eq!(qasm.lines().filter(|l| l.starts_with("r")).count(), 27 + 6);
}

#[test]
fn every_command_explains_itself() {
    for args in [&["--help"][..], &["circuit", "--help"], &["circuit", "eval", "--help"], &["bench", "--help"]] {
        let out = train(args, "");
        assert!(out.status.success());
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage: train"), "{args:?}");
    }
}
