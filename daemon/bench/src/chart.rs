//! What every chart shares: the embedded font (DejaVu Sans, `assets/fonts`), registered with
//! plotters once, so a chart draws the same on a machine without system fonts.

use plotters::style::FontStyle;

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// The embedded font did not load.
#[derive(Debug, thiserror::Error)]
#[error("the embedded font failed to load")]
pub struct FontError;

/// Registers the embedded font with plotters as `sans-serif` (once).
pub fn fonts() -> Result<(), FontError> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    if *ONCE.get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()) {
        Ok(())
    } else {
        Err(FontError)
    }
}
