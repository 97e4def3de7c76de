//! L1's camera maps (§4.2) derived from the sensor model, so that every point of
//! `sim-camera.toml`'s `T_safe(acc)`, `T_safe(gyro)`, `T_safe(lux)`, `ISO_def(lux)` and
//! `ISO_cap(lux)` follows from a stated formula and stated constants (`tests/reflex_maps.rs`
//! recomputes them from the spec). The constants were written down before the benchmark reran on
//! them; see "The camera reflex" in docs/design/l1-l2.md.
//!
//! - **Blur budget** b = 1 px at analysis resolution. A box blur of length b passes spatial
//!   frequency ν with gain |sinc(bν)|: at 1 px the Nyquist frequency (0.5 cycle/px) keeps 64 %
//!   (−3.9 dB); at 2 px it is erased.
//! - `T_safe(gyro)`: a camera looking sideways from a vehicle turning at ω on radius r sees a point
//!   at distance d move at ω·(1 + r/d) in angle (rotation plus the parallax of the speed ω·r), so
//!   ω·(1 + r/d)·t·f_px ≤ b gives t = b / (ω·f_px·(1 + r/d)), with the nearest object d_min.
//! - `T_safe(acc)`: the accelerometer sees changes of velocity, not velocity. Starting from the
//!   camera's motion at the start of the exposure, an acceleration a displaces the image of a point
//!   at d by f_px·a·t²/(2d), so t = √(2·b·d_min / (f_px·a)).
//! - `T_safe(lux)`: the shortest exposure at which mid-grey (ρ = 0.18) keeps SNR ≥ 10 per
//!   analysis pixel at the ISO cap — ISO 12232's "acceptable" noise-based speed criterion — with
//!   the pixel pipeline's noise (`SensorModel::output_noise_e`): √N·e/√(e + σ_read² + q²/12) = 10.
//!   It is a floor against near-complete signal loss (§4.2), not against any underexposure.
//! - `ISO_def(lux)`: the incident-light exposure equation of ISO 2720, N²/t = E·S/C with C = 250,
//!   at Exp_def = 1/60 s: S = C·N² / (t·E), continued past the hardware maximum (ISO_t is capped
//!   after the Exp_def/Exp_t scaling, not before), held at the base ISO above 972 lux.
//! - `ISO_cap(lux)`: the hardware maximum at every illuminance. Read noise here is referred to the
//!   input, so gain amplifies signal and noise alike and costs no SNR per pixel; a cap per
//!   illuminance would only darken frames (on the phone, gain past the analog maximum is digital
//!   and the ISP's noise reduction changes with it — neither is modelled).
//! - Exposures stay within [1/8000 s, 1/30 s] (the shutter grid's shortest step and the frame
//!   time at 30 fps); each power law is written as a `log_log` map through its two clamp points.

use crate::sensor::SensorModel;

/// The constants the maps are derived from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapConstants {
    pub model: SensorModel,
    /// The analysis stream the blur budget and the SNR are counted on.
    pub width: usize,
    pub height: usize,
    pub blur_budget_px: f64,
    pub snr_min: f64,
    pub mid_grey: f64,
    /// The vehicle's turning radius and the nearest object distance, m (the paper's track).
    pub turn_radius_m: f64,
    pub nearest_object_m: f64,
    pub exposure_min_s: f64,
    pub frame_s: f64,
    pub exp_def_s: f64,
    /// ISO 2720's calibration constant of incident-light meters.
    pub meter_c: f64,
    pub iso_max: f64,
}

impl MapConstants {
    pub const SIM_CAMERA: MapConstants = MapConstants {
        model: SensorModel::PHONE,
        width: 320,
        height: 240,
        blur_budget_px: 1.0,
        snr_min: 10.0,
        mid_grey: 0.18,
        turn_radius_m: 0.5,
        nearest_object_m: 0.9,
        exposure_min_s: 1.0 / 8000.0,
        frame_s: 1.0 / 30.0,
        exp_def_s: 1.0 / 60.0,
        meter_c: 250.0,
        iso_max: 3200.0,
    };

    fn clamp_t(&self, t: f64) -> f64 {
        t.clamp(self.exposure_min_s, self.frame_s)
    }

