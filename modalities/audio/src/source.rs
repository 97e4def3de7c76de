//! Where audio comes from: WAV files (any rate, mixed to mono and resampled to 16 kHz), and live
//! capture through `cpal` from an input device (the default one or one named), delivered as
//! 16-bit 10 ms frames.

use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use dasp::Sample;

use crate::dsp::{FRAME, SAMPLE_RATE};

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("cannot read WAV file {path}: {reason}")]
    Wav { path: String, reason: String },
    #[error("no usable audio input device{}: {reason}", name.as_deref().map(|n| format!(" named `{n}`")).unwrap_or_default())]
    NoDevice { name: Option<String>, reason: String },
    #[error("input device `{device}` cannot capture 16 kHz mono 16-bit audio: {reason}")]
    Config { device: String, reason: String },
    #[error("capture from `{device}` failed: {reason}")]
    Stream { device: String, reason: String },
}

/// Sample rates a WAV file may declare. Outside them a header is more likely corrupt than real, and
/// resampling would cost without bound (1 Hz → 16 kHz multiplies the samples by 16 000; 4 GHz →
/// 16 kHz needs 8 million taps per output sample).
pub const WAV_RATES_HZ: std::ops::RangeInclusive<u32> = 1_000..=384_000;

/// Reads a WAV file as mono `f32` at 16 kHz (channels averaged; other rates resampled with a
/// windowed-sinc low-pass and band-limited interpolation).
pub fn load_wav(path: &Path) -> Result<Vec<f32>, SourceError> {
    let p = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| SourceError::Wav { path: p.clone(), reason: e.to_string() })?;
    decode_wav(std::io::BufReader::new(file), &p)
}

/// [`load_wav`] on any reader; `name` is what errors call it. A rate outside [`WAV_RATES_HZ`] or a
/// sample that is not finite (a float WAV may hold NaN) is refused, naming it; float samples past
/// full scale are clipped to ±1.
pub fn decode_wav<R: std::io::Read>(reader: R, name: &str) -> Result<Vec<f32>, SourceError> {
    let bad = |reason: String| SourceError::Wav { path: name.to_string(), reason };
    let err = |e: hound::Error| bad(e.to_string());
    let mut r = hound::WavReader::new(reader).map_err(err)?;
    let spec = r.spec();
    if spec.channels == 0 {
        return Err(bad("no channels".into()));
    }
    if !WAV_RATES_HZ.contains(&spec.sample_rate) {
        return Err(bad(format!("sample rate {} Hz is outside {}–{} Hz", spec.sample_rate, WAV_RATES_HZ.start(), WAV_RATES_HZ.end())));
    }
    let interleaved: Vec<f32> = match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Float, 32) => r.samples::<f32>().collect::<Result<_, _>>().map_err(err)?,
        (hound::SampleFormat::Int, 16) => r.samples::<i16>().map(|s| s.map(|v| v.to_sample::<f32>())).collect::<Result<_, _>>().map_err(err)?,
        (hound::SampleFormat::Int, 8) => r.samples::<i8>().map(|s| s.map(|v| v.to_sample::<f32>())).collect::<Result<_, _>>().map_err(err)?,
        (hound::SampleFormat::Int, b @ (24 | 32)) => {
            let scale = 1.0 / (1u64 << (b - 1)) as f32;
            r.samples::<i32>().map(|s| s.map(|v| v as f32 * scale)).collect::<Result<_, _>>().map_err(err)?
        }
        (f, b) => return Err(bad(format!("unsupported sample format {f:?} with {b} bits"))),
    };
    if let Some(i) = interleaved.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!("sample {i} is not finite ({})", interleaved[i])));
    }
    // Float samples past full scale are clipped to it, as the 16-bit frames downstream would be
    // (near f32::MAX, the channel mix or the resampler's sum would overflow to infinity).
    let interleaved: Vec<f32> = interleaved.into_iter().map(|v| v.clamp(-1.0, 1.0)).collect();
    let ch = usize::from(spec.channels);
    let mono: Vec<f32> = interleaved.chunks(ch).map(|f| f.iter().sum::<f32>() / ch as f32).collect();
    Ok(resample(&mono, spec.sample_rate, SAMPLE_RATE))
}

