// The console's screen and the four 84x84 frames the network sees, drawn by the wasm module
// straight into the canvases.
import { drawObservation as drawFrames, drawScreen as drawPalette } from "../../pkg/qrl_wasm.js";
import { $ } from "../dom.js";

const screen = $("screen").getContext("2d");
const frames = [...document.querySelectorAll("canvas.obs")].map((c) => c.getContext("2d"));

export const drawScreen = (replay, frame) => replay.drawScreen(frame, screen);
// A live game's screen: 210x160 palette indices.
export const drawLiveScreen = (indices) => drawPalette(indices, screen);
export const drawObservation = (observation) => drawFrames(observation, frames);
