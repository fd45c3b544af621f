//! Pixels for the page's canvases: the console's screen, the four frames the network sees, and
//! the conv layers' feature maps as grids of tiles. Each is put into its canvas straight from wasm
//! memory, without a copy through JavaScript.

use qrl_core::model::ConvActivations;
use qrl_core::observation::{FRAME_LEN, FRAME_SIDE, OBS_LEN, STACK};
use qrl_core::preprocess::{rgb, SCREEN_HEIGHT, SCREEN_LEN, SCREEN_WIDTH};
use wasm_bindgen::prelude::*;
use wasm_bindgen::Clamped;
use web_sys::{CanvasRenderingContext2d, ImageData};

/// Draws an observation (`84 * 84 * 4` bytes, as [`Replay::observation`] gives it) into four
/// canvases of 84x84, oldest frame first, in grey.
#[wasm_bindgen(js_name = drawObservation)]
pub fn draw_observation(observation: &[u8], canvases: Vec<CanvasRenderingContext2d>) -> Result<(), JsError> {
    if observation.len() != OBS_LEN || canvases.len() != STACK {
        return Err(JsError::new(&format!(
            "an observation is {OBS_LEN} bytes drawn into {STACK} canvases, got {} bytes and {} canvases",
            observation.len(),
            canvases.len()
        )));
    }
    let mut rgba = vec![[0u8; 4]; FRAME_LEN];
    for (k, canvas) in canvases.iter().enumerate() {
        for (pixel, stacked) in rgba.iter_mut().zip(observation.as_chunks::<STACK>().0) {
            let grey = stacked[k];
            *pixel = [grey, grey, grey, 255];
        }
        put_pixels(canvas, rgba.as_flattened(), FRAME_SIDE, FRAME_SIDE)?;
    }
    Ok(())
}

/// Draws a screen of 210x160 palette indices (a live game's) into a canvas of 160x210.
#[wasm_bindgen(js_name = drawScreen)]
pub fn draw_screen(screen: &[u8], canvas: &CanvasRenderingContext2d) -> Result<(), JsError> {
    if screen.len() != SCREEN_LEN {
        return Err(JsError::new(&format!("a screen is {SCREEN_LEN} palette indices, got {}", screen.len())));
    }
    put_pixels(canvas, &screen_rgba(screen), SCREEN_WIDTH, SCREEN_HEIGHT)
}

/// A screen's palette indices as RGBA pixels.
pub(crate) fn screen_rgba(screen: &[u8]) -> Vec<u8> {
    let palette: [[u8; 4]; 256] = std::array::from_fn(|index| {
        let [r, g, b] = rgb(index as u8);
        [r, g, b, 255]
    });
    let mut rgba = vec![0u8; screen.len() * 4];
    for (pixel, &index) in rgba.as_chunks_mut::<4>().0.iter_mut().zip(screen) {
        *pixel = palette[index as usize];
    }
    rgba
}

/// Puts RGBA pixels into a canvas at its top left.
fn put_pixels(canvas: &CanvasRenderingContext2d, rgba: &[u8], width: usize, height: usize) -> Result<(), JsError> {
    let js_error = |e: JsValue| JsError::new(&format!("drawing into the canvas: {e:?}"));
    let image = ImageData::new_with_u8_clamped_array_and_sh(Clamped(rgba), width as u32, height as u32).map_err(js_error)?;
    canvas.put_image_data(&image, 0.0, 0.0).map_err(js_error)
}

/// The colour between the conv panel's tiles.
const CONV_GAP: [u8; 4] = [216, 221, 230, 255];

/// One conv layer's activations on a frame in brief: each map's largest value, the layer's
/// largest, and the share of values above zero.
pub(crate) struct ConvSummary {
    pub channel_max: Vec<f32>,
    pub max: f32,
    pub active: f64,
}

impl ConvSummary {
    pub fn of(layer: &ConvActivations) -> Self {
        let values = layer.sample(0);
        // Comparisons rather than `f32::max`, which wasm runs as a call to `fmaxf` (its NaN rule
        // is not wasm's): the values are after a ReLU, never NaN.
        let mut channel_max = vec![0.0f32; layer.channels];
        let mut above_zero = 0usize;
        for pixel in values.chunks_exact(layer.channels) {
            for (m, &v) in channel_max.iter_mut().zip(pixel) {
                above_zero += usize::from(v > 0.0);
                if v > *m {
                    *m = v;
                }
            }
        }
        let max = channel_max.iter().fold(0.0f32, |m, &v| if v > m { v } else { m });
        ConvSummary { channel_max, max, active: above_zero as f64 / values.len() as f64 }
    }
}

/// The conv panel's pixels, one grid per layer, kept from frame to frame: the gaps between tiles
/// never change, and a canvas is resized only when its layer's shape does.
#[derive(Default)]
pub(crate) struct ConvGrids {
    grids: Vec<Vec<[u8; 4]>>,
}

impl ConvGrids {
    /// Draws `layer`'s maps into `canvas` as a grid of `columns` tiles a row, one pixel apart, each
    /// value in grey: the square root of its share of the layer's largest value, which lifts the
    /// many weak values out of the black that a few strong ones would leave them in.
    pub fn draw(
        &mut self,
        index: usize,
        layer: &ConvActivations,
        max: f32,
        columns: usize,
        canvas: &CanvasRenderingContext2d,
    ) -> Result<(), JsError> {
        let (height, width, channels) = (layer.height, layer.width, layer.channels);
        let (grid_width, grid_height) = (columns * (width + 1) - 1, channels.div_ceil(columns) * (height + 1) - 1);
        if self.grids.len() <= index {
            self.grids.resize(index + 1, Vec::new());
        }
        let grid = &mut self.grids[index];
        if grid.len() != grid_width * grid_height {
            *grid = vec![CONV_GAP; grid_width * grid_height];
        }
        if let Some(element) = canvas.canvas() {
            if (element.width(), element.height()) != (grid_width as u32, grid_height as u32) {
                element.set_width(grid_width as u32);
                element.set_height(grid_height as u32);
            }
        }
        let scale = if max > 0.0 { 1.0 / max } else { 0.0 };
        // Where each map's tile starts in the grid.
        let tiles: Vec<usize> = (0..channels).map(|c| (c / columns) * (height + 1) * grid_width + (c % columns) * (width + 1)).collect();
        for (row, line) in layer.sample(0).chunks_exact(width * channels).enumerate() {
            for (x, values) in line.chunks_exact(channels).enumerate() {
                let at = row * grid_width + x;
                for (&tile, &v) in tiles.iter().zip(values) {
                    // Rounded to even as a Uint8ClampedArray rounds (`round` is a libm call in wasm).
                    let grey = (255.0 * (v * scale).sqrt()).round_ties_even() as u8;
                    grid[tile + at] = [grey, grey, grey, 255];
                }
            }
        }
        put_pixels(canvas, grid.as_flattened(), grid_width, grid_height)
    }
}
