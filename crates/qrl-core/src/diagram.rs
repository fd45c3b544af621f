//! The circuit shown: a text diagram laid out like the paper's figure, the gate layout the page
//! draws, and an OpenQASM 2.0 program, all from [`Circuit::gates`], the list the simulator runs.

use crate::circuit::{Angle, Axis, Circuit, CircuitError, Gate};
use serde::Serialize;

/// The circuit as text, laid out like the paper's figure: one row per qubit, gates in columns
/// in the order they act. Angles are named (θ3, x5), not valued.
pub fn draw(circuit: &Circuit) -> String {
    let layout = layout(circuit);
    let n = circuit.qubits();
    let columns = layout.iter().map(|p| p.column + 1).max().unwrap_or(0);
    // cells[row][column]: qubit rows are even, the wire gaps between them odd.
    let mut cells = vec![vec![String::new(); columns]; 2 * n - 1];
    for placed in &layout {
        let (low, high) = placed.gate.span();
        match placed.gate {
            Gate::Rotation { axis, angle, qubit } => {
                cells[2 * qubit][placed.column] = format!("R{}({})", axis_name(axis), angle_name(angle));
            }
            Gate::Cz { .. } => {
                // The row number decides the glyph: an index range says so more plainly than
                // clippy's enumerate-take-skip.
                #[allow(clippy::needless_range_loop)]
                for row in 2 * low..=2 * high {
                    cells[row][placed.column] = if row == 2 * low || row == 2 * high {
                        "●"
                    } else if row % 2 == 0 {
                        "┼"
                    } else {
                        "│"
                    }
                    .into();
                }
            }
        }
    }
    let widths: Vec<usize> = (0..columns).map(|c| cells.iter().map(|row| row[c].chars().count()).max().unwrap_or(0)).collect();
    let label_width = format!("q{}", n - 1).len();
    let mut text = String::new();
    for (r, row) in cells.iter().enumerate() {
        let wire = r % 2 == 0;
        let (fill, label) = if wire { ('─', format!("q{}", r / 2)) } else { (' ', String::new()) };
        text.push_str(&format!("{label:<label_width$} {}", if wire { "|0>─" } else { "    " }));
        for (cell, &w) in row.iter().zip(&widths) {
            let pad = w - cell.chars().count();
            let left = pad / 2;
            text.extend(std::iter::repeat_n(fill, left));
            text.push_str(cell);
            text.extend(std::iter::repeat_n(fill, pad - left));
            text.push(fill);
        }
        if wire {
            text.push_str("─ ⟨Z⟩");
        } else {
            text.truncate(text.trim_end().len());
        }
        text.push('\n');
    }
    text
}

/// A gate with the diagram column it is drawn in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Placed {
    pub column: usize,
    #[serde(flatten)]
    pub gate: Gate,
}

/// Places every gate in the earliest column after the last gate on any qubit of its span, so
/// gates that act at once share a column and the picture keeps the order of the simulation.
pub fn layout(circuit: &Circuit) -> Vec<Placed> {
    let mut next_free = vec![0usize; circuit.qubits()];
    circuit
        .gates()
        .iter()
        .map(|&gate| {
            let (low, high) = gate.span();
            let column = next_free[low..=high].iter().copied().max().unwrap_or(0);
            next_free[low..=high].fill(column + 1);
            Placed { column, gate }
        })
        .collect()
}

/// A real number as QASM 2.0's grammar wants it: shortest round-trip digits, always with a point.
fn qasm_real(value: f64) -> String {
    let text = format!("{value:?}");
    match text.find('e') {
        Some(e) if !text[..e].contains('.') => format!("{}.0{}", &text[..e], &text[e..]),
        _ => text,
    }
}

fn axis_name(axis: Axis) -> &'static str {
    match axis {
        Axis::X => "x",
        Axis::Y => "y",
        Axis::Z => "z",
    }
}

fn angle_name(angle: Angle) -> String {
    match angle {
        Angle::Theta(j) => format!("θ{j}"),
        Angle::Input(k) => format!("x{k}"),
    }
}

/// An OpenQASM 2.0 program of the circuit with every angle bound, measuring every qubit.
pub fn to_qasm(circuit: &Circuit, theta: &[f64], inputs: &[f64]) -> Result<String, CircuitError> {
    circuit.check(theta, inputs, 1)?;
    let n = circuit.qubits();
    let mut text = format!(
        "OPENQASM 2.0;\ninclude \"qelib1.inc\";\n// PQC of {n} qubits and {} layers\nqreg q[{n}];\ncreg c[{n}];\n",
        circuit.layers()
    );
    for gate in circuit.gates() {
        match *gate {
            Gate::Rotation { axis, qubit, angle } => {
                let value = match angle {
                    Angle::Theta(j) => theta[j],
                    Angle::Input(k) => inputs[k],
                };
                text.push_str(&format!("r{}({}) q[{qubit}];\n", axis_name(axis), qasm_real(value)));
            }
            Gate::Cz { control, target } => text.push_str(&format!("cz q[{control}],q[{target}];\n")),
        }
    }
    for q in 0..n {
        text.push_str(&format!("measure q[{q}] -> c[{q}];\n"));
    }
    Ok(text)
}
