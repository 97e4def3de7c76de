//! Each physical effect of the simulator, measured on its output.

use ati_camera::photo::{LinearImage, srgb_to_linear};
use ati_camera::quality::quality;
use ati_camera::sensor::{Capture, Layer, SensorModel};
use ati_core::Metric;

const W: usize = 160;
const H: usize = 40;

/// A vertical step edge: dark left half, bright right half.
fn edge() -> LinearImage {
    let mut img = LinearImage::new(W, H);
    for y in 0..H {
        for x in W / 2..W {
            let o = (y * W + x) * 3;
            img.data[o..o + 3].copy_from_slice(&[0.8, 0.8, 0.8]);
        }
    }
    img
}

fn flat(rho: f32) -> LinearImage {
    LinearImage { width: W, height: H, data: vec![rho; W * H * 3] }
}

/// A noiseless-ish model: no read noise, huge full well, so the edge profile is the blur kernel.
fn clean() -> SensorModel {
    SensorModel { read_noise_e: 0.0, full_well_e: 1e9, ..SensorModel::PHONE }
}

/// 10–90 % rise width of the edge, in pixels, from the mean row of the raw output.
fn rise_width(m: &SensorModel, rate_px_s: f64, exposure_s: f64) -> f64 {
    let layer = Layer { image: edge(), alpha: None, motion_px_s: (rate_px_s, 0.0) };
    // Light so that the bright side (ρ = 0.8) sits at half of full scale at ISO 50.
    let lux = 0.5 * m.full_well_e / (0.8 * m.focal_plane_factor() * exposure_s * m.electrons_per_lux_s());
    // Measure on the rendered (sRGB) frame linearised back, averaged over rows.
    let f = m.render(vec![layer], lux, Capture { exposure_s, iso: 50.0 }, 7);
    let prof: Vec<f64> = (0..W).map(|x| (0..H).map(|y| f64::from(srgb_to_linear(f.rgb[(y * W + x) * 3 + 1]))).sum::<f64>() / H as f64).collect();
    let (lo, hi) = (prof[5], prof[W - 6]);
    let at = |frac: f64| {
        let t = lo + frac * (hi - lo);
        let i = prof.iter().position(|v| *v >= t).unwrap_or(W) as f64;
        // Linear interpolation between samples.
        let (a, b) = (prof[(i as usize).saturating_sub(1)], prof[(i as usize).min(W - 1)]);
        i - 1.0 + if b > a { (t - a) / (b - a) } else { 0.0 }
    };
    at(0.9) - at(0.1)
}

#[test]
fn blur_length_is_proportional_to_exposure_times_angular_rate() {
    let m = clean();
    let f = m.focal_px(W);
    let w = |omega: f64, t: f64| rise_width(&m, omega * f, t);
    // Long enough blurs that the edge's own one-pixel width does not matter.
    let base = w(1.0, 4.0 / 60.0);
    let longer = w(1.0, 12.0 / 60.0);
    let faster = w(3.0, 4.0 / 60.0);
    let expected = |omega: f64, t: f64| 0.8 * omega * t * f; // 10–90 % of a box of length ω·t·f
    eprintln!("rise widths: base {base:.2} (expected {:.2}), 3×t {longer:.2}, 3×ω {faster:.2}", expected(1.0, 4.0 / 60.0));
    assert!((base - expected(1.0, 4.0 / 60.0)).abs() / expected(1.0, 4.0 / 60.0) < 0.1, "{base}");
    assert!((longer - expected(1.0, 12.0 / 60.0)).abs() / expected(1.0, 12.0 / 60.0) < 0.1, "{longer}");
    assert!((faster - longer).abs() / longer < 0.05, "exposure and rate trade one for one: {faster} vs {longer}");
    assert!(w(0.0, 1.0 / 60.0) < 1.2, "no motion, no blur");
}

