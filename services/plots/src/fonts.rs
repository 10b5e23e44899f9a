//! Text in every figure is set in DejaVu Sans from the `dejavu` crate, registered with plotters'
//! `ab_glyph` font table: CI machines have no system fonts, and this keeps the figures the same
//! everywhere.

use std::sync::OnceLock;

use plotters::style::{register_font, FontStyle, IntoFont, TextStyle};

use crate::PlotError;

/// Family name under which DejaVu Sans is registered: plotters' default `FontFamily::SansSerif`,
/// so that axis labels and tick labels find it too.
pub const FONT: &str = "sans-serif";

/// Registers DejaVu Sans (regular and bold) once per process; call it before drawing text.
pub fn ensure_fonts() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
            && register_font(FONT, FontStyle::Bold, dejavu::sans::bold()).is_ok()
    });
    ok.then_some(()).ok_or(PlotError::Font)
}

/// Text style in DejaVu Sans at `size` pixels.
pub fn font(size: u32) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font())
}

/// Bold text style in DejaVu Sans at `size` pixels.
pub fn bold(size: u32) -> TextStyle<'static> {
    TextStyle::from((FONT, size, FontStyle::Bold).into_font())
}
