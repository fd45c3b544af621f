//! `qrl-train`: the native side of the project, behind the `train` command: the training run, its
//! config and files, evaluation, recordings, plots and benchmarks. A library too, so that the
//! fuzz targets and tests can reach the config and file formats.

// Unsafe code lives in one module, the signal handling.
#![deny(unsafe_code)]

pub mod bench;
pub mod circuit_cmd;
pub mod config;
pub mod csv_file;
pub mod eval;
pub mod flags;
#[allow(unsafe_code)]
pub mod interrupt;
pub mod logs;
pub mod persist;
pub mod plot;
pub mod plot_latent;
pub mod plot_noise;
pub mod record;
pub mod run;
pub mod state;
pub mod sweep;
pub mod table;
pub mod tensorboard;
pub mod threads;
