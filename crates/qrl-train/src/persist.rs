//! Files that survive a crash: every write goes to a temporary file in the same folder, is synced,
//! and is renamed over its target, so a reader sees the old file or the new one, never half of one.
//!
//! A checkpoint is a folder `checkpoints/step-NNNNNNNN/` holding `model.safetensors` (what
//! `train eval` and the page load), `state.safetensors` (optimiser, target network, RNGs,
//! counters, the emulator) and, optionally, `replay.bin.gz`. It is written under a temporary name
//! and renamed when complete; `checkpoints/latest` then points at it.

use anyhow::{bail, Context, Result};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

pub const MODEL_FILE: &str = "model.safetensors";
pub const STATE_FILE: &str = "state.safetensors";
pub const REPLAY_FILE: &str = "replay.bin.gz";
pub const LOCK_FILE: &str = "lock";
/// The link in `checkpoints/` to the newest complete checkpoint.
pub const LATEST_LINK: &str = "latest";

/// Takes `dir/lock` for as long as the returned file lives, so that a second trainer started on a
/// run folder that is training is refused, instead of writing its rows and checkpoints between the
/// first one's. The system lets go of the lock when the process ends, however it ends.
pub fn lock_run_folder(dir: &Path) -> Result<File> {
    let path = dir.join(LOCK_FILE);
    let file =
        File::options().create(true).truncate(false).write(true).open(&path).with_context(|| format!("opening {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(fs::TryLockError::WouldBlock) => {
            anyhow::bail!("{} is in use: another trainer holds {}; stop it first, or choose another --out", dir.display(), path.display())
        }
        Err(fs::TryLockError::Error(e)) => Err(e).with_context(|| format!("locking {}", path.display())),
    }
}

fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir).and_then(|d| d.sync_all()).with_context(|| format!("syncing {}", dir.display()))
}

