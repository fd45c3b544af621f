//! Resuming a damaged run folder: every tensor and metadata field of a real `state.safetensors`
//! and every kind of impossible replay entry is an error that names it, and through `train
//! --resume` an exit 2 with that message and the way back to the checkpoint before, with nothing
//! in the run folder written and `latest` unchanged.

mod common;

use common::{train, SMALL_RUN};
use qrl_core::model::QNetwork;
use qrl_train::config::TrainConfig;
use qrl_train::state::{RunState, StateLayout};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Two runs of 1,200 steps, Breakout and Pong, with checkpoints at 600 and 1,200 (the latter with
/// its replay memory), made once per test binary.
fn runs() -> &'static (PathBuf, PathBuf) {
    static RUNS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    RUNS.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("resume-damaged-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let [breakout, pong] = ["breakout", "pong"].map(|game| root.join(game));
        for (game, dir) in [("breakout", &breakout), ("pong", &pong)] {
            let out = train(&[SMALL_RUN, &["--game", game, "--steps", "1200", "--out", dir.to_str().unwrap()]].concat());
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        }
        (breakout, pong)
    })
}

fn latest(run: &Path) -> PathBuf {
    run.join("checkpoints/step-00001200")
}

fn layout(run: &Path) -> StateLayout {
    let config = TrainConfig::read_run(run).unwrap();
    let net = QNetwork::new(config.model_config(), 0).unwrap();
    StateLayout { game: config.game, params: net.params().iter().map(|p| (p.name.clone(), p.shape.clone())).collect(), step: 1200 }
}

type Tensors = Vec<(String, Dtype, Vec<usize>, Vec<u8>)>;

/// A state file rebuilt with its tensors and metadata JSON passed through `edit`.
fn rewrite(bytes: &[u8], edit: impl FnOnce(&mut Tensors, &mut serde_json::Value)) -> Vec<u8> {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&header.metadata().as_ref().unwrap()["qrl.trainer"]).unwrap();
    let mut tensors: Tensors = st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut tensors, &mut meta);
    let views = tensors.iter().map(|(n, d, s, data)| (n.clone(), TensorView::new(*d, s.clone(), data).unwrap()));
    safetensors::serialize(views, Some(HashMap::from([("qrl.trainer".to_string(), meta.to_string())]))).unwrap()
}

fn tensor<'a>(tensors: &'a mut Tensors, name: &str) -> &'a mut (String, Dtype, Vec<usize>, Vec<u8>) {
    tensors.iter_mut().find(|t| t.0 == name).unwrap_or_else(|| panic!("no tensor {name}"))
}

fn state_bytes(run: &Path) -> Vec<u8> {
    std::fs::read(latest(run).join("state.safetensors")).unwrap()
}

fn decode_error(bytes: &[u8], run: &Path) -> String {
    RunState::decode(bytes, &layout(run)).map(|_| ()).unwrap_err().to_string()
}

#[test]
fn a_real_state_decodes_and_encodes_to_the_same_bytes() {
    let (breakout, _) = runs();
    let bytes = state_bytes(breakout);
    let state = RunState::decode(&bytes, &layout(breakout)).unwrap();
    assert_eq!(state.counters.step, 1200);
    assert!(state.encode(&layout(breakout)) == bytes, "encode(decode(bytes)) differs from the bytes");
}

