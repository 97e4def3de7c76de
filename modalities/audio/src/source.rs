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
    #[error("no usable audio input device{}: {reason}", name.as_deref().map(|n| format!(" named \
        `{n}`")).unwrap_or_default())]
    NoDevice { name: Option<String>, reason: String },
    #[error("input device `{device}`: no configuration capture can use: {reason}")]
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
        return Err(bad(format!(
            "sample rate {} Hz is outside {}–{} Hz",
            spec.sample_rate,
            WAV_RATES_HZ.start(),
            WAV_RATES_HZ.end()
        )));
    }
    let interleaved: Vec<f32> = match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Float, 32) => r.samples::<f32>().collect::<Result<_, _>>().map_err(err)?,
        (hound::SampleFormat::Int, 16) => {
            r.samples::<i16>().map(|s| s.map(|v| v.to_sample::<f32>())).collect::<Result<_, _>>().map_err(err)?
        }
        (hound::SampleFormat::Int, 8) => {
            r.samples::<i8>().map(|s| s.map(|v| v.to_sample::<f32>())).collect::<Result<_, _>>().map_err(err)?
        }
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
    let mut c = ToMono16k::new(spec.sample_rate, spec.channels).map_err(bad)?;
    let mut out = Vec::new();
    // A trailing partial frame (a truncated file) is left out, as before.
    let whole = interleaved.len() / usize::from(spec.channels) * usize::from(spec.channels);
    c.push(&interleaved[..whole], &mut out);
    c.finish(&mut out);
    Ok(out)
}

/// Any rate and channel count to the models' 16 kHz mono, as a stream: channels averaged, then
/// rubato's band-limited sinc resampler (its delay trimmed, so output sample 0 is input sample 0).
/// One converter serves live capture (fed as the device delivers) and WAV files (fed whole).
pub struct ToMono16k {
    channels: usize,
    ratio: f64,
    resampler: Option<rubato::Async<f32>>,
    pending: Vec<f32>,
    out: Vec<f32>,
    to_trim: usize,
    taken: u64,
    given: u64,
}

/// Input frames per resampler call: 10 ms at 48 kHz.
const CHUNK: usize = 480;
/// The sinc filter's length, input frames (a multiple of 8).
const SINC_LEN: usize = 128;

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 { a } else { gcd(b, a % b) }
}

impl ToMono16k {
    pub fn new(rate_hz: u32, channels: u16) -> Result<Self, String> {
        if channels == 0 || rate_hz == 0 {
            return Err(format!("{rate_hz} Hz with {channels} channels"));
        }
        let ratio = f64::from(SAMPLE_RATE) / f64::from(rate_hz);
        let resampler = if rate_hz == SAMPLE_RATE {
            None
        } else {
            let params = rubato::SincInterpolationParameters::new(SINC_LEN, rubato::WindowFunction::BlackmanHarris2);
            Some(
                rubato::Async::<f32>::new_sinc(ratio, 1.0, &params, CHUNK, 1, rubato::FixedAsync::Input)
                    .map_err(|e| e.to_string())?,
            )
        };
        // The filter delays by half its length, SINC_LEN / 2 input frames: a fraction of an output
        // frame unless the input is padded to a whole number of them (2 frames at 48 kHz, 377 at
        // 44.1 kHz), so that trimming whole output frames leaves output frame i at input time
        // i / 16 kHz. Rates whose padding would exceed 50 ms keep the fraction.
        let (mut pending, mut to_trim) = (Vec::new(), 0);
        if resampler.is_some() {
            let g = gcd(SAMPLE_RATE, rate_hz);
            let (p, q) = ((SAMPLE_RATE / g) as usize, (rate_hz / g) as usize);
            let half = SINC_LEN / 2;
            let pad = (q - half % q) % q;
            let pad = if pad <= rate_hz as usize / 20 { pad } else { 0 };
            pending = vec![0.0; pad];
            // rubato's first output frame is one frame after its filter's centre: trim one fewer.
            to_trim = ((half + pad) * p / q).saturating_sub(1);
        }
        Ok(Self {
            channels: usize::from(channels),
            ratio,
            resampler,
            pending,
            out: Vec::new(),
            to_trim,
            taken: 0,
            given: 0,
        })
    }

