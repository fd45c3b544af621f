//! Every key of the run config as a flag of `train`: `--batch-size 32` sets `batch_size`,
//! `--lr-post 0.01` sets `lr.post`. The flags, their help and the defaults their help names are
//! made from [`TrainConfig`], so a key added there is a flag here.

use crate::config::{key_doc, keys, TrainConfig, KEY_ALIASES};
use clap::{Arg, ArgAction, ArgMatches, Args, Command, FromArgMatches};
use qrl_atari::Game;
use toml::{Table, Value};

/// Keys that are not hyperparameters to override: `--game` and `--preset` choose the defaults.
const NOT_FLAGS: [&str; 2] = ["game", "preset"];

/// The key of the shorthand that sets every `lr.*` group at once.
const EVERY_LR: &str = "lr";

/// The key of the shorthand that sets every `noise.*` channel at once, as `train eval --noise`.
const EVERY_NOISE: &str = "noise";

/// The flags given on the command line, as a TOML layer over the config.
#[derive(Debug, Clone, Default)]
pub struct Overrides(pub Table);

/// `lr.post` -> `lr-post`, `batch_size` -> `batch-size`.
fn flag_name(key: &str) -> String {
    key.replace(['.', '_'], "-")
}

/// The config's keys (dotted) with each game's default, in the file's order.
fn flag_keys() -> Vec<(String, Vec<(Game, Value)>)> {
    let per_game: Vec<(Game, Vec<(String, Value)>)> = Game::ALL.iter().map(|&game| (game, keys(&TrainConfig::defaults(game)))).collect();
    let (_, first) = &per_game[0];
    first
        .iter()
        .enumerate()
        .filter(|(_, (key, _))| !NOT_FLAGS.contains(&key.as_str()))
        .map(|(i, (key, _))| (key.clone(), per_game.iter().map(|(game, keys)| (*game, keys[i].1.clone())).collect()))
        .collect()
}

/// `0.99`, or `1000000 for pong, 2500000 for breakout` where the games differ.
fn default_text(defaults: &[(Game, Value)]) -> String {
    let show = |value: &Value| match value {
        Value::String(s) => s.clone(),
        value => value.to_string(),
    };
    if defaults.iter().all(|(_, value)| *value == defaults[0].1) {
        show(&defaults[0].1)
    } else {
        defaults.iter().map(|(game, value)| format!("{} for {game}", show(value))).collect::<Vec<_>>().join(", ")
    }
}

fn value_arg(arg: Arg, example: &Value) -> Arg {
    match example {
        // A negative number reaches the config's range check, which names the key.
        Value::Integer(_) => arg.value_parser(clap::value_parser!(i64)).value_name("N").allow_negative_numbers(true),
        Value::Float(_) => arg.value_parser(clap::value_parser!(f64)).value_name("X").allow_negative_numbers(true),
        Value::Boolean(_) => arg.value_parser(clap::value_parser!(bool)).value_name("true|false"),
        _ => arg.value_name("NAME"),
    }
}

impl Args for Overrides {
    fn augment_args(command: Command) -> Command {
        let mut command =
            command.next_help_heading("Hyperparameters (defaults are q-baseline's; a preset changes some, --dry-run shows a run's)");
        for (key, defaults) in flag_keys() {
            if key.starts_with("lr.") && command.get_arguments().all(|arg| arg.get_id() != EVERY_LR) {
                command = command.arg(
                    Arg::new(EVERY_LR)
                        .long(EVERY_LR)
                        .value_parser(clap::value_parser!(f64))
                        .value_name("X")
                        .help("Adam's learning rate of every group; the --lr-GROUP flags below override it"),
                );
            }
            if key.starts_with("noise.") && command.get_arguments().all(|arg| arg.get_id() != EVERY_NOISE) {
                command = command.arg(
                    Arg::new(EVERY_NOISE)
                        .long(EVERY_NOISE)
                        .value_parser(crate::eval::parse_noise)
                        .value_name("P1,P2,GAMMA,R")
                        .help("Every noise channel at once, as train eval's --noise (Skolik et al.'s hardware: 0.001,0.01,0.0003,0.01); the --noise-CHANNEL flags below override it"),
                );
            }
            let doc = key_doc(&key).unwrap_or_else(|| panic!("the config key {key} has a doc comment"));
            let help = format!("{} [default: {}]", doc.split_whitespace().collect::<Vec<_>>().join(" "), default_text(&defaults));
            let mut arg = value_arg(Arg::new(key.clone()).long(flag_name(&key)).action(ArgAction::Set).help(help), &defaults[0].1);
            for (alias, _) in KEY_ALIASES.iter().filter(|(_, aliased)| *aliased == key) {
                arg = arg.visible_alias(*alias);
            }
            command = command.arg(arg);
        }
        command
    }

    fn augment_args_for_update(command: Command) -> Command {
        Self::augment_args(command)
    }
}

