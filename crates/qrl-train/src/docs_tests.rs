//! The repository's Markdown agrees with the tool and with itself: every `train` command in a
//! shell block parses with the real command line, and every relative link leads to a file that
//! exists and, with `#anchor`, to a heading in it (GitHub's anchors).

use super::Cli;
use clap::Parser;
use std::path::{Path, PathBuf};

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("the repository's root")
}

/// Every Markdown file of the repository, outside build output and installed packages.
fn markdown_files(dir: &Path, files: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("a readable folder").map(|e| e.expect("a folder entry")) {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            if !name.starts_with('.') && !matches!(name.as_str(), "target" | "node_modules" | "runs" | "pkg") {
                markdown_files(&path, files);
            }
        } else if name.ends_with(".md") {
            files.push(path);
        }
    }
}

/// A file's path from the repository's root, for messages.
fn shown(path: &Path) -> String {
    path.strip_prefix(repository()).unwrap_or(path).display().to_string()
}

fn all_markdown() -> Vec<(PathBuf, String)> {
    let mut files = Vec::new();
    markdown_files(&repository(), &mut files);
    files.sort();
    files.into_iter().map(|path| (path.clone(), std::fs::read_to_string(&path).expect("UTF-8 Markdown"))).collect()
}

/// The text outside fenced code blocks, and the fenced blocks' bodies with their info strings.
fn split_fences(text: &str) -> (String, Vec<(String, String)>) {
    let (mut prose, mut blocks) = (String::new(), Vec::new());
    let mut open: Option<(String, String)> = None;
    for line in text.lines() {
        match (&mut open, line.trim_start().strip_prefix("```")) {
            (None, Some(info)) => open = Some((info.trim().to_string(), String::new())),
            (Some(_), Some(_)) => blocks.push(open.take().expect("an open block")),
            (Some((_, body)), None) => {
                body.push_str(line);
                body.push('\n');
            }
            (None, None) => {
                prose.push_str(line);
                prose.push('\n');
            }
        }
    }
    (prose, blocks)
}

/// Shell words of one simple command: whitespace-separated, with '…' and "…" quoting.
fn shell_words(command: &str) -> Vec<String> {
    let (mut words, mut word, mut quote, mut in_word) = (Vec::new(), String::new(), None, false);
    for c in command.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => word.push(c),
            (None, '"' | '\'') => {
                quote = Some(c);
                in_word = true;
            }
            (None, c) if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                }
                in_word = false;
            }
            (None, c) => {
                word.push(c);
                in_word = true;
            }
        }
    }
    if in_word {
        words.push(word);
    }
    words
}

/// The `train` commands of a shell block: continuation lines joined, comments and redirections
/// dropped (a `<placeholder>` is a word), and each command of a `&&`, `||`, `|` or `;` chain on its own.
fn train_commands(block: &str) -> Vec<Vec<String>> {
    let joined = block.replace("\\\n", " ");
    let mut commands = Vec::new();
    for line in joined.lines() {
        let line = match line.find(" #") {
            Some(at) => &line[..at],
            None if line.trim_start().starts_with('#') => "",
            None => line,
        };
        for part in line.split("&&").flat_map(|p| p.split("||")).flat_map(|p| p.split(['|', ';'])) {
            let mut words = shell_words(part);
            let placeholder = |w: &String| w.len() > 2 && w.starts_with('<') && w.ends_with('>');
            if let Some(redirect) = words.iter().position(|w| (w.starts_with(['>', '<']) || w.starts_with("2>")) && !placeholder(w)) {
                words.truncate(redirect);
            }
            if words.first().is_some_and(|w| w == "train" || w.ends_with("/release/train")) {
                words[0] = "train".into();
                commands.push(words);
            }
        }
    }
    commands
}

