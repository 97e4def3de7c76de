//! Units of signals and knobs. Envelope specs name a unit for every number; loading converts to the
//! canonical unit of each dimension, so a map written in milliseconds works on a knob in seconds.

use std::fmt;

/// A physical dimension; each has one canonical unit that the runtime uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dimension {
    Time,
    Illuminance,
    Acceleration,
    AngularRate,
    IsoSpeed,
    Decibel,
    Dimensionless,
}

/// A unit as written in a spec.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unit {
    pub symbol: &'static str,
    pub dimension: Dimension,
    /// Multiply a value in this unit by `scale` to get the canonical unit.
    pub scale: f64,
}

const UNITS: &[Unit] = &[
    Unit { symbol: "s", dimension: Dimension::Time, scale: 1.0 },
    Unit { symbol: "ms", dimension: Dimension::Time, scale: 1e-3 },
    Unit { symbol: "us", dimension: Dimension::Time, scale: 1e-6 },
    Unit { symbol: "lux", dimension: Dimension::Illuminance, scale: 1.0 },
    Unit { symbol: "m/s^2", dimension: Dimension::Acceleration, scale: 1.0 },
    Unit { symbol: "g", dimension: Dimension::Acceleration, scale: 9.80665 },
    Unit { symbol: "rad/s", dimension: Dimension::AngularRate, scale: 1.0 },
    Unit { symbol: "deg/s", dimension: Dimension::AngularRate, scale: std::f64::consts::PI / 180.0 },
    Unit { symbol: "iso", dimension: Dimension::IsoSpeed, scale: 1.0 },
    Unit { symbol: "dB", dimension: Dimension::Decibel, scale: 1.0 },
    Unit { symbol: "dBFS", dimension: Dimension::Decibel, scale: 1.0 },
    Unit { symbol: "1", dimension: Dimension::Dimensionless, scale: 1.0 },
    Unit { symbol: "ratio", dimension: Dimension::Dimensionless, scale: 1.0 },
    Unit { symbol: "level", dimension: Dimension::Dimensionless, scale: 1.0 },
];

impl Unit {
    /// Looks a unit up by its symbol.
    pub fn parse(symbol: &str) -> Result<Unit, String> {
        UNITS.iter().copied().find(|u| u.symbol == symbol).ok_or_else(|| {
            let known: Vec<&str> = UNITS.iter().map(|u| u.symbol).collect();
            format!("unknown unit '{symbol}' (known: {})", known.join(", "))
        })
    }
    /// The canonical unit of this unit's dimension.
    pub fn canonical(self) -> Unit {
        UNITS.iter().copied().find(|u| u.dimension == self.dimension && u.scale == 1.0).unwrap_or(self)
    }
    pub fn to_canonical(self, v: f64) -> f64 {
        v * self.scale
    }
}

impl fmt::Display for Unit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.symbol)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_converts() {
        let ms = Unit::parse("ms").unwrap();
        assert_eq!(ms.canonical().symbol, "s");
        assert!((ms.to_canonical(16.0) - 0.016).abs() < 1e-12);
        let dps = Unit::parse("deg/s").unwrap();
        assert!((dps.to_canonical(180.0) - std::f64::consts::PI).abs() < 1e-12);
        assert!(Unit::parse("furlong").unwrap_err().contains("unknown unit 'furlong'"));
    }
}