impl FromArgMatches for Overrides {
    fn from_arg_matches(matches: &ArgMatches) -> Result<Self, clap::Error> {
        let mut layer = Table::new();
        let mut set = |key: &str, value: Value| {
            let (table, leaf) = match key.split_once('.') {
                Some((outer, leaf)) => {
                    let inner = layer.entry(outer).or_insert_with(|| Value::Table(Table::new()));
                    (inner.as_table_mut().expect("a dotted key's head is a table"), leaf)
                }
                None => (&mut layer, key),
            };
            table.insert(leaf.into(), value);
        };
        if let Some(&rate) = matches.get_one::<f64>(EVERY_LR) {
            for group in qrl_core::optim::GROUPS {
                set(&format!("lr.{group}"), Value::Float(rate));
            }
        }
        if let Some(noise) = matches.get_one::<qrl_core::noise::Noise>(EVERY_NOISE) {
            for (channel, p) in [
                ("depolarizing", noise.depolarizing),
                ("depolarizing_2q", noise.depolarizing_2q),
                ("amplitude_damping", noise.amplitude_damping),
                ("readout", noise.readout),
            ] {
                set(&format!("noise.{channel}"), Value::Float(p));
            }
        }
        for (key, defaults) in flag_keys() {
            let value = match &defaults[0].1 {
                Value::Integer(_) => matches.get_one::<i64>(&key).map(|&v| Value::Integer(v)),
                Value::Float(_) => matches.get_one::<f64>(&key).map(|&v| Value::Float(v)),
                Value::Boolean(_) => matches.get_one::<bool>(&key).map(|&v| Value::Boolean(v)),
                _ => matches.get_one::<String>(&key).map(|v| Value::String(v.clone())),
            };
            if let Some(value) = value {
                set(&key, value);
            }
        }
        Ok(Self(layer))
    }

    fn update_from_arg_matches(&mut self, matches: &ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(matches)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::resolve;

    fn parse(args: &[&str]) -> Table {
        let command = Overrides::augment_args(Command::new("train").no_binary_name(true));
        Overrides::from_arg_matches(&command.try_get_matches_from(args).unwrap()).unwrap().0
    }

    #[test]
    fn every_key_but_game_and_preset_is_a_flag_with_its_doc_and_default() {
        let command = Overrides::augment_args(Command::new("train"));
        let config_keys = keys(&TrainConfig::defaults(Game::Pong));
        for (key, _) in config_keys.iter().filter(|(key, _)| !NOT_FLAGS.contains(&key.as_str())) {
            let arg = command.get_arguments().find(|arg| arg.get_id() == key.as_str()).unwrap_or_else(|| panic!("no flag for {key}"));
            let help = arg.get_help().unwrap().to_string();
            assert!(help.contains("[default: ") && help.len() > 30, "--{}: {help}", flag_name(key));
        }
        let help = |id: &str| command.get_arguments().find(|a| a.get_id() == id).unwrap().get_help().unwrap().to_string();
        assert!(help("total_steps").ends_with("[default: 1000000 for pong, 2500000 for breakout]"), "{}", help("total_steps"));
        assert!(help("gamma").ends_with("[default: 0.99]"));
        assert!(help("lr.post").starts_with("Learning rate of the final layer"));
    }

    #[test]
    fn flags_become_the_keys_they_name_and_override_the_preset() {
        let layer = parse(&[
            "--batch-size",
            "32",
            "--lr",
            "0.001",
            "--lr-post",
            "0.5",
            "--adam-beta1",
            "0.8",
            "--steps",
            "500",
            "--save-replay",
            "false",
        ]);
        let config = resolve(Some(Game::Breakout), Some("q-1f"), None, &layer).unwrap();
        assert_eq!((config.dqn.batch_size, config.total_steps, config.save_replay), (32, 500, false));
        assert_eq!((config.dqn.lr.post, config.dqn.lr.conv1, config.dqn.adam.beta1), (0.5, 0.001, 0.8));
        assert_eq!(config.dqn.reward_scale, 100.0, "the preset's value stays where no flag is given");
        let noisy =
            resolve(Some(Game::Pong), Some("q-baseline"), None, &parse(&["--noise", "0.001,0.01,0.0003,0.01", "--noise-readout", "0.02"]))
                .unwrap();
        let noise = noisy.noise;
        assert_eq!((noise.depolarizing, noise.depolarizing_2q, noise.amplitude_damping, noise.readout), (0.001, 0.01, 0.0003, 0.02));
        assert!(parse(&[]).is_empty());
    }

    #[test]
    fn a_flag_of_the_wrong_type_is_refused_by_name() {
        let command = Overrides::augment_args(Command::new("train").no_binary_name(true));
        let err = command.try_get_matches_from(["--batch-size", "many"]).unwrap_err().to_string();
        assert!(err.contains("--batch-size"), "{err}");
        let err = resolve(Some(Game::Pong), Some("q-baseline"), None, &parse(&["--model", "quantum"])).unwrap_err().to_string();
        assert!(err.contains("quantum") && err.contains("hybrid"), "{err}");
    }
}
