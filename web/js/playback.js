// Playing the recording: the play button, stepping, the scrubber, the speed and the keyboard.
import { $ } from "./dom.js";

const STEPS_PER_SECOND = 15; // 1× speed: the agent acts every 4 frames of a 60 Hz console

// `steps()`: the recording's length; `step()`: the shown step; `go(step)`: shows a step;
// `onSpeed()`: the speed changed.
export function createPlayback({ steps, step, go, onSpeed }) {
  const play = { playing: false, speed: 1, lastTick: 0, carry: 0 };

  function tick(now) {
    if (!play.playing) return;
    play.carry += ((now - play.lastTick) / 1000) * STEPS_PER_SECOND * play.speed;
    play.lastTick = now;
    if (play.carry >= 1) {
      const advance = Math.floor(play.carry);
      play.carry -= advance;
      const next = step() + advance;
      if (next >= steps()) {
        setPlaying(false);
        go(steps() - 1);
        return;
      }
      go(next);
    }
    requestAnimationFrame(tick);
  }

  function setPlaying(on) {
    play.playing = on;
    $("play").textContent = on ? "Pause" : "Play";
    if (on) {
      if (step() >= steps() - 1) go(0);
      play.lastTick = performance.now();
      play.carry = 0;
      requestAnimationFrame(tick);
    }
  }

  const back = () => go(Math.max(0, step() - 1));
  const forward = () => go(Math.min(steps() - 1, step() + 1));
  $("play").addEventListener("click", () => setPlaying(!play.playing));
  $("back").addEventListener("click", back);
  $("forward").addEventListener("click", forward);
  $("scrub").addEventListener("input", (e) => go(Number(e.target.value)));
  $("speed").addEventListener("change", (e) => {
    play.speed = Number(e.target.value);
    onSpeed();
  });
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
    if (e.key === "ArrowLeft") back();
    if (e.key === "ArrowRight") forward();
    if (e.key === " ") {
      e.preventDefault();
      setPlaying(!play.playing);
    }
  });

  return {
    get speed() {
      return play.speed;
    },
    set speed(value) {
      play.speed = value;
      $("speed").value = String(value);
    },
  };
}