    fn focal_px(&self) -> f64 {
        self.model.focal_px(self.width)
    }

    /// `T_safe(gyro)` in seconds for |ω| in rad/s.
    pub fn t_safe_gyro(&self, omega: f64) -> f64 {
        let rate_px = omega * self.focal_px() * (1.0 + self.turn_radius_m / self.nearest_object_m);
        self.clamp_t(self.blur_budget_px / rate_px)
    }

    /// `T_safe(acc)` in seconds for |a| in m/s².
    pub fn t_safe_acc(&self, acc: f64) -> f64 {
        self.clamp_t((2.0 * self.blur_budget_px * self.nearest_object_m / (self.focal_px() * acc)).sqrt())
    }

    /// Electrons per binned pixel at which mid-grey reaches `snr_min` at the ISO cap.
    pub fn snr_floor_electrons(&self) -> f64 {
        let n = self.model.pixels_per_output(self.width, self.height, 1.0);
        let q = self.model.quantum_e(self.iso_max);
        let c = self.model.read_noise_e.powi(2) + q * q / 12.0;
        // N·e² = SNR²·(e + c): the positive root.
        let k = self.snr_min * self.snr_min / n;
        0.5 * (k + (k * k + 4.0 * k * c).sqrt())
    }

    /// `T_safe(lux)` in seconds.
    pub fn t_safe_lux(&self, lux: f64) -> f64 {
        let per_s = self.model.electrons(self.mid_grey, lux, 1.0);
        self.clamp_t(self.snr_floor_electrons() / per_s)
    }

    /// `ISO_def(lux)`: not capped at the hardware maximum, held at the base ISO above 972 lux.
    pub fn iso_def(&self, lux: f64) -> f64 {
        (self.meter_c * self.model.f_number.powi(2) / (self.exp_def_s * lux)).max(self.model.base_iso)
    }

    /// `ISO_cap(lux)`.
    pub fn iso_cap(&self, _lux: f64) -> f64 {
        self.iso_max
    }

    /// The two clamp points of a map `t = k · x^p` (p < 0) between `t_hi` and `t_lo`.
    fn power_points(k: f64, p: f64, t_hi: f64, t_lo: f64) -> [[f64; 2]; 2] {
        let x_of = |t: f64| (t / k).powf(1.0 / p);
        [[x_of(t_hi), t_hi], [x_of(t_lo), t_lo]]
    }

    /// `T_safe(gyro)`'s points: 1/30 s where it starts to bind, 1/8000 s where the grid ends.
    pub fn t_safe_gyro_points(&self) -> [[f64; 2]; 2] {
        let k = self.blur_budget_px / (self.focal_px() * (1.0 + self.turn_radius_m / self.nearest_object_m));
        Self::power_points(k, -1.0, self.frame_s, self.exposure_min_s)
    }

    /// `T_safe(acc)`'s points, the second at `acc_max` (the signal's range) when the grid's end
    /// lies beyond it.
    pub fn t_safe_acc_points(&self, acc_max: f64) -> [[f64; 2]; 2] {
        let k = (2.0 * self.blur_budget_px * self.nearest_object_m / self.focal_px()).sqrt();
        let [a, b] = Self::power_points(k, -0.5, self.frame_s, self.exposure_min_s);
        if b[0] > acc_max { [a, [acc_max, self.t_safe_acc(acc_max)]] } else { [a, b] }
    }

    /// `T_safe(lux)`'s points.
    pub fn t_safe_lux_points(&self) -> [[f64; 2]; 2] {
        let k = self.snr_floor_electrons() / self.model.electrons(self.mid_grey, 1.0, 1.0);
        Self::power_points(k, -1.0, self.frame_s, self.exposure_min_s)
    }

    /// `ISO_def(lux)`'s points: from 0.1 lux to where it reaches the base ISO.
    pub fn iso_def_points(&self) -> [[f64; 2]; 2] {
        let k = self.meter_c * self.model.f_number.powi(2) / self.exp_def_s;
        [[0.1, k / 0.1], [k / self.model.base_iso, self.model.base_iso]]
    }
}
