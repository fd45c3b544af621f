// Live play off the main thread: 6502.ts's console under the trainer's Atari environment (wasm), one
// agent step per message. The page runs the network on each observation and sends back the action.
// Messages in: start {game, rom}, step {action}, reset.
// Messages out: frame {screen, observation, step, ms}, where `step` is {reward, done, score, lives, steps}
// (null after a start or reset) and `ms` the time the step took here, and error {message}.
import { AtariConsole } from "./pkg/atari-console.js";
import init, { LiveGame } from "./pkg/qrl_wasm.js";

let live = null;

function send(step, t0) {
  const screen = live.screen();
  const observation = live.observation();
  postMessage({ type: "frame", screen, observation, step, ms: performance.now() - t0 }, [screen.buffer, observation.buffer]);
}

const ready = init();

addEventListener("message", async ({ data }) => {
  try {
    await ready;
    const t0 = performance.now();
    if (data.type === "start") {
      live?.free();
      live = new LiveGame(data.game, new AtariConsole(data.rom));
      live.reset();
      send(null, t0);
    } else if (data.type === "reset") {
      live.reset();
      send(null, t0);
    } else if (data.type === "step") {
      send(live.step(data.action), t0);
    }
  } catch (err) {
    postMessage({ type: "error", message: err.message ?? String(err) });
  }
});
