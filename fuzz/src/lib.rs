//! cargo-fuzz targets beside every parser; the properties live in [`checks`].
pub mod checks;