#[test]
fn every_tensor_cut_short_lengthened_retyped_or_missing_is_named() {
    let (breakout, _) = runs();
    let bytes = state_bytes(breakout);
    let names: Vec<String> = SafeTensors::deserialize(&bytes).unwrap().names().into_iter().map(String::from).collect();
    assert!(names.len() > 20, "{names:?}");
    for name in &names {
        let resized = |delta: isize| {
            rewrite(&bytes, |tensors, _| {
                let (_, dtype, shape, data) = tensor(tensors, name);
                let size = dtype.bitsize() / 8;
                let len = (data.len() as isize + delta * size as isize) as usize;
                data.resize(len, 1);
                *shape = vec![len / size];
            })
        };
        for (delta, how) in [(-1, "cut short"), (1, "lengthened")] {
            let message = decode_error(&resized(delta), breakout);
            let named = message.starts_with(&format!("tensor {name} "));
            let expected = if name.starts_with("env.") || name == "stack" {
                // The emulator bytes fail their checksum; the screens, frame and stack their size.
                message.contains("CRC32") || message.contains("bytes, expected")
            } else {
                message.contains("has shape") && message.contains("the model's parameter has")
            };
            assert!(named && expected, "{name} {how}: {message}");
        }
        let retyped = rewrite(&bytes, |tensors, _| {
            let t = tensor(tensors, name);
            t.1 = if t.1 == Dtype::U8 { Dtype::I8 } else { Dtype::I32 };
        });
        let message = decode_error(&retyped, breakout);
        assert!(message.starts_with(&format!("tensor {name} is I")) && message.contains(", expected "), "{name} retyped: {message}");
        let missing = rewrite(&bytes, |tensors, _| tensors.retain(|t| &t.0 != name));
        assert_eq!(decode_error(&missing, breakout), format!("tensor {name} is missing"));
    }
    let extra = rewrite(&bytes, |tensors, _| tensors.push(("adam.m.extra".into(), Dtype::F32, vec![1], vec![0; 4])));
    assert!(decode_error(&extra, breakout).starts_with("tensor adam.m.extra does not belong"));
    let nan = rewrite(&bytes, |tensors, _| tensor(tensors, "target.pqc.theta").3[4..8].copy_from_slice(&f32::NAN.to_le_bytes()));
    assert_eq!(decode_error(&nan, breakout), "tensor target.pqc.theta[1] is NaN, not a finite number");
    let negative = rewrite(&bytes, |tensors, _| tensor(tensors, "adam.v.post.bias").3[..4].copy_from_slice(&(-1f32).to_le_bytes()));
    assert_eq!(decode_error(&negative, breakout), "tensor adam.v.post.bias[0] is -1, not a finite number of at least 0");
    let other_step = rewrite(&bytes, |tensors, _| {
        let stack = &mut tensor(tensors, "stack").3;
        let newest = stack.len() - 1;
        stack[newest] ^= 1;
    });
    assert_eq!(decode_error(&other_step, breakout), "tensor stack does not end with env.frame: they come from different steps");
}

/// ALE 0.6, given this state, writes 100,000 bytes into the RIOT's 128 of RAM (AddressSanitizer
/// reports the heap overflow in `M6532::load`): the layout check stops it, checksum or not.
#[test]
fn an_emulator_state_ale_would_overflow_on_is_refused_even_with_its_checksum_right() {
    let (breakout, _) = runs();
    let crafted = rewrite(&state_bytes(breakout), |tensors, meta| {
        let emulator = &mut tensor(tensors, "env.emulator").3;
        let ram = emulator.windows(5).position(|w| w == b"M6532").unwrap() + 5;
        emulator[ram..ram + 4].copy_from_slice(&100_000i32.to_le_bytes());
        meta["emulator_crc32"] = crc32fast::hash(emulator).into();
    });
    let message = decode_error(&crafted, breakout);
    assert!(
        message.starts_with("tensor env.emulator is not a saved breakout emulator: M6532's RAM size at byte")
            && message.ends_with("is 100000, the Atari 2600 has 128 bytes"),
        "{message}"
    );
}

#[test]
fn a_state_cut_at_every_byte_of_its_header_and_then_some_is_unreadable() {
    let (breakout, _) = runs();
    let bytes = state_bytes(breakout);
    let header = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    for cut in (0..header + 64).chain((header + 64..bytes.len()).step_by(4099)) {
        let message = decode_error(&bytes[..cut], breakout);
        assert!(message.starts_with("not a readable state file"), "cut at {cut}: {message}");
    }
}

#[test]
fn every_metadata_field_out_of_range_is_named() {
    let (breakout, _) = runs();
    let bytes = state_bytes(breakout);
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        ("step", Box::new(|m| m["counters"]["step"] = 600.into()), "counters.step is 600, but the checkpoint's weights are at step 1200"),
        ("updates", Box::new(|m| m["counters"]["updates"] = 1201.into()), "counters.updates is 1201, more than the steps taken (1200)"),
        ("episodes", Box::new(|m| m["counters"]["episodes"] = 5000.into()), "counters.episodes is 5000, more than the steps taken (1200)"),
        (
            "episode length",
            Box::new(|m| m["counters"]["episode_length"] = 1201.into()),
            "counters.episode_length is 1201, more than the steps taken (1200)",
        ),
        (
            "recent returns",
            Box::new(|m| m["counters"]["recent_returns"] = vec![1.0; 101].into()),
            "counters.recent_returns' length is 101, more than the episodes it can hold",
        ),
        ("elapsed", Box::new(|m| m["counters"]["elapsed"] = (-1.0).into()), "counters.elapsed is -1, a negative time"),
        (
            "dead since",
            Box::new(|m| m["counters"]["dead_since"] = 1201.into()),
            "counters.dead_since is 1201, more than the steps taken (1200)",
        ),
        ("adam step", Box::new(|m| m["adam_step"] = 10_000.into()), "adam_step is 10000, more than the run's updates"),
        ("interval", Box::new(|m| m["interval"]["updates"] = 10_000.into()), "interval.updates is 10000, more than the run's updates"),
        (
            "dead updates",
            Box::new(|m| m["interval"]["dead_updates"] = 10_000.into()),
            "interval.dead_updates is 10000, more than the interval's updates",
        ),
        ("active", Box::new(|m| m["interval"]["active_features"] = (-0.5).into()), "interval.active_features is -0.5, not a sum of"),
        ("fresh", Box::new(|m| m["env_fresh"] = true.into()), "env_fresh is true, but a run resets its game before its first step"),
        ("lives", Box::new(|m| m["env_lives"] = 9.into()), "env_lives is 9, but the saved emulator has"),
        (
            "rng",
            Box::new(|m| m["explore"]["state"] = serde_json::json!([0, 0, 0, 0])),
            "its metadata is invalid: a random generator whose state is all zeros",
        ),
        ("unknown", Box::new(|m| m["surprise"] = 1.into()), "its metadata is invalid: unknown field `surprise`"),
        ("not a number", Box::new(|m| m["counters"]["updates"] = "many".into()), "its metadata is invalid: invalid type"),
    ];
    for (what, edit, expected) in cases {
        let message = decode_error(&rewrite(&bytes, |_, meta| edit(meta)), breakout);
        assert!(message.starts_with(expected), "{what}: {message}");
    }
}