/// Standard deviation and mean of the raw codes of a flat scene.
fn raw_stats(m: &SensorModel, rho: f32, lux: f64, cap: Capture) -> (f64, f64) {
    let raw = m.expose_raw(&flat(rho).data, lux, cap, 11);
    let n = raw.len() as f64;
    let mean = raw.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
    let var = raw.iter().map(|v| (f64::from(*v) - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[test]
fn shot_noise_sigma_grows_with_the_square_root_of_the_signal() {
    let m = SensorModel { read_noise_e: 0.0, ..SensorModel::PHONE };
    let cap = Capture { exposure_s: 1.0 / 60.0, iso: 800.0 };
    let (m1, s1) = raw_stats(&m, 0.1, 10.0, cap);
    let (m4, s4) = raw_stats(&m, 0.4, 10.0, cap);
    eprintln!("mean {m1:.1} σ {s1:.2}; 4× signal: mean {m4:.1} σ {s4:.2}");
    assert!((m4 / m1 - 4.0).abs() < 0.1, "signal is linear in reflectance");
    assert!((s4 / s1 - 2.0).abs() < 0.15, "σ ratio {} for 4× signal", s4 / s1);
    // And the electrons follow the model: σ_e = √e at this gain.
    let e = m.electrons(0.1, 10.0, 1.0 / 60.0);
    let dn_per_e = (800.0 / 50.0) / m.full_well_e * 1023.0;
    assert!((s1 - e.sqrt() * dn_per_e).abs() / (e.sqrt() * dn_per_e) < 0.08);
}

#[test]
fn read_noise_sets_the_floor_in_the_dark() {
    let m = SensorModel::PHONE;
    let cap = Capture { exposure_s: 1.0 / 8000.0, iso: 3200.0 };
    let (_, s) = raw_stats(&m, 0.0, 0.0, cap);
    let dn_per_e = (3200.0 / 50.0) / m.full_well_e * 1023.0;
    // Half the Gaussian is clipped at 0: σ of a rectified normal is √(1/2 − 1/(2π))·σ ≈ 0.584 σ.
    assert!((s / (m.read_noise_e * dn_per_e) - 0.584).abs() < 0.08, "σ {s} DN");
}

#[test]
fn shorter_exposures_are_darker_and_long_bright_ones_saturate() {
    let m = SensorModel::PHONE;
    let scene = [Layer { image: flat(0.18), alpha: None, motion_px_s: (0.0, 0.0) }];
    let mean = |lux: f64, t: f64| {
        let f = m.render(scene.to_vec(), lux, Capture { exposure_s: t, iso: 400.0 }, 3);
        f.rgb.iter().map(|c| f64::from(*c)).sum::<f64>() / f.rgb.len() as f64
    };
    let (a, b, c) = (mean(150.0, 1.0 / 30.0), mean(150.0, 1.0 / 120.0), mean(150.0, 1.0 / 1000.0));
    assert!(a > b && b > c, "{a} > {b} > {c}");
    let sat_frame = m.render(scene.to_vec(), 20_000.0, Capture { exposure_s: 0.25, iso: 400.0 }, 3);
    let mut scratch = ati_camera::quality::QvScratch::default();
    let qv = quality(&sat_frame, Capture { exposure_s: 0.25, iso: 400.0 }, &m, &mut scratch);
    assert!(qv.get(Metric::SaturationRatio).unwrap() > 0.99, "{qv:?}");
    let ok = m.render(scene.to_vec(), 150.0, Capture { exposure_s: 1.0 / 60.0, iso: 324.0 }, 3);
    let qv = quality(&ok, Capture { exposure_s: 1.0 / 60.0, iso: 324.0 }, &m, &mut scratch);
    assert!(qv.get(Metric::SaturationRatio).unwrap() < 0.01);
    // The QV's lux estimate inverts the model on a mid-grey scene.
    let est = qv.get(Metric::EstimatedLux).unwrap();
    assert!((est - 150.0).abs() / 150.0 < 0.1, "estimated {est} lux");
}

#[test]
fn rendering_is_deterministic_for_a_seed() {
    let m = SensorModel::PHONE;
    let scene = [Layer { image: edge(), alpha: None, motion_px_s: (300.0, 20.0) }];
    let cap = Capture { exposure_s: 1.0 / 50.0, iso: 1600.0 };
    assert_eq!(m.render(scene.to_vec(), 10.0, cap, 5), m.render(scene.to_vec(), 10.0, cap, 5));
    assert_ne!(m.render(scene.to_vec(), 10.0, cap, 5), m.render(scene.to_vec(), 10.0, cap, 6));
}

#[test]
fn laplacian_variance_drops_with_blur() {
    let m = SensorModel { read_noise_e: 0.0, ..SensorModel::PHONE };
    let mut img = LinearImage::new(W, H);
    for (i, v) in img.data.iter_mut().enumerate() {
        *v = if (i / 3 / 4) % 2 == 0 { 0.7 } else { 0.1 };
    }
    let mut scratch = ati_camera::quality::QvScratch::default();
    let mut var = |rate: f64| {
        let cap = Capture { exposure_s: 1.0 / 60.0, iso: 100.0 };
        let f = m.render(vec![Layer { image: img.clone(), alpha: None, motion_px_s: (rate, 0.0) }], 400.0, cap, 1);
        quality(&f, cap, &m, &mut scratch).get(Metric::LaplacianVar).unwrap()
    };
    let (sharp, blurred) = (var(0.0), var(600.0));
    assert!(sharp > 10.0 * blurred, "sharp {sharp} vs blurred {blurred}");
}

/// The QV's sharpness is the Laplacian variance less the part sensor noise explains: a flat wall
/// shot in dim light at high gain has a large raw variance (noise) and no sharpness, while a
/// real edge keeps its sharpness.
#[test]
fn sensor_noise_does_not_make_a_frame_sharp() {
    let m = SensorModel::PHONE;
    let exposure_s = 1.0 / 60.0;
    let mut scratch = ati_camera::quality::QvScratch::default();
    let shoot = |image: LinearImage, lux: f64, iso: f64, scratch: &mut ati_camera::quality::QvScratch| {
        let f = m.render(vec![Layer { image, alpha: None, motion_px_s: (0.0, 0.0) }], lux, Capture { exposure_s, iso }, 3);
        let qv = quality(&f, Capture { exposure_s, iso }, &m, scratch);
        (qv.get(Metric::LaplacianVar).unwrap(), qv.get(Metric::Sharpness).unwrap(), qv.get(Metric::MeanLuminance).unwrap())
    };
    // The same output level twice: bright light at ISO 100, 1/32 of the light at ISO 3200.
    let (bright_var, bright_sharp, bright_mean) = shoot(flat(0.3), 400.0, 100.0, &mut scratch);
    let (dark_var, dark_sharp, dark_mean) = shoot(flat(0.3), 12.5, 3200.0, &mut scratch);
    eprintln!(
        "flat: bright var {bright_var:.1} sharp {bright_sharp:.3} mean {bright_mean:.3}; dark var {dark_var:.1} sharp {dark_sharp:.3} mean {dark_mean:.3}"
    );
    assert!((dark_mean / bright_mean - 1.0).abs() < 0.1, "same exposure level: {bright_mean} vs {dark_mean}");
    assert!(
        dark_var > 4.0 * bright_var && ati_camera::quality::normalised_sharpness(dark_var) > 0.3,
        "noise raises the raw variance: {bright_var} → {dark_var}"
    );
    assert!(dark_sharp < 0.1, "a flat wall is not sharp however noisy: {dark_sharp}");
    // A step edge keeps most of its sharpness, in either light.
    let (edge_var, edge_sharp, _) = shoot(edge(), 400.0, 100.0, &mut scratch);
    let (_, edge_dark_sharp, _) = shoot(edge(), 12.5, 3200.0, &mut scratch);
    eprintln!("edge: bright var {edge_var:.1} sharp {edge_sharp:.3}; dark sharp {edge_dark_sharp:.3}");
    assert!(edge_sharp > 0.3, "the edge lost its sharpness: {edge_sharp}");
    assert!(edge_dark_sharp <= edge_sharp + 0.05, "noise made the edge sharper: {edge_sharp} → {edge_dark_sharp}");
}
