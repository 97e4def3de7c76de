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

/// The phone's model read out at the test frame's size: one binned pixel per output pixel.
fn unaveraged(m: SensorModel) -> SensorModel {
    SensorModel { readout: (W as u32, H as u32), ..m }
}

/// 10–90 % rise width of the edge, in pixels, from the mean row of the raw output.
fn rise_width(m: &SensorModel, rate_px_s: f64, exposure_s: f64) -> f64 {
    let layer = Layer { image: edge(), alpha: None, motion_px_s: (rate_px_s, 0.0) };
    // Light so that the bright side (ρ = 0.8) sits at half of full scale at ISO 50.
    let lux = 0.5 * m.full_well_e / (0.8 * m.focal_plane_factor() * exposure_s * m.electrons_per_lux_s());
    // Measure on the rendered (sRGB) frame linearised back, averaged over rows.
    let f = m.render(vec![layer], lux, Capture { exposure_s, iso: 50.0 }, 1.0, 7);
    let prof: Vec<f64> = (0..W)
        .map(|x| (0..H).map(|y| f64::from(srgb_to_linear(f.rgb[(y * W + x) * 3 + 1]))).sum::<f64>() / H as f64)
        .collect();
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
    eprintln!(
        "rise widths: base {base:.2} (expected {:.2}), 3×t {longer:.2}, 3×ω {faster:.2}",
        expected(1.0, 4.0 / 60.0)
    );
    assert!((base - expected(1.0, 4.0 / 60.0)).abs() / expected(1.0, 4.0 / 60.0) < 0.1, "{base}");
    assert!((longer - expected(1.0, 12.0 / 60.0)).abs() / expected(1.0, 12.0 / 60.0) < 0.1, "{longer}");
    assert!((faster - longer).abs() / longer < 0.05, "exposure and rate trade one for one: {faster} vs {longer}");
    assert!(w(0.0, 1.0 / 60.0) < 1.2, "no motion, no blur");
}

