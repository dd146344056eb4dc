//! The one font of every figure, embedded in the binary.
//!
//! plotters is built without its `ttf` feature (font-kit, fontconfig), so it never looks for
//! system fonts; its `ab_glyph` rasteriser draws the glyphs of DejaVu Sans (Bitstream Vera
//! licence, `assets/fonts/LICENSE-DejaVu.txt`), registered here as the family `sans-serif`.
//! DejaVu Sans covers the Greek and the symbols the titles use (ℓ, ξ, ‖, subscripts).

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, ScaleFont};
use plotters::style::FontStyle;

use crate::error::{Error, Result};

/// DejaVu Sans 2.37.
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The family name every figure uses.
pub const FAMILY: &str = "sans-serif";

/// Registers the embedded font with plotters, once per process.
pub fn register() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        // One face serves every style: the registry falls back to Normal for the others.
        plotters::style::register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(Error::Invalid(
            "the embedded font assets/fonts/DejaVuSans.ttf is not a readable TrueType font".into(),
        ))
    }
}

/// The embedded face, parsed once.
fn face() -> Option<&'static FontRef<'static>> {
    static FACE: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FACE.get_or_init(|| FontRef::try_from_slice(DEJAVU_SANS).ok())
        .as_ref()
}

/// Where each character of `text` at `size` pixels goes when drawn on its own, and the whole
/// advance width: (character, x of its bitmap's left edge) for the visible characters.
///
/// plotters' ab_glyph rasteriser places each glyph's bitmap at the pen position, dropping the
/// glyph's left side bearing, so whole strings come out unevenly spaced ("ob stacle"); drawing
/// the characters one by one at pen + bearing sets them as the font intends.
pub fn glyph_positions(text: &str, size: f64) -> (Vec<(char, f64)>, f64) {
    let Some(face) = face() else {
        return (Vec::new(), 0.0);
    };
    let font = face.as_scaled(size as f32);
    let mut pen = 0.0f32;
    let mut prev = None;
    let mut out = Vec::new();
    for c in text.chars() {
        let id = font.glyph_id(c);
        if let Some(p) = prev {
            pen += font.kern(p, id);
        }
        let glyph = font.scaled_glyph(c);
        if let Some(outline) = font.outline_glyph(glyph) {
            out.push((c, (pen.round() + outline.px_bounds().min.x) as f64));
        }
        pen += font.h_advance(id);
        prev = Some(id);
    }
    (out, pen as f64)
}
