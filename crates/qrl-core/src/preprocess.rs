//! Atari frame preprocessing, exactly as the authors' Gymnasium `AtariPreprocessing` does it:
//! the emulator's palette indices to ALE's grey levels, the pixel-wise maximum of the last two
//! frames of a step, and OpenCV's `INTER_AREA` resize of the whole 210x160 screen to 84x84.
//!
//! The resize reproduces OpenCV bit for bit: the same area tables, float32 weights and sums, and
//! the same accumulation order (see `tests/data/preprocess/inter_area_reference.py`).

use crate::observation::{FRAME_LEN, FRAME_SIDE};

pub const SCREEN_HEIGHT: usize = 210;
pub const SCREEN_WIDTH: usize = 160;
pub const SCREEN_LEN: usize = SCREEN_HEIGHT * SCREEN_WIDTH;

/// ALE 0.6's NTSC palette (src/common/Palettes.hpp): for each even palette index 2k, its colour as
/// 0xRRGGBB and the grey level `getScreenGrayscale` gives it (the table's odd entry).
#[rustfmt::skip]
pub const NTSC: [(u32, u8); 128] = [
    (0x000000,   0), (0x4a4a4a,  74), (0x6f6f6f, 111), (0x8e8e8e, 142),
    (0xaaaaaa, 170), (0xc0c0c0, 192), (0xd6d6d6, 214), (0xececec, 236),
    (0x484800,  64), (0x69690f,  95), (0x86861d, 122), (0xa2a22a, 148),
    (0xbbbb35, 172), (0xd2d240, 193), (0xe8e84a, 214), (0xfcfc54, 233),
    (0x7c2c00,  63), (0x904811,  87), (0xa26221, 110), (0xb47a30, 131),
    (0xc3903d, 150), (0xd2a44a, 167), (0xdfb755, 184), (0xecc860, 199),
    (0x901c00,  59), (0xa33915,  85), (0xb55328, 107), (0xc66c3a, 129),
    (0xd5824a, 148), (0xe39759, 167), (0xf0aa67, 183), (0xfcbc74, 199),
    (0x940000,  44), (0xa71a1a,  68), (0xb83232,  90), (0xc84848, 110),
    (0xd65c5c, 128), (0xe46f6f, 146), (0xf08080, 161), (0xfc9090, 176),
    (0x840064,  51), (0x97197a,  74), (0xa8308f,  95), (0xb846a2, 115),
    (0xc659b3, 132), (0xd46cc3, 149), (0xe07cd2, 164), (0xec8ce0, 178),
    (0x500084,  39), (0x68199a,  63), (0x7d30ad,  85), (0x9246c0, 107),
    (0xa459d0, 125), (0xb56ce0, 143), (0xc57cee, 159), (0xd48cfc, 174),
    (0x140090,  22), (0x331aa3,  49), (0x4e32b5,  73), (0x6848c6,  96),
    (0x7f5cd5, 116), (0x956fe3, 136), (0xa980f0, 153), (0xbc90fc, 169),
    (0x000094,  17), (0x181aa7,  41), (0x2d32b8,  64), (0x4248c8,  85),
    (0x545cd6, 104), (0x656fe4, 121), (0x7580f0, 137), (0x8490fc, 153),
    (0x001c88,  32), (0x183b9d,  60), (0x2d57b0,  85), (0x4272c2, 109),
    (0x548ad2, 130), (0x65a0e1, 150), (0x75b5ef, 168), (0x84c8fc, 186),
    (0x003064,  40), (0x185080,  69), (0x2d6d98,  95), (0x4288b0, 120),
    (0x54a0c5, 141), (0x65b7d9, 162), (0x75cceb, 182), (0x84e0fc, 200),
    (0x004030,  43), (0x18624e,  74), (0x2d8169, 101), (0x429e82, 127),
    (0x54b899, 151), (0x65d1ae, 173), (0x75e7c2, 193), (0x84fcd4, 212),
    (0x004400,  40), (0x1a661a,  71), (0x328432,  98), (0x48a048, 124),
    (0x5cba5c, 147), (0x6fd26f, 169), (0x80e880, 189), (0x90fc90, 207),
    (0x143c00,  41), (0x355f18,  74), (0x527e2d, 104), (0x6e9c42, 132),
    (0x87b754, 157), (0x9ed065, 181), (0xb4e775, 203), (0xc8fc84, 223),
    (0x303800,  47), (0x505916,  79), (0x6d762b, 107), (0x88923e, 133),
    (0xa0ab4f, 157), (0xb7c25f, 179), (0xccd86e, 200), (0xe0ec7c, 220),
    (0x482c00,  47), (0x694d14,  79), (0x866a26, 107), (0xa28638, 133),
    (0xbb9f47, 157), (0xd2b656, 179), (0xe8cc63, 200), (0xfce070, 220),
];

/// The grey level of a palette index (NTSC screens only use even indices; an odd one reads as its
/// even neighbour).
pub fn gray(index: u8) -> u8 {
    NTSC[(index >> 1) as usize].1
}

/// [`gray`] of every byte, for the per-pixel loop.
const GRAY: [u8; 256] = {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        table[i] = NTSC[i >> 1].1;
        i += 1;
    }
    table
};

/// The colour of a palette index as `[r, g, b]`.
pub fn rgb(index: u8) -> [u8; 3] {
    let c = NTSC[(index >> 1) as usize].0;
    [(c >> 16) as u8, (c >> 8) as u8, c as u8]
}