/// Mean and standard deviation of the linear output (fraction of full scale) of a flat scene.
fn flat_stats(m: &SensorModel, rho: f32, lux: f64, cap: Capture, crop: f64) -> (f64, f64) {
    let out = m.expose_linear(&flat(rho).data, W, H, lux, cap, crop, 11);
    let n = out.len() as f64;
    let mean = out.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
    let var = out.iter().map(|v| (f64::from(*v) - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[test]
fn shot_noise_sigma_grows_with_the_square_root_of_the_signal() {
    let m = unaveraged(SensorModel { read_noise_e: 0.0, ..SensorModel::PHONE });
    let cap = Capture { exposure_s: 1.0 / 60.0, iso: 800.0 };
    let (m1, s1) = flat_stats(&m, 0.1, 10.0, cap, 1.0);
    let (m4, s4) = flat_stats(&m, 0.4, 10.0, cap, 1.0);
    eprintln!("mean {m1:.4} σ {s1:.5}; 4× signal: mean {m4:.4} σ {s4:.5}");
    assert!((m4 / m1 - 4.0).abs() < 0.1, "signal is linear in reflectance");
    assert!((s4 / s1 - 2.0).abs() < 0.15, "σ ratio {} for 4× signal", s4 / s1);
    // And the electrons follow the model: σ_e = √e at this gain (the ADC step adds q²/12).
    let e = m.electrons(0.1, 10.0, 1.0 / 60.0);
    let per_e = (800.0 / 50.0) / m.full_well_e;
    assert!((s1 - e.sqrt() * per_e).abs() / (e.sqrt() * per_e) < 0.08);
}

#[test]
fn read_noise_sets_the_floor_in_the_dark() {
    let m = unaveraged(SensorModel::PHONE);
    let cap = Capture { exposure_s: 1.0 / 8000.0, iso: 3200.0 };
    let (_, s) = flat_stats(&m, 0.0, 0.0, cap, 1.0);
    let per_e = (3200.0 / 50.0) / m.full_well_e;
    // Half the Gaussian is clipped at 0: σ of a rectified normal is √(1/2 − 1/(2π))·σ ≈ 0.584 σ.
    assert!((s / (m.output_noise_e(0.0, 3200.0, 1.0) * per_e) - 0.584).abs() < 0.08, "σ {s}");
}

/// The phone's pixel pipeline on a flat field: each output pixel averages N binned pixels, so
/// its noise is √((e + σ_read² + q²/12) / N) electrons, at every gain; the mean does not move.
#[test]
fn pixel_pipeline_noise_on_a_flat_field_matches_its_formula() {
    let m = SensorModel::PHONE;
    let n = m.pixels_per_output(W, H, 1.0);
    assert!((n - 4080.0 / 160.0 * 3060.0 / 40.0).abs() < 1e-9);
    // The analysis stream averages about 163 binned pixels (12.75² at 320×240), L4's 2× capture 41.
    assert!((m.pixels_per_output(320, 240, 1.0) - 162.5625).abs() < 1e-9);
    assert!((m.pixels_per_output(640, 480, 1.0) - 40.640_625).abs() < 1e-9);
    let lux = 10.0;
    for (iso, t) in [(100.0, 1.0 / 30.0), (800.0, 1.0 / 250.0), (3200.0, 1.0 / 125.0)] {
        let cap = Capture { exposure_s: t, iso };
        let (mean, sd) = flat_stats(&m, 0.18, lux, cap, 1.0);
        let e = m.electrons(0.18, lux, t);
        let per_e = (iso / m.base_iso) / m.full_well_e;
        let want = m.output_noise_e(e, iso, n) * per_e;
        eprintln!(
            "ISO {iso} 1/{:.0} s: e {e:.2}/px, mean {mean:.5} (want {:.5}), σ {sd:.6} (want {want:.6})",
            1.0 / t,
            e * per_e
        );
        assert!((mean / (e * per_e) - 1.0).abs() < 0.01, "ISO {iso}: mean {mean}");
        assert!((sd / want - 1.0).abs() < 0.05, "ISO {iso}: σ {sd} vs {want}");
        // Averaging is what makes it quiet: one binned pixel per output pixel is √N noisier.
        let (_, sd1) = flat_stats(&unaveraged(m), 0.18, lux, cap, 1.0);
        assert!((sd1 / sd / n.sqrt() - 1.0).abs() < 0.06, "ISO {iso}: unaveraged σ {sd1}");
    }
}

/// A crop of factor z shows 1/z² of the field on the same output pixels: each averages N/z²
/// binned pixels, so the noise per pixel grows by z (measured on a flat field).
#[test]
fn a_crop_costs_noise_per_output_pixel() {
    let m = SensorModel::PHONE;
    let cap = Capture { exposure_s: 1.0 / 500.0, iso: 1600.0 };
    let (mean1, sd1) = flat_stats(&m, 0.18, 10.0, cap, 1.0);
    for z in [1.25, 2.0] {
        let (mean, sd) = flat_stats(&m, 0.18, 10.0, cap, z);
        let e = m.electrons(0.18, 10.0, cap.exposure_s);
        let want = m.output_noise_e(e, cap.iso, m.pixels_per_output(W, H, z)) * (cap.iso / m.base_iso) / m.full_well_e;
        eprintln!("crop {z}: σ {sd:.6} (model {want:.6}), ratio to no crop {:.3}", sd / sd1);
        assert!((mean / mean1 - 1.0).abs() < 0.01, "a crop does not change the level");
        assert!((sd / want - 1.0).abs() < 0.05, "crop {z}: σ {sd} vs {want}");
        assert!((sd / sd1 / z - 1.0).abs() < 0.06, "crop {z}: σ grows by z");
    }
}

#[test]
fn shorter_exposures_are_darker_and_long_bright_ones_saturate() {
    let m = SensorModel::PHONE;
    let scene = [Layer { image: flat(0.18), alpha: None, motion_px_s: (0.0, 0.0) }];
    let mean = |lux: f64, t: f64| {
        let f = m.render(scene.to_vec(), lux, Capture { exposure_s: t, iso: 400.0 }, 1.0, 3);
        f.rgb.iter().map(|c| f64::from(*c)).sum::<f64>() / f.rgb.len() as f64
    };
    let (a, b, c) = (mean(150.0, 1.0 / 30.0), mean(150.0, 1.0 / 120.0), mean(150.0, 1.0 / 1000.0));
    assert!(a > b && b > c, "{a} > {b} > {c}");
    let sat_frame = m.render(scene.to_vec(), 20_000.0, Capture { exposure_s: 0.25, iso: 400.0 }, 1.0, 3);
    let mut scratch = ati_camera::quality::QvScratch::default();
    let qv = quality(&sat_frame, Capture { exposure_s: 0.25, iso: 400.0 }, &m, &mut scratch);
    assert!(qv.get(Metric::SaturationRatio).unwrap() > 0.99, "{qv:?}");
    let ok = m.render(scene.to_vec(), 150.0, Capture { exposure_s: 1.0 / 60.0, iso: 324.0 }, 1.0, 3);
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
    assert_eq!(m.render(scene.to_vec(), 10.0, cap, 1.0, 5), m.render(scene.to_vec(), 10.0, cap, 1.0, 5));
    assert_ne!(m.render(scene.to_vec(), 10.0, cap, 1.0, 5), m.render(scene.to_vec(), 10.0, cap, 1.0, 6));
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
        let f = m.render(vec![Layer { image: img.clone(), alpha: None, motion_px_s: (rate, 0.0) }], 400.0, cap, 1.0, 1);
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
    // One binned pixel per output pixel: the noisiest stream the model makes.
    let m = unaveraged(SensorModel::PHONE);
    let exposure_s = 1.0 / 60.0;
    let mut scratch = ati_camera::quality::QvScratch::default();
    let shoot = |image: LinearImage, lux: f64, iso: f64, scratch: &mut ati_camera::quality::QvScratch| {
        let f = m.render(
            vec![Layer { image, alpha: None, motion_px_s: (0.0, 0.0) }],
            lux,
            Capture { exposure_s, iso },
            1.0,
            3,
        );
        let qv = quality(&f, Capture { exposure_s, iso }, &m, scratch);
        (
            qv.get(Metric::LaplacianVar).unwrap(),
            qv.get(Metric::Sharpness).unwrap(),
            qv.get(Metric::MeanLuminance).unwrap(),
        )
    };
    // The same output level twice: bright light at ISO 100, 1/32 of the light at ISO 3200.
    let (bright_var, bright_sharp, bright_mean) = shoot(flat(0.3), 400.0, 100.0, &mut scratch);
    let (dark_var, dark_sharp, dark_mean) = shoot(flat(0.3), 12.5, 3200.0, &mut scratch);
    eprintln!(
        "flat: bright var {bright_var:.1} sharp {bright_sharp:.3} mean {bright_mean:.3}; dark var {dark_var:.1} sharp \
            {dark_sharp:.3} mean {dark_mean:.3}"
    );
    assert!((dark_mean / bright_mean - 1.0).abs() < 0.1, "same exposure level: {bright_mean} vs {dark_mean}");
    assert!(
        dark_var > 4.0 * bright_var && ati_camera::quality::normalised_sharpness(dark_var) > 0.3,
        "noise raises the raw variance: {bright_var} → {dark_var}"
    );
    // What the sharpness leaves of the raw variance (inverting the log scale): under 3 %.
    let residual = ((1.0 + ati_camera::quality::SHARPNESS_FULL_SCALE).ln() * dark_sharp).exp() - 1.0;
    eprintln!("flat dark: residual variance {residual:.2} of {dark_var:.1}");
    assert!(residual < 0.03 * dark_var, "a flat wall is not sharp however noisy: {residual} of {dark_var} left");
    // A step edge keeps most of its sharpness, in either light.
    let (edge_var, edge_sharp, _) = shoot(edge(), 400.0, 100.0, &mut scratch);
    let (_, edge_dark_sharp, _) = shoot(edge(), 12.5, 3200.0, &mut scratch);
    eprintln!("edge: bright var {edge_var:.1} sharp {edge_sharp:.3}; dark sharp {edge_dark_sharp:.3}");
    assert!(edge_sharp > 0.3, "the edge lost its sharpness: {edge_sharp}");
    assert!(edge_dark_sharp <= edge_sharp + 0.05, "noise made the edge sharper: {edge_sharp} → {edge_dark_sharp}");
}

/// EIS warps and crops finished frames: on the lap, its layers move exactly `zoom` times as many
/// output pixels per second as without it — the same angle per exposure, so the same exposure
/// blur — and its frames are a crop of factor `zoom` (fewer binned pixels per output pixel).
#[test]
fn eis_crops_but_keeps_the_blur_of_the_exposure() {
    use ati_camera::experiment::{Rig, RigConfig, Sensing};
    use ati_camera::scene::Scene;
    use ati_camera::track::Light;
    let reflex = ati_camera::rule::reflex("sim-camera.toml", ati_core::devices::SIM_CAMERA).unwrap();
    let rig = Rig::new(RigConfig::default(), reflex);
    let scene =
        Scene { name: "edge".into(), image_path: "edge".into(), classes: vec![], labels: vec![], photo: edge() };
    let lap = rig.lap_of(0, Light::Dark, 3);
    let mut moving = 0;
    for f in &lap.frames {
        let (plain, _, c1) = rig.layers(&lap, f, &scene, Sensing::Ae, 320, 240);
        let (eis, _, cz) = rig.layers(&lap, f, &scene, Sensing::Eis, 320, 240);
        assert_eq!(c1, 1.0);
        assert_eq!(cz, rig.eis.zoom);
        assert_eq!(plain.len(), eis.len());
        for (a, e) in plain.iter().zip(&eis) {
            for (pa, pe) in [(a.motion_px_s.0, e.motion_px_s.0), (a.motion_px_s.1, e.motion_px_s.1)] {
                assert!(
                    (pe - cz * pa).abs() <= 1e-9 * pa.abs().max(1.0),
                    "frame {}: {pe} px/s under EIS vs {pa} without",
                    f.index
                );
            }
            moving += usize::from(a.motion_px_s.0.abs() > 100.0);
        }
    }
    assert!(moving > 90, "the camera turns on every frame");
    let m = SensorModel::PHONE;
    assert!(
        (m.pixels_per_output(320, 240, rig.eis.zoom) * rig.eis.zoom.powi(2) - m.pixels_per_output(320, 240, 1.0)).abs()
            < 1e-9
    );
}