fn parent(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// The name `write_atomic` writes `path` under before it renames it.
fn temporary(path: &Path) -> PathBuf {
    path.with_extension(format!("tmp-{}", std::process::id()))
}

/// Fails at once when `write_atomic` could not write `path`, so that a command which plays games
/// before it writes finds out before the games, not after: the file it would write first is made
/// and removed again.
pub fn check_writable(path: &Path) -> Result<()> {
    if path.is_dir() {
        bail!("{} is a folder: give the file to write", path.display());
    }
    let tmp = temporary(path);
    File::create(&tmp).with_context(|| format!("cannot write {}", path.display()))?;
    fs::remove_file(&tmp).with_context(|| format!("removing {}", tmp.display()))
}

/// Replaces `path` with `bytes` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temporary(path);
    let result = (|| -> Result<()> {
        let mut file = File::create(&tmp).with_context(|| format!("writing {}", path.display()))?;
        file.write_all(bytes).with_context(|| format!("writing {}", path.display()))?;
        file.sync_all().with_context(|| format!("syncing {}", tmp.display()))?;
        fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
        sync_dir(parent(path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

pub fn checkpoints_dir(run: &Path) -> PathBuf {
    run.join("checkpoints")
}

/// Streams the replay memory into a checkpoint's replay file.
pub type WriteReplay<'a> = &'a dyn Fn(&mut File) -> Result<()>;

/// Writes a complete checkpoint folder for `step`; `write_replay` streams the replay memory into
/// the given file when asked for. Older checkpoints keep their model and state but lose their
/// replay file, the one large thing in them.
pub fn save_checkpoint(run: &Path, step: u64, model: &[u8], state: &[u8], write_replay: Option<WriteReplay>) -> Result<PathBuf> {
    let root = checkpoints_dir(run);
    fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("step-{step:08}");
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    let done = root.join(&name);
    let result = (|| -> Result<()> {
        if tmp.exists() {
            fs::remove_dir_all(&tmp)?;
        }
        fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        for (file, bytes) in [(MODEL_FILE, model), (STATE_FILE, state)] {
            let path = tmp.join(file);
            let mut f = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            f.write_all(bytes).with_context(|| format!("writing {}", path.display()))?;
            f.sync_all()?;
        }
        if let Some(write) = write_replay {
            let path = tmp.join(REPLAY_FILE);
            let mut f = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            write(&mut f).with_context(|| format!("writing {}", path.display()))?;
            f.sync_all()?;
        }
        sync_dir(&tmp)?;
        if done.exists() {
            fs::remove_dir_all(&done)?;
        }
        fs::rename(&tmp, &done).with_context(|| format!("renaming {} to {}", tmp.display(), done.display()))?;
        sync_dir(&root)?;
        point_latest(&root, &name)
    })();
    if result.is_err() {
        let _ = fs::remove_dir_all(&tmp);
    }
    result?;
    for entry in fs::read_dir(&root)?.flatten() {
        let path = entry.path();
        if path != done && entry.file_name().to_string_lossy().starts_with("step-") {
            let _ = fs::remove_file(path.join(REPLAY_FILE));
        }
    }
    Ok(done)
}

/// Makes `root/latest` a symlink to `name`, replacing any old one atomically.
fn point_latest(root: &Path, name: &str) -> Result<()> {
    let tmp = root.join(format!(".latest.tmp-{}", std::process::id()));
    let _ = fs::remove_file(&tmp);
    std::os::unix::fs::symlink(name, &tmp).with_context(|| format!("linking {}", tmp.display()))?;
    fs::rename(&tmp, root.join(LATEST_LINK)).context("replacing checkpoints/latest")?;
    sync_dir(root)
}

/// The checkpoint folder `name` (`step-NNNNNNNN`) of the run in `run`.
pub fn named_checkpoint(run: &Path, name: &str) -> Result<PathBuf> {
    let dir = checkpoints_dir(run).join(name);
    if !name.starts_with("step-") || name.contains('/') || !dir.join(MODEL_FILE).exists() {
        let names: Vec<String> = step_checkpoints(run).iter().map(|(_, name)| name.clone()).collect();
        bail!("{} has no checkpoint {name:?}: it has {}", run.display(), if names.is_empty() { "none".into() } else { names.join(", ") });
    }
    Ok(dir)
}

/// The run's `step-NNNNNNNN` checkpoints that hold weights, by step.
fn step_checkpoints(run: &Path) -> Vec<(u64, String)> {
    let mut found: Vec<(u64, String)> = fs::read_dir(checkpoints_dir(run))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| {
            let name = entry.file_name().to_string_lossy().into_owned();
            let step = name.strip_prefix("step-")?.parse().ok()?;
            entry.path().join(MODEL_FILE).exists().then_some((step, name))
        })
        .collect();
    found.sort();
    found
}

/// The step of the run's newest checkpoint, or None before its first.
pub fn newest_checkpoint_step(run: &Path) -> Option<u64> {
    newest_checkpoint(run).map(|(step, _)| step)
}

/// The newest step checkpoint of `run`: its step and its folder.
pub fn newest_checkpoint(run: &Path) -> Option<(u64, PathBuf)> {
    step_checkpoints(run).pop().map(|(step, name)| (step, checkpoints_dir(run).join(name)))
}

/// The command that resumes `run` from its checkpoint `name`.
fn resume_command(run: &Path, name: &str) -> String {
    format!("train --resume {} --checkpoint {name}", run.display())
}

/// The error of a resume from `checkpoint` that failed with `error`, with the way on from the
/// checkpoint before it, if there is one.
pub fn resume_error(run: &Path, checkpoint: &Path, error: anyhow::Error) -> anyhow::Error {
    let name = checkpoint.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let step = name.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok()).unwrap_or(u64::MAX);
    let hint = match step_checkpoints(run).into_iter().rev().find(|&(s, _)| s < step) {
        Some((_, previous)) => {
            format!("the checkpoint before it can be resumed instead: {}", resume_command(run, &previous))
        }
        None => "the run has no earlier checkpoint to go on from".to_string(),
    };
    anyhow::anyhow!("cannot resume from {}: {error:#}; {hint}", checkpoint.display())
}

/// The folder `checkpoints/latest` points at, or None when the run has written no checkpoint.
/// Without `latest` (a kill between a checkpoint's rename and its link, or a copy that left out
/// symlinks) it is the newest checkpoint: each is complete before it gets its name. A `latest`
/// that points at no checkpoint is an error naming the way on: resuming must never start the run
/// over and drop its logs.
pub fn latest_checkpoint(run: &Path) -> Result<Option<PathBuf>> {
    let latest = checkpoints_dir(run).join(LATEST_LINK);
    let newest = step_checkpoints(run).pop();
    if fs::symlink_metadata(&latest).is_err() {
        return Ok(newest.map(|(_, name)| {
            eprintln!("note: {} has no {}; resuming from its newest checkpoint, {name}", run.display(), latest.display());
            checkpoints_dir(run).join(name)
        }));
    }
    match fs::canonicalize(&latest) {
        Ok(dir) if dir.join(MODEL_FILE).exists() => Ok(Some(dir)),
        _ => {
            let target = fs::read_link(&latest).map(|t| t.display().to_string()).unwrap_or_default();
            let way_on = match newest {
                Some((_, name)) => format!("resume a checkpoint by name: {}", resume_command(run, &name)),
                None => "the run has no checkpoint to go on from".to_string(),
            };
            bail!("{} points at {target}, which is no checkpoint (it has no {MODEL_FILE}); {way_on}", latest.display())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoints_replace_latest_and_keep_one_replay() {
        let run = tempfile::tempdir().unwrap();
        let replay = |f: &mut File| -> Result<()> { Ok(f.write_all(b"replay")?) };
        let first = save_checkpoint(run.path(), 10, b"m1", b"s1", Some(&replay)).unwrap();
        assert_eq!(latest_checkpoint(run.path()).unwrap().unwrap(), first.canonicalize().unwrap());
        let second = save_checkpoint(run.path(), 20, b"m2", b"s2", Some(&replay)).unwrap();
        assert_eq!(latest_checkpoint(run.path()).unwrap().unwrap(), second.canonicalize().unwrap());
        assert_eq!(fs::read(second.join(MODEL_FILE)).unwrap(), b"m2");
        assert!(first.join(MODEL_FILE).exists() && !first.join(REPLAY_FILE).exists());
        assert!(second.join(REPLAY_FILE).exists());
        let leftovers: Vec<_> = fs::read_dir(checkpoints_dir(run.path()))
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(leftovers.is_empty());
    }

    #[test]
    fn an_unwritable_folder_is_an_error_and_leaves_no_half_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no/such/folder/file");
        let err = write_atomic(&missing, b"x").unwrap_err();
        assert!(format!("{err:#}").starts_with(&format!("writing {}: No such file", missing.display())), "{err:#}");
    }
}
