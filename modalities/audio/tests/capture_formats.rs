//! Capture from devices that deliver 44.1 or 48 kHz, stereo or mono, f32 or i16: ALSA `file` PCMs,
//! each playing a raw file written in that configuration, asked for it through the source's
//! `capture` setting; ATI's converter must bring each back to 16 kHz mono, with what lies above
//! 8 kHz removed. One test per binary: it points HOME at a directory whose `.asoundrc` defines
//! the devices.

use std::io::Write;
use std::time::Duration;

use ati_audio::source::{Capture, DeviceFormat, input_devices};

/// Three tones the models' band keeps, under a slow envelope (so that a shift in time shows).
fn kept(t: f64) -> f64 {
    let env = 0.5 + 0.5 * (2.0 * std::f64::consts::PI * 0.7 * t).sin();
    env * (0.3 * (2.0 * std::f64::consts::PI * 440.0 * t).sin()
        + 0.2 * (2.0 * std::f64::consts::PI * 1230.0 * t).sin()
        + 0.1 * (2.0 * std::f64::consts::PI * 3100.0 * t).sin())
}

/// A tone above 16 kHz audio's Nyquist: the converter must remove it, not fold it down.
fn removed(t: f64) -> f64 {
    0.2 * (2.0 * std::f64::consts::PI * 9_000.0 * t).sin()
}

#[test]
fn any_rate_channel_count_and_format_comes_out_as_16_khz_mono() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seconds = 1.5;
    let configs = [(48_000u32, 2u16, "f32"), (44_100, 2, "i16"), (44_100, 1, "f32"), (48_000, 1, "i16")];
    let mut rc = String::from("pcm.!default { type hw card 99 }\n");
    for (rate, channels, format) in configs {
        let name = format!("cap{rate}{format}x{channels}");
        let raw = dir.path().join(format!("{name}.raw"));
        let mut f = std::io::BufWriter::new(std::fs::File::create(&raw).expect("raw file"));
        for i in 0..(seconds * f64::from(rate)) as usize {
            let v = kept(i as f64 / f64::from(rate)) + removed(i as f64 / f64::from(rate));
            for _ in 0..channels {
                match format {
                    "f32" => f.write_all(&(v as f32).to_le_bytes()),
                    _ => f.write_all(&((v * 32767.0).round() as i16).to_le_bytes()),
                }
                .expect("write");
            }
        }
        drop(f);
        rc.push_str(&format!(
            "pcm.{name} {{ type file slave.pcm \"null\" file \"/dev/null\" infile \"{}\" format \"raw\" hint {{ show \
                on description \"{name}\" }} }}\n",
            raw.display()
        ));
    }
    std::fs::write(dir.path().join(".asoundrc"), rc).expect("asoundrc");
    // SAFETY: this binary has a single test, and no other thread is running yet.
    unsafe { std::env::set_var("HOME", dir.path()) };
    let devices = input_devices().expect("devices");

    let n = (seconds * 16_000.0) as usize - 400;
    let want: Vec<f64> = (0..n).map(|i| kept(i as f64 / 16_000.0)).collect();
    for (rate, channels, format) in configs {
        let name = format!("cap{rate}{format}x{channels}");
        let mic = devices.iter().find(|d| d.id.ends_with(&name)).unwrap_or_else(|| panic!("{name} not in {devices:?}"));
        let ask = DeviceFormat { rate: Some(rate), channels: Some(channels), format: Some(format.into()) };
        let mut cap = Capture::open_with(Some(&mic.id), true, &ask).expect("capture opens");
        assert!(cap.device().ends_with(&format!("({rate} Hz, {channels} ch, {format})")), "{}", cap.device());
        let mut got = Vec::new();
        while got.len() < n {
            match cap.next_frame(Duration::from_secs(5)).expect("capture") {
                Some(f) => got.extend_from_slice(&f),
                None => panic!("{name}: timed out after {} samples", got.len()),
            }
        }
        drop(cap);
        // Against the kept tones at 16 kHz, at the same instants: what is left is the 9 kHz
        // tone's residue, the resampler's ripple and 16-bit rounding.
        let err_at = |lag: i64| {
            let (mut e, mut s) = (0.0f64, 0.0f64);
            for i in 200..n as i64 - 200 {
                let d = f64::from(got[i as usize]) / 32768.0 - want[(i + lag) as usize];
                e += d * d;
                s += want[i as usize] * want[i as usize];
            }
            10.0 * (s / e.max(1e-30)).log10()
        };
        let snr = err_at(0);
        assert!(
            snr > 50.0,
            "{name}: {snr:.1} dB signal to error against the 16 kHz tones (the 9 kHz tone alone would be 5 dB; 58 \
                measured)"
        );
    }
}