/// Band-limited resampling by windowed-sinc interpolation (cut-off at the lower Nyquist, 32
/// zero crossings, Blackman window).
pub fn resample(x: &[f32], from_hz: u32, to_hz: u32) -> Vec<f32> {
    if from_hz == to_hz || x.is_empty() {
        return x.to_vec();
    }
    let ratio = f64::from(to_hz) / f64::from(from_hz);
    let cutoff = ratio.min(1.0) * 0.95;
    let half = (32.0 / cutoff).ceil() as i64;
    let n_out = (x.len() as f64 * ratio).floor() as usize;
    (0..n_out)
        .map(|j| {
            let t = j as f64 / ratio;
            let centre = t.floor() as i64;
            let mut acc = 0.0f64;
            for i in (centre - half + 1)..=(centre + half) {
                if i < 0 || i as usize >= x.len() {
                    continue;
                }
                let d = t - i as f64;
                let w = d / half as f64;
                if w.abs() >= 1.0 {
                    continue;
                }
                let blackman = 0.42 + 0.5 * (std::f64::consts::PI * w).cos() + 0.08 * (2.0 * std::f64::consts::PI * w).cos();
                let arg = std::f64::consts::PI * d * cutoff;
                let sinc = if arg.abs() < 1e-9 { 1.0 } else { arg.sin() / arg };
                acc += f64::from(x[i as usize]) * cutoff * sinc * blackman;
            }
            acc as f32
        })
        .collect()
}

/// An input device the host lists: its id (e.g. ALSA's PCM name) and its description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputDevice {
    pub id: String,
    pub name: String,
}

/// The input devices the default host lists.
pub fn input_devices() -> Result<Vec<InputDevice>, SourceError> {
    let host = cpal::default_host();
    let devices = host.input_devices().map_err(|e| SourceError::NoDevice { name: None, reason: e.to_string() })?;
    Ok(devices.map(|d| InputDevice { id: d.id().map(|i| i.to_string()).unwrap_or_default(), name: d.to_string() }).collect())
}