    /// Interleaved samples (whole frames); appends what is ready at 16 kHz mono to `out`.
    pub fn push(&mut self, interleaved: &[f32], out: &mut Vec<f32>) {
        let ch = self.channels;
        let before = out.len();
        if self.resampler.is_none() {
            out.extend(interleaved.chunks_exact(ch).map(|f| f.iter().sum::<f32>() / ch as f32));
        } else {
            self.pending.extend(interleaved.chunks_exact(ch).map(|f| f.iter().sum::<f32>() / ch as f32));
            self.run(out, None);
        }
        self.taken += (interleaved.len() / ch) as u64;
        self.given += (out.len() - before) as u64;
    }

    /// The end of the input: flushes what the resampler holds, so that `n` input frames gave
    /// ⌊n · 16000 / rate⌋ output samples in all.
    pub fn finish(&mut self, out: &mut Vec<f32>) {
        let want = (self.taken as f64 * self.ratio).floor() as u64;
        let mut guard = 0;
        while self.resampler.is_some() && self.given < want && guard < 64 {
            let before = out.len();
            let partial = self.pending.len().min(CHUNK);
            self.pending.resize(CHUNK, 0.0);
            self.run(out, Some(partial));
            self.given += (out.len() - before) as u64;
            guard += 1;
        }
        if self.given > want {
            out.truncate(out.len() - (self.given - want) as usize);
            self.given = want;
        }
    }

    fn run(&mut self, out: &mut Vec<f32>, partial: Option<usize>) {
        use rubato::Resampler as _;
        use rubato::audioadapter_buffers::direct::InterleavedSlice;
        let Some(r) = self.resampler.as_mut() else { return };
        loop {
            let need = r.input_frames_next();
            if self.pending.len() < need {
                return;
            }
            let max = r.output_frames_max();
            self.out.resize(max, 0.0);
            let (Ok(input), Ok(mut output)) = (
                InterleavedSlice::new(&self.pending[..need], 1, need),
                InterleavedSlice::new_mut(&mut self.out[..], 1, max),
            ) else {
                return;
            };
            let indexing = partial.map(|n| rubato::Indexing {
                input_offset: 0,
                output_offset: 0,
                active_channels_mask: None,
                partial_len: Some(n),
            });
            let Ok((n_in, n_out)) = r.process_into_buffer(&input, &mut output, indexing.as_ref()) else { return };
            self.pending.drain(..n_in.min(self.pending.len()));
            let trim = self.to_trim.min(n_out);
            self.to_trim -= trim;
            out.extend_from_slice(&self.out[trim..n_out]);
            if partial.is_some() {
                return;
            }
        }
    }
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
    Ok(devices
        .map(|d| InputDevice { id: d.id().map(|i| i.to_string()).unwrap_or_default(), name: d.to_string() })
        .collect())
}

/// One configuration range a device supports (`atid audio devices` prints them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SupportedConfig {
    pub channels: u16,
    pub min_hz: u32,
    pub max_hz: u32,
    /// cpal's name of the sample format (`i16`, `f32`, …).
    pub format: String,
}

impl From<&cpal::SupportedStreamConfigRange> for SupportedConfig {
    fn from(c: &cpal::SupportedStreamConfigRange) -> Self {
        Self {
            channels: c.channels(),
            min_hz: c.min_sample_rate(),
            max_hz: c.max_sample_rate(),
            format: c.sample_format().to_string(),
        }
    }
}

/// What the default host offers for capture.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub host: String,
    pub default: Option<String>,
    /// Each input device with the configurations it supports, or why they could not be listed.
    pub devices: Vec<(InputDevice, Result<Vec<SupportedConfig>, String>)>,
}