/// One entry of an area table: output index `dst` takes `weight` of source index `src`.
#[derive(Debug, Clone, Copy)]
struct AreaWeight {
    dst: usize,
    src: usize,
    weight: f32,
}

/// OpenCV's `computeResizeAreaTab` for one axis (the non-integer-scale path).
fn area_table(src_size: usize, dst_size: usize) -> Vec<AreaWeight> {
    let scale = 1.0 / (dst_size as f64 / src_size as f64);
    let mut table = Vec::new();
    for dst in 0..dst_size {
        let fs1 = dst as f64 * scale;
        let fs2 = fs1 + scale;
        let cell = scale.min(src_size as f64 - fs1);
        let s2 = (fs2.floor() as usize).min(src_size - 1);
        let s1 = (fs1.ceil() as usize).min(s2);
        if s1 as f64 - fs1 > 1e-3 {
            table.push(AreaWeight { dst, src: s1 - 1, weight: ((s1 as f64 - fs1) / cell) as f32 });
        }
        for src in s1..s2 {
            table.push(AreaWeight { dst, src, weight: (1.0 / cell) as f32 });
        }
        if fs2 - s2 as f64 > 1e-3 {
            table.push(AreaWeight { dst, src: s2, weight: ((fs2 - s2 as f64).min(1.0).min(cell) / cell) as f32 });
        }
    }
    table
}

/// Area resize of a grey 210x160 screen to 84x84, bit-identical to `cv2.resize(.., INTER_AREA)`.
#[derive(Debug, Clone)]
pub struct AreaResize {
    /// The x table's entries of each output column, as (first, end) into `x_table`: OpenCV adds a
    /// column's entries in table order from zero, which a sum per column does too.
    x_spans: Vec<(usize, usize)>,
    x_table: Vec<AreaWeight>,
    y_table: Vec<AreaWeight>,
    row: Vec<f32>,
    sum: Vec<f32>,
}

impl Default for AreaResize {
    fn default() -> Self {
        let x_table = area_table(SCREEN_WIDTH, FRAME_SIDE);
        let x_spans = (0..FRAME_SIDE)
            .map(|dx| {
                let first = x_table.partition_point(|e| e.dst < dx);
                (first, x_table.partition_point(|e| e.dst <= dx))
            })
            .collect();
        Self { x_spans, x_table, y_table: area_table(SCREEN_HEIGHT, FRAME_SIDE), row: vec![0.0; FRAME_SIDE], sum: vec![0.0; FRAME_SIDE] }
    }
}

impl AreaResize {
    pub fn resize(&mut self, src: &[u8], out: &mut [u8]) {
        assert_eq!(src.len(), SCREEN_LEN, "resize takes a 210x160 screen");
        assert_eq!(out.len(), FRAME_LEN, "resize writes an 84x84 frame");
        let emit = |sum: &[f32], out: &mut [u8], dy: usize| {
            for (o, &v) in out[dy * FRAME_SIDE..(dy + 1) * FRAME_SIDE].iter_mut().zip(sum) {
                *o = v.round_ties_even().clamp(0.0, 255.0) as u8;
            }
        };
        let mut current = self.y_table[0].dst;
        // A source row on the border of two output rows is in the y table twice, one after the other.
        let mut row_of = usize::MAX;
        self.sum.fill(0.0);
        for &AreaWeight { dst: dy, src: sy, weight: beta } in &self.y_table {
            if sy != row_of {
                let line = &src[sy * SCREEN_WIDTH..(sy + 1) * SCREEN_WIDTH];
                for (r, &(first, end)) in self.row.iter_mut().zip(&self.x_spans) {
                    *r = self.x_table[first..end].iter().fold(0.0, |acc, e| acc + line[e.src] as f32 * e.weight);
                }
                row_of = sy;
            }
            if dy != current {
                emit(&self.sum, out, current);
                for (s, &r) in self.sum.iter_mut().zip(&self.row) {
                    *s = beta * r;
                }
                current = dy;
            } else {
                for (s, &r) in self.sum.iter_mut().zip(&self.row) {
                    *s += beta * r;
                }
            }
        }
        emit(&self.sum, out, current);
    }
}

/// Turns the emulator's screens into the agent's 84x84 frames.
#[derive(Debug, Clone, Default)]
pub struct FramePreprocessor {
    resize: AreaResize,
    pooled: Vec<u8>,
}

impl FramePreprocessor {
    /// The frame of one agent step from the palette-index screens of its last two emulator
    /// frames: grey levels, their pixel-wise maximum, then the area resize. At reset, pass the
    /// reset screen as both (max-pooling with itself changes nothing).
    pub fn frame(&mut self, previous: &[u8], last: &[u8], out: &mut [u8]) {
        assert_eq!(previous.len(), SCREEN_LEN);
        assert_eq!(last.len(), SCREEN_LEN);
        self.pooled.clear();
        self.pooled.extend(previous.iter().zip(last).map(|(&a, &b)| GRAY[a as usize].max(GRAY[b as usize])));
        self.resize.resize(&self.pooled, out);
    }

    /// The same from grey screens (what `getScreenGrayscale` returns).
    pub fn frame_from_gray(&mut self, previous: &[u8], last: &[u8], out: &mut [u8]) {
        self.pooled.clear();
        self.pooled.extend(previous.iter().zip(last).map(|(&a, &b)| a.max(b)));
        self.resize.resize(&self.pooled, out);
    }
}