/// Live capture through `cpal`: 16 kHz, mono, 16-bit, handed over in 10 ms frames. The stream
/// lives on its own thread (cpal streams are not `Send` on every host).
pub struct Capture {
    device: String,
    rx: mpsc::Receiver<Result<Vec<i16>, String>>,
    /// Chunks the device delivered while the queue to the reader was full.
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    pending: Vec<i16>,
    stop: Option<mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Capture {
    /// Opens `name` (a device's id or description as [`input_devices`] lists them), or the default
    /// input device. Chunks the reader has not taken queue up to a bound (a few seconds of
    /// audio); beyond it they are dropped and counted, so a stalled reader never grows memory.
    pub fn open(name: Option<&str>) -> Result<Self, SourceError> {
        Self::open_with(name, false)
    }

    /// As [`Capture::open`]; with `block`, a full queue makes the device's thread wait instead of
    /// dropping: for a source that is not paced by a clock (an ALSA `file` PCM delivers a whole
    /// file at once), never for a real microphone (it would overrun).
    pub fn open_with(name: Option<&str>, block: bool) -> Result<Self, SourceError> {
        let (ready_tx, ready_rx) = mpsc::channel::<Result<String, SourceError>>();
        let (tx, rx) = mpsc::sync_channel(if block { 4 } else { 1024 });
        let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let counter = dropped.clone();
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let want = name.map(str::to_string);
        let thread = std::thread::Builder::new()
            .name("ati-capture".into())
            .spawn(move || {
                let stream = match start(want.as_deref(), tx, block, counter) {
                    Ok((device, s)) => {
                        let _ = ready_tx.send(Ok(device));
                        s
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let _ = stop_rx.recv();
                drop(stream);
            })
            .map_err(|e| SourceError::NoDevice { name: name.map(str::to_string), reason: format!("cannot start the capture thread: {e}") })?;
        let device = ready_rx.recv().map_err(|_| SourceError::NoDevice { name: name.map(str::to_string), reason: "the capture thread ended".into() })??;
        Ok(Self { device, rx, dropped, pending: Vec::new(), stop: Some(stop_tx), thread: Some(thread) })
    }

    /// Chunks dropped because the reader fell a whole queue behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }

    pub fn device(&self) -> &str {
        &self.device
    }

    /// The next 10 ms frame, waiting up to `timeout` for the device; `Ok(None)` on timeout.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Option<[i16; FRAME]>, SourceError> {
        let deadline = std::time::Instant::now() + timeout;
        while self.pending.len() < FRAME {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.rx.recv_timeout(left) {
                Ok(Ok(chunk)) => self.pending.extend(chunk),
                Ok(Err(reason)) => return Err(SourceError::Stream { device: self.device.clone(), reason }),
                Err(mpsc::RecvTimeoutError::Timeout) => return Ok(None),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(SourceError::Stream { device: self.device.clone(), reason: "the stream ended".into() });
                }
            }
        }
        let mut f = [0i16; FRAME];
        f.copy_from_slice(&self.pending[..FRAME]);
        self.pending.drain(..FRAME);
        Ok(Some(f))
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        // Close the queue first: a device thread blocked on a full queue wakes with an error
        // instead of holding up the stream's teardown.
        let (_, closed) = mpsc::sync_channel(0);
        drop(std::mem::replace(&mut self.rx, closed));
        self.stop.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn start(
    name: Option<&str>,
    tx: mpsc::SyncSender<Result<Vec<i16>, String>>,
    block: bool,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
) -> Result<(String, cpal::Stream), SourceError> {
    let host = cpal::default_host();
    let no = |reason: String| SourceError::NoDevice { name: name.map(str::to_string), reason };
    let device = match name {
        None => host.default_input_device().ok_or_else(|| no("the host has no default input device".into()))?,
        Some(n) => host
            .input_devices()
            .map_err(|e| no(e.to_string()))?
            .find(|d| d.to_string() == n || d.id().is_ok_and(|i| i.to_string() == n))
            .ok_or_else(|| no("not among the host's input devices".into()))?,
    };
    let label = device.to_string();
    // Probing the device's configurations is what fails on a machine without a sound card.
    device.supported_input_configs().map_err(|e| no(format!("`{label}`: {e}")))?;
    let config = cpal::StreamConfig { channels: 1, sample_rate: SAMPLE_RATE, buffer_size: cpal::BufferSize::Default };
    let err_tx = tx.clone();
    let stream = device
        .build_input_stream(
            config,
            move |data: &[i16], _: &cpal::InputCallbackInfo| {
                if block {
                    let _ = tx.send(Ok(data.to_vec()));
                } else if let Err(mpsc::TrySendError::Full(_)) = tx.try_send(Ok(data.to_vec())) {
                    dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            },
            move |e: cpal::Error| {
                let _ = err_tx.try_send(Err(e.to_string()));
            },
            Some(Duration::from_secs(2)),
        )
        .map_err(|e| SourceError::Config { device: label.clone(), reason: e.to_string() })?;
    stream.play().map_err(|e| SourceError::Stream { device: label.clone(), reason: e.to_string() })?;
    Ok((label, stream))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_keeps_a_tone_and_its_level() {
        let x: Vec<f32> = (0..48_000).map(|i| 0.5 * (2.0 * std::f32::consts::PI * 1000.0 * i as f32 / 48_000.0).sin()).collect();
        let y = resample(&x, 48_000, 16_000);
        assert_eq!(y.len(), 16_000);
        let r = crate::dsp::rms(&y[1000..15_000]);
        assert!((r - 0.5 / 2f32.sqrt()).abs() < 0.01, "rms {r}");
        // Above the new Nyquist: removed, not aliased.
        let hi: Vec<f32> = (0..48_000).map(|i| 0.5 * (2.0 * std::f32::consts::PI * 11_000.0 * i as f32 / 48_000.0).sin()).collect();
        assert!(crate::dsp::rms(&resample(&hi, 48_000, 16_000)[1000..15_000]) < 0.01);
    }

    #[test]
    fn a_missing_wav_names_the_file() {
        let e = load_wav(Path::new("/nonexistent/x.wav")).unwrap_err().to_string();
        assert!(e.starts_with("cannot read WAV file /nonexistent/x.wav:"), "{e}");
    }
}

#[cfg(test)]
mod wav_tests {
    use super::*;

    fn wav(rate: u32, samples: &[f32]) -> Vec<u8> {
        let mut out = Vec::new();
        let spec = hound::WavSpec { channels: 1, sample_rate: rate, bits_per_sample: 32, sample_format: hound::SampleFormat::Float };
        let mut w = hound::WavWriter::new(std::io::Cursor::new(&mut out), spec).unwrap();
        for s in samples {
            w.write_sample(*s).unwrap();
        }
        w.finalize().unwrap();
        out
    }

    #[test]
    fn a_wav_in_memory_decodes_and_bad_ones_are_named() {
        let ok = decode_wav(std::io::Cursor::new(wav(16_000, &[0.25; 160])), "a.wav").unwrap();
        assert_eq!(ok.len(), 160);
        let e = decode_wav(std::io::Cursor::new(wav(1, &[0.25; 16])), "slow.wav").unwrap_err().to_string();
        assert!(e.contains("slow.wav") && e.contains("sample rate 1 Hz is outside 1000–384000 Hz"), "{e}");
        let e = decode_wav(std::io::Cursor::new(wav(16_000, &[0.1, f32::NAN])), "nan.wav").unwrap_err().to_string();
        assert!(e.contains("nan.wav") && e.contains("sample 1 is not finite"), "{e}");
        // Found by the fuzzer: finite samples near f32::MAX resampled to infinity.
        let loud = decode_wav(std::io::Cursor::new(wav(44_100, &[f32::MAX; 64])), "loud.wav").unwrap();
        assert!(loud.iter().all(|v| v.is_finite() && v.abs() <= 1.2), "{:?}", &loud[..4]);
        let e = load_wav(std::path::Path::new("/nonexistent/x.wav")).unwrap_err().to_string();
        assert!(e.starts_with("cannot read WAV file /nonexistent/x.wav:"), "{e}");
    }
}