#[test]
fn the_command_line_rejects_what_the_docs_check_for() {
    assert!(Cli::try_parse_from(["train", "eval", "--checkpoint", "c", "--episodes", "3"]).is_ok());
    assert!(Cli::try_parse_from(["train", "eval", "--checkpoint", "c", "--episods", "3"]).is_err(), "a misspelt flag");
    assert!(Cli::try_parse_from(["train", "evaluate", "--checkpoint", "c"]).is_err(), "an unknown subcommand");
    assert_eq!(
        train_commands("mkdir -p runs && target/release/train sweep s.toml \\\n  --out \"my runs\" --local 2 --partition <p> > log   # two at a time\n"),
        vec![vec!["train", "sweep", "s.toml", "--out", "my runs", "--local", "2", "--partition", "<p>"]]
    );
}

#[test]
fn every_train_command_in_the_docs_parses() {
    let mut checked = 0;
    let mut broken = Vec::new();
    for (path, text) in all_markdown() {
        for (info, body) in split_fences(&text).1 {
            if !matches!(info.as_str(), "" | "sh" | "bash" | "console" | "shell") {
                continue;
            }
            for words in train_commands(&body) {
                checked += 1;
                if let Err(e) = Cli::try_parse_from(&words) {
                    let reason = e.to_string().lines().next().unwrap_or_default().to_string();
                    broken.push(format!("{}: `{}`: {reason}", shown(&path), words.join(" ")));
                }
            }
        }
    }
    assert!(checked >= 20, "only {checked} train commands found in the docs: is the walk or the parsing wrong?");
    assert!(broken.is_empty(), "commands in the docs that `train` rejects:\n{}", broken.join("\n"));
}

/// GitHub's anchor of a heading: lower case, without punctuation, spaces as hyphens.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|&c| c.is_alphanumeric() || matches!(c, ' ' | '-' | '_'))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The anchors of a Markdown file's headings, a repeated one numbered as GitHub numbers it.
fn anchors(text: &str) -> Vec<String> {
    let mut seen = std::collections::HashMap::new();
    let mut found = Vec::new();
    for line in split_fences(text).0.lines() {
        let hashes = line.chars().take_while(|&c| c == '#').count();
        if (1..=6).contains(&hashes) && line[hashes..].starts_with(' ') {
            let base = anchor(line[hashes..].trim_end_matches('#'));
            let repeats = seen.entry(base.clone()).or_insert(0);
            found.push(if *repeats == 0 { base } else { format!("{base}-{repeats}") });
            *repeats += 1;
        }
    }
    found
}

/// The targets of a text's inline links and images, `[text](target)`.
fn link_targets(prose: &str) -> Vec<&str> {
    prose.match_indices("](").filter_map(|(at, _)| prose[at + 2..].split([')', ' ']).next()).collect()
}

#[test]
fn anchors_follow_githubs_rule() {
    assert_eq!(anchor("Pong, `q-baseline`, seed 7 — did not reach +18, by 0.8"), "pong-q-baseline-seed-7--did-not-reach-18-by-08");
    assert_eq!(anchors("# A\n```\n# not a heading\n```\n## A\n#tag\n"), ["a", "a-1"]);
    assert_eq!(link_targets("see [this](docs/a.md#b) and ![x](p.png)."), ["docs/a.md#b", "p.png"]);
}

#[test]
fn every_relative_link_in_the_docs_leads_somewhere() {
    let files = all_markdown();
    let mut checked = 0;
    let mut broken = Vec::new();
    for (path, text) in &files {
        let prose = split_fences(text).0;
        for target in link_targets(&prose) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            checked += 1;
            let (file, fragment) = target.split_once('#').unwrap_or((target, ""));
            let linked = if file.is_empty() { path.clone() } else { path.parent().expect("a folder").join(file) };
            if !linked.exists() {
                broken.push(format!("{}: {target}: no such file", shown(path)));
            } else if !fragment.is_empty() && linked.extension().is_some_and(|e| e == "md") {
                let text = std::fs::read_to_string(&linked).expect("UTF-8 Markdown");
                if !anchors(&text).iter().any(|a| a == fragment) {
                    broken.push(format!("{}: {target}: no heading with that anchor", shown(path)));
                }
            }
        }
    }
    assert!(checked >= 20, "only {checked} relative links found: is the walk or the parsing wrong?");
    assert!(broken.is_empty(), "links that lead nowhere:\n{}", broken.join("\n"));
}
