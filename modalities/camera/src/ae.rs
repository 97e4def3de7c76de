//! The phone baselines. *AE*: auto exposure like libcamera's AGC — meter the frame's mean
//! luminance, aim the total exposure (time × gain) at a mid-grey target, move a fraction `speed`
//! (0.2) of the way each frame (≈ 6 frames to converge), and split the total exposure by an
//! exposure profile: shutter first, then gain. *EIS*: the vendor's stabilised mode — electronic
//! stabilisation warps and crops *finished* frames toward a smoothed camera path, so it removes
//! the shake between frames but none of the blur integrated during an exposure; what it changes
//! for a single frame is a narrower field of view (the crop, which costs light per output pixel,
//! see [`crate::sensor::SensorModel::pixels_per_output`]) and a profile that keeps exposures short.
//! Neither knows about motion; both send their setting through the hardware envelope only.

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AeProfile {
    /// Mean linear luminance to aim at.
    pub target: f64,
    /// Fraction of the error corrected per frame.
    pub speed: f64,
    /// (shutter limit s, gain limit ×base ISO) stages: raise the shutter to the stage's limit,
    /// then the gain to its limit, then the next stage.
    pub stages: &'static [(f64, f64)],
    pub base_iso: f64,
    pub max_iso: f64,
    pub min_exposure_s: f64,
}

impl AeProfile {
    /// libcamera's default ("normal") exposure profile — shutter 10 ms at gain 1 → 2, 30 ms → gain
    /// 4, 60 ms → 6, 66.7 ms → 8 (the Raspberry Pi tuning files' `rpi.agc` `exposure_modes`) — in
    /// a 30 fps video stream, whose frame duration caps the shutter at 1/30 s (as Android's AE
    /// stays inside `CONTROL_AE_TARGET_FPS_RANGE` = [30, 30] when recording); past the profile's
    /// gain the sensor's remaining gain up to its maximum ISO. So: 10 ms at gain 2, 30 ms at gain
    /// 4, then 1/30 s with gain up to ISO 3200. The simulated light does not flicker, so
    /// anti-banding (exposures in steps of 1/100 or 1/120 s) is not modelled.
    pub const PHONE: AeProfile = AeProfile {
        target: 0.16,
        speed: 0.2,
        stages: &[(0.010, 2.0), (0.030, 4.0), (1.0 / 30.0, 64.0)],
        base_iso: 50.0,
        max_iso: 3200.0,
        min_exposure_s: 1.0 / 8000.0,
    };

    /// The stabilised mode: exposures capped at 1/120 s, then gain. An assumption: Samsung documents
    /// only that Super Steady narrows the field of view and favours short exposures (the paper saw
    /// darker frames in low light); 1/120 s is a quarter of the frame time.
    pub const EIS: AeProfile = AeProfile {
        target: 0.16,
        speed: 0.2,
        stages: &[(1.0 / 120.0, 64.0)],
        base_iso: 50.0,
        max_iso: 3200.0,
        min_exposure_s: 1.0 / 8000.0,
    };

    /// Splits a total exposure (s × gain) into (shutter s, ISO) along the stages.
    pub fn split(&self, total: f64) -> (f64, f64) {
        let mut gain = 1.0;
        let mut shutter = self.min_exposure_s;
        for &(s_lim, g_lim) in self.stages {
            // Raise the shutter at the current gain…
            let s = (total / gain).clamp(shutter, s_lim);
            shutter = s;
            if shutter * gain >= total {
                return (shutter, self.base_iso * gain);
            }
            // …then the gain at this shutter.
            let g = (total / shutter).clamp(gain, g_lim.min(self.max_iso / self.base_iso));
            gain = g;
            if shutter * gain >= total {
                return (shutter, self.base_iso * gain);
            }
        }
        (shutter, self.base_iso * gain)
    }

    pub fn max_total(&self) -> f64 {
        let (s, g) = self.stages.last().copied().unwrap_or((self.min_exposure_s, 1.0));
        s * g.min(self.max_iso / self.base_iso)
    }
}

/// AE state across frames (and laps: a phone's AE runs continuously).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutoExposure {
    pub profile: AeProfile,
    /// Current total exposure, s × gain.
    pub total: f64,
}

impl AutoExposure {
    pub fn new(profile: AeProfile) -> Self {
        Self { profile, total: 1.0 / 60.0 }
    }

    /// The setting for the next frame after metering `mean_luma` (linear, 0..1) on a frame taken
    /// with the current setting.
    pub fn update(&mut self, mean_luma: f64) -> (f64, f64) {
        let measured = mean_luma.max(1e-4);
        let desired =
            (self.total * self.profile.target / measured).clamp(self.profile.min_exposure_s, self.profile.max_total());
        self.total += self.profile.speed * (desired - self.total);
        self.profile.split(self.total)
    }

    pub fn current(&self) -> (f64, f64) {
        self.profile.split(self.total)
    }
}

/// EIS geometry: the crop factor per axis. An assumption, as Super Steady's crop is not published:
/// 1.25 leaves a 10 % margin on each side for the warp, the 64 % of the field a strong EIS mode
/// keeps. No blur within an exposure is removed (module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eis {
    pub zoom: f64,
}

impl Default for Eis {
    fn default() -> Self {
        Self { zoom: 1.25 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_raises_shutter_before_gain() {
        let p = AeProfile::PHONE;
        let (s, iso) = p.split(0.005);
        assert!((s - 0.005).abs() < 1e-12 && iso == 50.0);
        let (s, iso) = p.split(0.015);
        assert!((s - 0.010).abs() < 1e-12 && (iso - 75.0).abs() < 1e-9);
        // Gain 2 reached at 10 ms, then the shutter grows again.
        let (s, iso) = p.split(0.05);
        assert!((s - 0.025).abs() < 1e-12 && (iso - 100.0).abs() < 1e-9, "{s} {iso}");
        let (s, iso) = p.split(0.2);
        assert!((s - 1.0 / 30.0).abs() < 1e-12 && (iso - 300.0).abs() < 1e-9, "{s} {iso}");
        let (s, iso) = p.split(10.0);
        assert!((s - 1.0 / 30.0).abs() < 1e-12 && iso == 3200.0);
        let (s, _) = AeProfile::EIS.split(1.0);
        assert!((s - 1.0 / 120.0).abs() < 1e-12);
    }

    #[test]
    fn converges_geometrically_at_its_speed() {
        let mut ae = AutoExposure::new(AeProfile::PHONE);
        // A scene whose luma is proportional to total exposure: luma = 4 · total, target 0.04.
        let goal = 0.16 / 4.0;
        let e0 = (ae.total - goal).abs();
        for _ in 0..6 {
            ae.update(4.0 * ae.total);
        }
        // Each frame removes 20 % of the error: 0.8⁶ ≈ 26 % remains after 6 frames.
        let ratio = (ae.total - goal).abs() / e0;
        assert!((ratio - 0.8f64.powi(6)).abs() < 0.01, "{ratio}");
    }
}
