// Live play off the main thread: 6502.ts's console under the trainer's Atari environment (wasm), one
// agent step per message. The page runs the network on each observation and sends back the action.
// Messages in: start {game, rom}, step {action}, reset.
// Messages out: frame {screen, observation, step}, where `step` is {reward, done, score, lives, steps}
// (null after a start or reset), and error {message}.
import { AtariConsole } from "./pkg/atari-console.js";
import init, { LiveGame } from "./pkg/qrl_wasm.js";

let live = null;

function send(step) {
  const screen = live.screen();
  const observation = live.observation();
  postMessage({ type: "frame", screen, observation, step }, [screen.buffer, observation.buffer]);
}

const ready = init();

addEventListener("message", async ({ data }) => {
  try {
    await ready;
    if (data.type === "start") {
      live?.free();
      live = new LiveGame(data.game, new AtariConsole(data.rom));
      live.reset();
      send(null);
    } else if (data.type === "reset") {
      live.reset();
      send(null);
    } else if (data.type === "step") {
      send(live.step(data.action));
    }
  } catch (err) {
    postMessage({ type: "error", message: err.message ?? String(err) });
  }
});