/// Every file of a folder with its bytes, and every symlink with its target.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(path) = pending.pop() {
        let meta = std::fs::symlink_metadata(&path).unwrap();
        if meta.is_symlink() {
            files.insert(path.clone(), std::fs::read_link(&path).unwrap().into_os_string().into_encoded_bytes());
        } else if meta.is_dir() {
            pending.extend(std::fs::read_dir(&path).unwrap().map(|e| e.unwrap().path()));
            files.insert(path, b"<folder>".to_vec());
        } else {
            files.insert(path.clone(), std::fs::read(&path).unwrap());
        }
    }
    files
}

/// A copy of `run` named `name`, with `damage` done to its latest checkpoint folder.
fn damaged_copy(run: &Path, name: &str, damage: impl FnOnce(&Path)) -> PathBuf {
    let copy = run.with_file_name(format!("{}-{name}", run.file_name().unwrap().to_string_lossy()));
    let _ = std::fs::remove_dir_all(&copy);
    assert!(Command::new("cp").arg("-a").arg(run).arg(&copy).status().unwrap().success());
    damage(&latest(&copy));
    copy
}

/// Resumes `run`, which must fail with exit 2 and a message holding each of `expected`, and leave
/// the folder as it was.
fn refused(run: &Path, expected: &[&str]) {
    let before = snapshot(run);
    let out = train(&["--resume", run.to_str().unwrap(), "--quiet", "--steps", "1300"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    for part in expected {
        assert!(stderr.contains(part), "{part:?} is not in: {stderr}");
    }
    assert!(snapshot(run) == before, "resuming {} changed its folder", run.display());
}

fn edit_state(checkpoint: &Path, edit: impl FnOnce(&mut Tensors, &mut serde_json::Value)) {
    let path = checkpoint.join("state.safetensors");
    std::fs::write(&path, rewrite(&std::fs::read(&path).unwrap(), edit)).unwrap();
}

/// Rewrites the replay memory of a checkpoint, its bytes passed through `edit` with the offsets
/// of its actions, rewards and flags.
fn edit_replay(checkpoint: &Path, edit: impl FnOnce(&mut Vec<u8>, [usize; 3])) {
    let path = checkpoint.join("replay.bin.gz");
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(&path).unwrap()).read_to_end(&mut bytes).unwrap();
    let capacity = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
    let actions = 8 + 32 + capacity * 84 * 84;
    edit(&mut bytes, [actions, actions + capacity, actions + 5 * capacity]);
    let mut gz = flate2::write::GzEncoder::new(std::fs::File::create(&path).unwrap(), flate2::Compression::fast());
    gz.write_all(&bytes).unwrap();
    gz.finish().unwrap();
}

#[test]
fn train_resume_refuses_each_damaged_state_with_exit_2_and_writes_nothing() {
    let (breakout, pong) = runs();
    let back = "--checkpoint step-00000600";
    let short_screen = damaged_copy(breakout, "short-screen", |c| {
        edit_state(c, |tensors, _| {
            let screen = tensor(tensors, "env.previous_screen");
            screen.3.truncate(10);
            screen.2 = vec![10];
        })
    });
    refused(&short_screen, &["tensor env.previous_screen has 10 bytes, expected 33600", back]);
    let retyped = damaged_copy(breakout, "retyped", |c| edit_state(c, |tensors, _| tensor(tensors, "stack").1 = Dtype::I8));
    refused(&retyped, &["tensor stack is I8, expected U8", back]);
    let missing = damaged_copy(breakout, "missing", |c| edit_state(c, |tensors, _| tensors.retain(|t| t.0 != "target.post.bias")));
    refused(&missing, &["state.safetensors: tensor target.post.bias is missing", back]);
    let counters = damaged_copy(breakout, "counters", |c| edit_state(c, |_, meta| meta["counters"]["updates"] = 5000.into()));
    refused(&counters, &["counters.updates is 5000, more than the steps taken (1200)", back]);
    let other_game = damaged_copy(breakout, "other-game", |c| {
        std::fs::copy(latest(pong).join("state.safetensors"), c.join("state.safetensors")).map(drop).unwrap()
    });
    refused(&other_game, &["tensor env.emulator is not a saved breakout emulator: it is a state of pong, not of breakout", back]);

    // Slot 0 of a memory that is not full is the first reset's frame, slot 1 the first step's.
    let move_away = "move ";
    let action = damaged_copy(breakout, "action-7", |c| edit_replay(c, |b, [actions, _, _]| b[actions + 1] = 7));
    refused(&action, &["replay.bin.gz: frame 1 of the saved replay memory has action 7, but the game has 3 actions", move_away, back]);
    let reward = damaged_copy(breakout, "nan-reward", |c| {
        edit_replay(c, |b, [_, rewards, _]| b[rewards + 4..rewards + 8].copy_from_slice(&f32::NAN.to_le_bytes()))
    });
    refused(&reward, &["frame 1 of the saved replay memory has reward NaN", move_away]);
    let done = damaged_copy(breakout, "done-2", |c| edit_replay(c, |b, [_, _, flags]| b[flags + 1] = 2));
    refused(&done, &["frame 1 of the saved replay memory begins an episode, yet", move_away]);

    // A `latest` that points at no checkpoint; no `latest` at all (the newest checkpoint is taken).
    let dangling = damaged_copy(breakout, "dangling", |c| std::fs::remove_file(c.join("model.safetensors")).unwrap());
    refused(&dangling, &["checkpoints/latest points at step-00001200, which is no checkpoint", "--checkpoint step-00000600"]);
    let unlinked = damaged_copy(breakout, "unlinked", |c| std::fs::remove_file(c.with_file_name("latest")).unwrap());
    let out = train(&["--resume", unlinked.to_str().unwrap(), "--quiet", "--steps", "1300"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && stderr.contains("resuming from its newest checkpoint, step-00001200"), "{stderr}");
    assert!(stderr.contains("resuming") && stderr.contains("at step 1200 of 1300"), "{stderr}");

    // The way out the message names works: the checkpoint before goes on (without a memory).
    let out = train(&["--resume", short_screen.to_str().unwrap(), "--checkpoint", "step-00000600", "--quiet", "--steps", "1300"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let link = std::fs::read_link(short_screen.join("checkpoints/latest")).unwrap();
    assert_eq!(link, Path::new("step-00001300"));
    let out = train(&["--resume", short_screen.to_str().unwrap(), "--checkpoint", "step-00000007"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("has no checkpoint \"step-00000007\": it has step-00000600, step-00001200, step-00001300"), "{stderr}");
}

/// The seed of the `state` fuzz target is a state the decoder accepts (`QRL_WRITE_FUZZ_SEEDS=1`
/// writes it anew: a Pong game 10 steps in, for the stand-in model of `fuzz_layout`).
#[test]
fn the_state_fuzz_seed_is_a_state_the_decoder_accepts() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/state/pong-10-steps.safetensors");
    let layout = qrl_train::state::fuzz_layout();
    if std::env::var_os("QRL_WRITE_FUZZ_SEEDS").is_some() {
        let mut env = qrl_atari::AtariEnv::new(qrl_atari::Game::Pong, 0).unwrap();
        env.reset();
        for k in 0..10 {
            env.step(k % 3).unwrap();
        }
        let counters = qrl_train::state::Counters { step: 10, episode_length: 10, ..Default::default() };
        let zeros = || layout.params.iter().map(|(_, shape)| vec![0.5; shape.iter().product()]).collect::<Vec<_>>();
        let state = RunState {
            counters,
            interval: Default::default(),
            explore: qrl_core::rng::Rng::seed(1),
            sample: qrl_core::rng::Rng::seed(2),
            adam_step: 0,
            adam_m: zeros(),
            adam_v: zeros(),
            target: zeros(),
            stack: qrl_core::observation::FrameStack::new(env.frame()),
            env: env.save_state(),
            replay_saved: true,
            shots: None,
        };
        std::fs::write(&path, state.encode(&layout)).unwrap();
    }
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let state = RunState::decode(&bytes, &layout).unwrap();
    assert_eq!(state.encode(&layout), bytes);
}
