//! `qrl_core::console::Rules`, the port of ALE's Pong and Breakout `RomSettings` that the page's
//! emulator runs under, against ALE itself: over whole games of varied play, the score read from
//! RAM changes by ALE's reward at every step, and the lives and the game's end are ALE's.

use qrl_atari::{AtariEnv, Game};
use qrl_core::checkpoint;
use qrl_core::console::Rules;
use qrl_core::model::{explore, greedy, QNetwork};
use qrl_core::observation::{FrameStack, FRAME_LEN, OBS_LEN};
use qrl_core::rng::Rng;

/// The shipped models play, with many random actions mixed in (so both games see points won
/// and lost and Breakout's lives run out).
struct Player {
    net: QNetwork,
    stack: FrameStack,
    rng: Rng,
    observation: Vec<u8>,
}

impl Player {
    fn new(game: Game) -> Self {
        let path = format!("{}/../../web/assets/{game}.safetensors", env!("CARGO_MANIFEST_DIR"));
        let (net, _) = checkpoint::load(&std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))).unwrap();
        Self { net, stack: FrameStack::new(&[0; FRAME_LEN]), rng: Rng::stream(11, "rules test"), observation: vec![0; OBS_LEN] }
    }

    fn act(&mut self) -> usize {
        explore(&mut self.rng, 0.2).unwrap_or_else(|| {
            self.stack.observation(&mut self.observation);
            greedy(self.net.forward(&self.observation, 1).unwrap())
        })
    }
}

const EPISODES: usize = 2;

#[test]
fn rules_read_from_ram_agree_with_ale_over_whole_games() {
    for game in Game::ALL {
        let mut env = AtariEnv::new(game, 3).unwrap();
        let mut rules = Rules::new(game);
        let mut player = Player::new(game);
        let (mut rewarded, mut lives_lost, mut best) = (0, 0, i32::MIN);
        for episode in 0..EPISODES {
            player.stack.reset(env.reset());
            rules.reset();
            rules.step(&env.ram());
            assert_eq!(rules.lives(), env.lives(), "{game} lives after reset {episode}");
            for t in 0.. {
                let step = env.step(player.act()).unwrap();
                player.stack.push(env.frame());
                let before = rules.lives();
                let reward = rules.step(&env.ram());
                assert_eq!(reward as f32, step.reward, "{game} episode {episode} step {t}: reward");
                assert_eq!(rules.terminal(), step.done, "{game} episode {episode} step {t}: game over");
                assert_eq!(rules.lives(), env.lives(), "{game} episode {episode} step {t}: lives");
                rewarded += (reward != 0) as usize;
                lives_lost += (rules.lives() < before) as usize;
                best = best.max(rules.score());
                if step.done {
                    break;
                }
            }
        }
        assert!(rewarded >= 10, "{game}: only {rewarded} rewarded steps, too few to test the score");
        if game == Game::Breakout {
            assert!(best >= 10, "Breakout's best score {best} leaves the tens digit untested");
            assert_eq!(lives_lost, 5 * EPISODES, "games of five lives");
        }
    }
}