/// The default host's name, its default input device, and each input device's configurations.
pub fn describe_inputs() -> Result<Inputs, SourceError> {
    let host = cpal::default_host();
    let default = host.default_input_device().map(|d| d.to_string());
    let devices = host.input_devices().map_err(|e| SourceError::NoDevice { name: None, reason: e.to_string() })?;
    let mut out = Vec::new();
    for d in devices {
        let dev = InputDevice { id: d.id().map(|i| i.to_string()).unwrap_or_default(), name: d.to_string() };
        let configs = d
            .supported_input_configs()
            .map_err(|e| e.to_string())
            .map(|cs| cs.map(|c| SupportedConfig::from(&c)).collect());
        out.push((dev, configs));
    }
    Ok(Inputs { host: host.id().name().to_string(), default, devices: out })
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
        Self::open_with(name, false, &DeviceFormat::default())
    }

    /// As [`Capture::open`]; with `block`, a full queue makes the device's thread wait instead of
    /// dropping: for a source that is not paced by a clock (an ALSA `file` PCM delivers a whole
    /// file at once), never for a real microphone (it would overrun).
    /// `want` narrows the device configuration asked for.
    pub fn open_with(name: Option<&str>, block: bool, want: &DeviceFormat) -> Result<Self, SourceError> {
        let (ready_tx, ready_rx) = mpsc::channel::<Result<String, SourceError>>();
        let (tx, rx) = mpsc::sync_channel(if block { 4 } else { 1024 });
        let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let counter = dropped.clone();
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let want_name = name.map(str::to_string);
        let want = want.clone();
        let thread = std::thread::Builder::new()
            .name("ati-capture".into())
            .spawn(move || {
                let stream = match start(want_name.as_deref(), &want, tx, block, counter) {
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
            .map_err(|e| SourceError::NoDevice {
                name: name.map(str::to_string),
                reason: format!("cannot start the capture thread: {e}"),
            })?;
        let device = ready_rx.recv().map_err(|_| SourceError::NoDevice {
            name: name.map(str::to_string),
            reason: "the capture thread ended".into(),
        })??;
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

/// What to ask a device for where its default choice will not do; each field left `None` is
/// chosen by [`choose_config`].
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceFormat {
    pub rate: Option<u32>,
    pub channels: Option<u16>,
    /// `i16`, `f32`, `i32` or `u16`.
    pub format: Option<String>,
}

/// Sample formats capture takes, best first (cpal's names).
const FORMATS: [cpal::SampleFormat; 4] =
    [cpal::SampleFormat::I16, cpal::SampleFormat::F32, cpal::SampleFormat::I32, cpal::SampleFormat::U16];

/// The configuration to ask a device for, from what it offers: 16 kHz if it has it (no
/// resampling), else 48 kHz, 44.1 kHz or the nearest rate it has; the fewest channels; a format
/// of [`FORMATS`], the earlier the better.
pub fn choose_config(offered: &[SupportedConfig], want: &DeviceFormat) -> Option<(u16, u32, cpal::SampleFormat)> {
    // (rate rank, channels, format rank) orders the candidates.
    type Rank = (u8, u16, usize);
    let mut best: Option<(Rank, (u16, u32, cpal::SampleFormat))> = None;
    for c in offered {
        let Some(fi) = FORMATS.iter().position(|f| f.to_string() == c.format) else { continue };
        if c.channels == 0 || c.min_hz > c.max_hz {
            continue;
        }
        if want.channels.is_some_and(|n| n != c.channels) || want.format.as_ref().is_some_and(|f| *f != c.format) {
            continue;
        }
        let (rate, rank) = match want.rate {
            Some(r) if (c.min_hz..=c.max_hz).contains(&r) => (r, 0u8),
            Some(_) => continue,
            None => [(SAMPLE_RATE, 0u8), (48_000, 1), (44_100, 2)]
                .into_iter()
                .find(|(r, _)| (c.min_hz..=c.max_hz).contains(r))
                .unwrap_or_else(|| (SAMPLE_RATE.clamp(c.min_hz, c.max_hz), 3)),
        };
        let key = (rank, c.channels, fi);
        if best.as_ref().is_none_or(|(k, _)| key < *k) {
            best = Some((key, (c.channels, rate, FORMATS[fi])));
        }
    }
    best.map(|(_, v)| v)
}

fn start(
    name: Option<&str>,
    want: &DeviceFormat,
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
            .ok_or_else(|| no("not among the host's input devices (`atid audio devices` lists them)".into()))?,
    };
    let label = device.to_string();
    // Probing the device's configurations is what fails on a machine without a sound card.
    let offered: Vec<SupportedConfig> = device
        .supported_input_configs()
        .map_err(|e| no(format!("`{label}`: {e}")))?
        .map(|c| SupportedConfig::from(&c))
        .collect();
    let (channels, rate, format) = choose_config(&offered, want).ok_or_else(|| SourceError::Config {
        device: label.clone(),
        reason: format!(
            "it offers {}; capture takes {}{}",
            offered
                .iter()
                .map(|c| format!("{} ch {}-{} Hz {}", c.channels, c.min_hz, c.max_hz, c.format))
                .collect::<Vec<_>>()
                .join(", "),
            FORMATS.map(|f| f.to_string()).join(", "),
            if *want == DeviceFormat::default() { String::new() } else { format!(" and the source asks for {want:?}") }
        ),
    })?;
    let config = cpal::StreamConfig { channels, sample_rate: rate, buffer_size: cpal::BufferSize::Default };
    let conv =
        ToMono16k::new(rate, channels).map_err(|reason| SourceError::Config { device: label.clone(), reason })?;
    let sink = Sink { tx, block, dropped, conv, mono: Vec::new(), scratch: Vec::new() };
    let stream = match format {
        cpal::SampleFormat::I16 => build::<i16>(&device, &config, sink),
        cpal::SampleFormat::F32 => build::<f32>(&device, &config, sink),
        cpal::SampleFormat::I32 => build::<i32>(&device, &config, sink),
        _ => build::<u16>(&device, &config, sink),
    }
    .map_err(|e| SourceError::Config { device: label.clone(), reason: e.to_string() })?;
    stream.play().map_err(|e| SourceError::Stream { device: label.clone(), reason: e.to_string() })?;
    Ok((format!("{label} ({rate} Hz, {channels} ch, {format})"), stream))
}

/// The device callback's end: to 16 kHz mono 16-bit, then to the reader's queue.
struct Sink {
    tx: mpsc::SyncSender<Result<Vec<i16>, String>>,
    block: bool,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    conv: ToMono16k,
    mono: Vec<f32>,
    scratch: Vec<f32>,
}

impl Sink {
    fn take(&mut self, data: impl Iterator<Item = f32>) {
        self.scratch.clear();
        self.scratch.extend(data);
        self.mono.clear();
        self.conv.push(&self.scratch, &mut self.mono);
        if self.mono.is_empty() {
            return;
        }
        let chunk: Vec<i16> = self.mono.iter().map(|v| v.clamp(-1.0, 1.0).to_sample::<i16>()).collect();
        if self.block {
            let _ = self.tx.send(Ok(chunk));
        } else if let Err(mpsc::TrySendError::Full(_)) = self.tx.try_send(Ok(chunk)) {
            self.dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

fn build<T>(device: &cpal::Device, config: &cpal::StreamConfig, mut sink: Sink) -> Result<cpal::Stream, cpal::Error>
where
    T: cpal::SizedSample + dasp::Sample,
    f32: dasp::sample::FromSample<T>,
{
    let err_tx = sink.tx.clone();
    device.build_input_stream(
        *config,
        move |data: &[T], _: &cpal::InputCallbackInfo| sink.take(data.iter().map(|v| v.to_sample::<f32>())),
        move |e: cpal::Error| {
            let _ = err_tx.try_send(Err(e.to_string()));
        },
        Some(Duration::from_secs(2)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A whole mono clip at `from_hz` to 16 kHz ([`ToMono16k`] on one channel).
    fn resample(x: &[f32], from_hz: u32) -> Vec<f32> {
        let Ok(mut c) = ToMono16k::new(from_hz, 1) else { return Vec::new() };
        let mut out = Vec::with_capacity((x.len() as f64 * c.ratio) as usize + 1);
        c.push(x, &mut out);
        c.finish(&mut out);
        out
    }

    #[test]
    fn resampling_keeps_a_tone_and_its_level() {
        let x: Vec<f32> =
            (0..48_000).map(|i| 0.5 * (2.0 * std::f32::consts::PI * 1000.0 * i as f32 / 48_000.0).sin()).collect();
        let y = resample(&x, 48_000);
        assert_eq!(y.len(), 16_000);
        let r = crate::dsp::rms(&y[1000..15_000]);
        assert!((r - 0.5 / 2f32.sqrt()).abs() < 0.01, "rms {r}");
        // Above the new Nyquist: removed, not aliased.
        let hi: Vec<f32> =
            (0..48_000).map(|i| 0.5 * (2.0 * std::f32::consts::PI * 11_000.0 * i as f32 / 48_000.0).sin()).collect();
        assert!(crate::dsp::rms(&resample(&hi, 48_000)[1000..15_000]) < 0.01);
    }

    fn tone(hz: f32, rate: u32, n: usize, channels: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|i| {
                std::iter::repeat_n(0.5 * (2.0 * std::f32::consts::PI * hz * i as f32 / rate as f32).sin(), channels)
            })
            .collect()
    }

    #[test]
    fn the_converter_keeps_time_and_streams_like_a_whole_clip() {
        for (rate, ch) in [(48_000, 2usize), (44_100, 1), (44_100, 2), (22_050, 1), (16_000, 2)] {
            let x = tone(440.0, rate, rate as usize, ch);
            let mut c = ToMono16k::new(rate, ch as u16).unwrap();
            let mut whole = Vec::new();
            c.push(&x, &mut whole);
            c.finish(&mut whole);
            assert_eq!(whole.len(), 16_000, "{rate} Hz x{ch}");
            // Output sample i is input time i/16 kHz: the resampler's delay is trimmed exactly.
            let want = tone(440.0, 16_000, 16_000, 1);
            let err_at = |lag: i64| {
                let d: Vec<f32> = (500..15_500).map(|i| whole[i as usize] - want[(i + lag) as usize]).collect();
                crate::dsp::rms(&d)
            };
            let (e, early, late) = (err_at(0), err_at(-1), err_at(1));
            assert!(
                e < 1e-3 && early > 10.0 * e && late > 10.0 * e,
                "{rate} Hz x{ch}: rms error {e} at lag 0, {early} / {late} at -1 / +1"
            );
            // Fed in uneven pieces, as a device delivers, it gives the same samples.
            let mut c = ToMono16k::new(rate, ch as u16).unwrap();
            let mut streamed = Vec::new();
            let mut at = 0;
            for (i, n) in [7usize, 480, 1, 1024, 333].iter().cycle().enumerate() {
                if at >= x.len() || i > 100_000 {
                    break;
                }
                let end = (at + n * ch).min(x.len());
                c.push(&x[at..end], &mut streamed);
                at = end;
            }
            c.finish(&mut streamed);
            assert_eq!(streamed.len(), whole.len());
            let diff = streamed.iter().zip(&whole).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(diff < 1e-5, "{rate} Hz x{ch}: streamed and whole differ by {diff}");
        }
    }

    #[test]
    fn capture_takes_the_device_config_that_needs_least_conversion() {
        let c = |channels, min_hz, max_hz, format: &str| SupportedConfig {
            channels,
            min_hz,
            max_hz,
            format: format.into(),
        };
        use cpal::SampleFormat::{F32, I16, I32};
        let any = DeviceFormat::default();
        // A USB microphone that offers 48 kHz stereo only, in f32 and i16: 48 kHz, i16.
        assert_eq!(
            choose_config(&[c(2, 48_000, 48_000, "f32"), c(2, 48_000, 48_000, "i16")], &any),
            Some((2, 48_000, I16))
        );
        // A codec with a range that includes 16 kHz, mono and stereo: 16 kHz mono, no resampling.
        assert_eq!(
            choose_config(&[c(2, 8_000, 96_000, "i32"), c(1, 8_000, 96_000, "i32")], &any),
            Some((1, 16_000, I32))
        );
        // 44.1 kHz only, f32.
        assert_eq!(choose_config(&[c(1, 44_100, 44_100, "f32")], &any), Some((1, 44_100, F32)));
        // A range without the usual rates: the nearest to 16 kHz.
        assert_eq!(choose_config(&[c(1, 22_000, 30_000, "i16")], &any), Some((1, 22_000, I16)));
        // Formats capture cannot take: none.
        assert_eq!(choose_config(&[c(1, 16_000, 16_000, "u8"), c(0, 16_000, 16_000, "i16")], &any), None);
        // What the source asks for narrows the choice; what the device lacks is none.
        let plug = [c(1, 4_000, 192_000, "i16"), c(2, 4_000, 192_000, "i16"), c(2, 4_000, 192_000, "f32")];
        let want = DeviceFormat { rate: Some(48_000), channels: Some(2), format: Some("f32".into()) };
        assert_eq!(choose_config(&plug, &want), Some((2, 48_000, F32)));
        assert_eq!(
            choose_config(&plug, &DeviceFormat { rate: Some(44_100), ..DeviceFormat::default() }),
            Some((1, 44_100, I16))
        );
        assert_eq!(choose_config(&plug, &DeviceFormat { rate: Some(400_000), ..DeviceFormat::default() }), None);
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
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: rate,
            bits_per_sample: 32,
            sample_format: hound::SampleFormat::Float,
        };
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
