//! `qrl-core`: everything of the hybrid quantum-classical DQN that is pure maths, in one crate that
//! compiles natively and to `wasm32-unknown-unknown`, so that the browser runs exactly the code the
//! trainer runs.
//!
//! It reads and writes bytes, never files, and knows no emulator and no browser.
//!
//! - [`circuit`], [`diagram`]: the paper's parametrized quantum circuit, simulated exactly, with adjoint
//!   and parameter-shift gradients, and drawn as text, as the page's layout and as QASM;
//! - [`noise`]: the same circuit under hardware noise (a density-matrix simulation) and measured with
//!   a finite number of shots;
//! - [`layers`], [`model`]: the layers with their backward passes and the paper's three Q-networks;
//! - [`optim`], [`replay`], [`dqn`]: Adam with per-group learning rates, the replay memory and the DQN
//!   update;
//! - [`preprocess`]: Atari screens to 84x84 frames, bit-identical to the authors' OpenCV pipeline;
//! - [`atari`], [`console`]: the paper's Atari environment around any emulator that acts as ALE does,
//!   and what ALE does around a bare console (start sequence, paddles, each game's rules from RAM);
//! - [`checkpoint`], [`recording`]: weights and their description, and recorded games, as bytes;
//! - [`observation`], [`linalg`], [`parallel`], [`rng`], [`npy`], [`stats`]: frame stacks, matrix
//!   products, work spread over the cores (results independent of the thread count), the seeded
//!   generator, NumPy arrays, box-plot summaries.

// Unsafe code lives in one module, the vector kernels of the matrix products.
#![deny(unsafe_code)]

pub mod atari;
pub mod checkpoint;
pub mod circuit;
pub mod console;
pub mod diagram;
pub mod dqn;
pub mod layers;
#[allow(unsafe_code)]
pub mod linalg;
pub mod model;
pub mod noise;
pub mod npy;
pub mod observation;
pub mod optim;
pub mod parallel;
pub mod preprocess;
pub mod recording;
pub mod replay;
pub mod rng;
pub mod stats;
