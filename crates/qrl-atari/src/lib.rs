//! The paper's Atari environment: the Arcade Learning Environment (ALE 0.6 through `ale-sys`, with the
//! ROMs the `ale` crate bundles) driven exactly as the authors' `*NoFrameskip-v4` + `AtariPreprocessing`
//! stack drives it. Native only; the frame preprocessing itself lives in `qrl-core` so that the browser
//! runs the same code.
//!
//! This crate is filled in by the trainer issue; it exists now so that the dependency direction
//! `qrl-train -> qrl-atari -> qrl-core` is fixed from the start.
