//! Animated GIFs small enough for a README.
//!
//! plotters' own GIF backend quantises every frame to its own palette and stores every frame
//! whole, so a 50-step rollout came to 3–5 MB. Here the frames are drawn one at a time and
//! streamed to the encoder (memory stays that of two frames however many there are), with
//! - one global palette of 255 colours (NeuQuant over a few frames spread through the
//!   animation) and index 255 kept for "unchanged";
//! - frame differencing: each frame after the first stores only the rectangle that changed
//!   since the one before, with the unchanged pixels inside it transparent, so the LZW coder
//!   sees long runs of one index;
//! - no repeated frames: a frame identical to the one before lengthens that one's delay, and
//!   the held end is one frame with a long delay.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use color_quant::NeuQuant;
use gif::{DisposalMethod, Encoder, Frame, Repeat};

use crate::error::{Error, Result};

/// The palette index that means "keep the pixel of the frame before".
const UNCHANGED: u8 = 255;
/// Frames the palette is learnt from, spread evenly through the animation.
const PALETTE_FRAMES: usize = 6;
/// NeuQuant's sampling factor (1 looks at every pixel, 30 at one in 30).
const PALETTE_SAMPLING: i32 = 10;

/// Bytes per pixel a GIF needs at once: the frame drawn (RGB), its palette indices and those of
/// the frame shown before, and the RGBA of the palette's sample frames.
pub const GIF_BYTES_PER_PIXEL: u64 = 3 + 1 + 1 + 4 * PALETTE_FRAMES as u64;

/// One drawn frame: RGB pixels `[height · width · 3]`, row-major, shown for `delay_cs`
/// hundredths of a second.
pub struct RgbFrame {
    pub pixels: Vec<u8>,
    pub delay_cs: u16,
}

/// Writes the `n` frames that `draw(k)` gives for k = 0..n (each `width`×`height`) to `path` as
/// a looping GIF; `path`'s parent exists. A frame is drawn, encoded and dropped before the next
/// is drawn; the palette's [`PALETTE_FRAMES`] frames are drawn once more for it first.
pub fn write_gif(
    path: &Path,
    (width, height): (u32, u32),
    n: usize,
    mut draw: impl FnMut(usize) -> Result<RgbFrame>,
) -> Result<()> {
    let fail = |e: &dyn std::fmt::Display| {
        Error::Invalid(format!("{}: encoding the GIF failed: {e}", path.display()))
    };
    let (w, h) = (
        u16::try_from(width).map_err(|e| fail(&e))?,
        u16::try_from(height).map_err(|e| fail(&e))?,
    );
    if n == 0 {
        return Err(fail(&"no frames"));
    }
    let quant = palette(n, &mut draw)?;
    let mut palette = quant.color_map_rgb();
    palette.resize(256 * 3, 255);
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut encoder = Encoder::new(BufWriter::new(file), w, h, &palette).map_err(|e| fail(&e))?;
    encoder.set_repeat(Repeat::Infinite).map_err(|e| fail(&e))?;

    let mut cache: HashMap<[u8; 3], u8> = HashMap::new();
    let mut index = |rgb: &[u8]| -> u8 {
        let key = [rgb[0], rgb[1], rgb[2]];
        *cache
            .entry(key)
            .or_insert_with(|| quant.index_of(&[key[0], key[1], key[2], 255]) as u8)
    };
    let mut shown: Vec<u8> = Vec::new();
    let mut pending: Option<Frame<'static>> = None;
    for k in 0..n {
        let rgb = draw(k)?;
        let indices: Vec<u8> = rgb.pixels.chunks_exact(3).map(&mut index).collect();
        let frame = if shown.is_empty() {
            Some(whole(w, h, indices.clone()))
        } else {
            changed(w, &shown, &indices)
        };
        match frame {
            Some(mut frame) => {
                frame.delay = rgb.delay_cs;
                if let Some(done) = pending.replace(frame) {
                    encoder.write_frame(&done).map_err(|e| fail(&e))?;
                }
                shown = indices;
            }
            None => {
                if let Some(p) = pending.as_mut() {
                    p.delay = p.delay.saturating_add(rgb.delay_cs);
                }
            }
        }
    }
    if let Some(done) = pending {
        encoder.write_frame(&done).map_err(|e| fail(&e))?;
    }
    encoder
        .into_inner()
        .map_err(|e| Error::io(path, e))?
        .into_inner()
        .map_err(|e| Error::io(path, e.into_error()))?
        .sync_all()
        .map_err(|e| Error::io(path, e))
}

/// The palette of the animation of `n` frames: NeuQuant over up to [`PALETTE_FRAMES`] of
/// them, first and last included, 255 colours.
fn palette(n: usize, draw: &mut impl FnMut(usize) -> Result<RgbFrame>) -> Result<NeuQuant> {
    let picks = PALETTE_FRAMES.min(n);
    let mut rgba = Vec::new();
    for k in 0..picks {
        let f = if picks == 1 {
            0
        } else {
            k * (n - 1) / (picks - 1)
        };
        for p in draw(f)?.pixels.chunks_exact(3) {
            rgba.extend_from_slice(&[p[0], p[1], p[2], 255]);
        }
    }
    Ok(NeuQuant::new(PALETTE_SAMPLING, 255, &rgba))
}

/// The first frame, whole.
fn whole(w: u16, h: u16, indices: Vec<u8>) -> Frame<'static> {
    Frame {
        width: w,
        height: h,
        buffer: indices.into(),
        dispose: DisposalMethod::Keep,
        ..Frame::default()
    }
}

/// The rectangle of `next` that differs from `shown` (both `[h · w]` indices), with the
/// pixels that did not change set to [`UNCHANGED`]; `None` when nothing changed.
fn changed(w: u16, shown: &[u8], next: &[u8]) -> Option<Frame<'static>> {
    let w = w as usize;
    let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
    for (k, (a, b)) in shown.iter().zip(next).enumerate() {
        if a != b {
            let (x, y) = (k % w, k / w);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 == usize::MAX {
        return None;
    }
    let mut buffer = Vec::with_capacity((x1 - x0 + 1) * (y1 - y0 + 1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let k = y * w + x;
            buffer.push(if shown[k] == next[k] {
                UNCHANGED
            } else {
                next[k]
            });
        }
    }
    Some(Frame {
        left: x0 as u16,
        top: y0 as u16,
        width: (x1 - x0 + 1) as u16,
        height: (y1 - y0 + 1) as u16,
        buffer: buffer.into(),
        transparent: Some(UNCHANGED),
        dispose: DisposalMethod::Keep,
        ..Frame::default()
    })
}
