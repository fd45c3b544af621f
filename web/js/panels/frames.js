// The console's screen and the four 84x84 frames the network sees, drawn by the wasm module
// straight into the canvases.
import { drawObservation as drawFrames } from "../../pkg/qrl_wasm.js";
import { $ } from "../dom.js";

const screen = $("screen").getContext("2d");
const frames = [...document.querySelectorAll("canvas.obs")].map((c) => c.getContext("2d"));

export const drawScreen = (replay, frame) => replay.drawScreen(frame, screen);
export const drawObservation = (observation) => drawFrames(observation, frames);
