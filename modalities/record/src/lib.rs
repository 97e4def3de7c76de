//! # ati-record — a modality's raw inputs, tick by tick
//!
//! `atid serve --record DIR` writes one file per recorded modality, `DIR/NAME.atirec`, in the
//! format of `proto/ati/record/v1/record.proto`:
//!
//! ```text
//!  "ATIREC1\n" │ len u32 LE │ crc32 u32 LE │ Header │ len │ crc │ Tick │ len │ crc │ Tick │ …
//! ```
//!
//! A [`Writer`] appends [`RawTick`]s as the loop produces them; a [`Reader`] gives them back in
//! order, and [`check`] reads a whole file first, so that a replay refuses a truncated or corrupt
//! recording — naming the file and the byte offset of the first bad record — before anything runs
//! or is stored. Frames are stored as captured (no compression: a 320×240 RGB frame is 230 kB).

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;
use std::time::Duration;

use ati_core::Timestamp;
use ati_proto::record::v1 as pb;
use ati_runtime::{AudioTruth, BackendError, RawInput, RawStatus, RawTick};
use prost::Message;

/// The file's first 8 bytes.
pub const MAGIC: &[u8; 8] = b"ATIREC1\n";
/// The format version in the header.
pub const VERSION: u32 = 1;
/// The largest record accepted (a 4K RGB frame is 25 MB).
pub const MAX_RECORD: usize = 64 << 20;

/// What a recording holds and how to replay it.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub modality: String,
    /// The backend kind that produced the inputs.
    pub source_kind: String,
    /// The backend kind that replays them.
    pub replay_kind: String,
    pub period: Duration,
    pub ticks_per_episode: u64,
    pub signals: Vec<String>,
    pub knobs: Vec<String>,
    pub atid_version: String,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file} at byte {offset}: {reason}")]
    Corrupt { file: String, offset: u64, reason: String },
}

fn io(file: &str) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io { file: file.to_string(), source }
}

/// Appends ticks to a new recording.
pub struct Writer {
    file: String,
    out: BufWriter<File>,
    bytes: u64,
    buf: Vec<u8>,
}

impl Writer {
    /// Creates (or replaces) `path` and writes the magic and the header.
    pub fn create(path: &Path, header: &Header) -> Result<Self, RecordError> {
        let file = path.display().to_string();
        let f = File::create(path).map_err(io(&file))?;
        let mut w = Self { file, out: BufWriter::with_capacity(1 << 20, f), bytes: 0, buf: Vec::new() };
        w.out.write_all(MAGIC).map_err(io(&w.file))?;
        w.bytes = MAGIC.len() as u64;
        let h = pb::Header {
            version: VERSION,
            modality: header.modality.clone(),
            source_kind: header.source_kind.clone(),
            replay_kind: header.replay_kind.clone(),
            period_ns: u64::try_from(header.period.as_nanos()).unwrap_or(u64::MAX),
            ticks_per_episode: header.ticks_per_episode,
            signals: header.signals.clone(),
            knobs: header.knobs.clone(),
            atid_version: header.atid_version.clone(),
        };
        w.put(&h)?;
        Ok(w)
    }

    fn put(&mut self, m: &impl Message) -> Result<(), RecordError> {
        self.buf.clear();
        m.encode(&mut self.buf).map_err(|e| RecordError::Corrupt {
            file: self.file.clone(),
            offset: self.bytes,
            reason: e.to_string(),
        })?;
        if self.buf.len() > MAX_RECORD {
            return Err(RecordError::Corrupt {
                file: self.file.clone(),
                offset: self.bytes,
                reason: format!("a record of {} bytes is over the {MAX_RECORD}-byte limit", self.buf.len()),
            });
        }
        let len = self.buf.len() as u32;
        self.out.write_all(&len.to_le_bytes()).map_err(io(&self.file))?;
        self.out.write_all(&crc32fast::hash(&self.buf).to_le_bytes()).map_err(io(&self.file))?;
        self.out.write_all(&self.buf).map_err(io(&self.file))?;
        self.bytes += 8 + u64::from(len);
        Ok(())
    }

    /// Appends one tick.
    pub fn write(&mut self, t: &RawTick) -> Result<(), RecordError> {
        self.put(&to_proto(t))
    }

    /// Flushes and syncs the file; the bytes written.
    pub fn finish(mut self) -> Result<u64, RecordError> {
        self.out.flush().map_err(io(&self.file))?;
        self.out.get_ref().sync_all().map_err(io(&self.file))?;
        Ok(self.bytes)
    }
}

/// Reads a recording's ticks in order, checking each record (from a file, or any reader).
pub struct Reader<R: Read = BufReader<File>> {
    file: String,
    input: R,
    offset: u64,
    header: Header,
    last: Option<u64>,
    buf: Vec<u8>,
}

impl Reader {
    /// Opens `path` and reads its header.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let file = path.display().to_string();
        let f = File::open(path).map_err(io(&file))?;
        Reader::from_reader(&file, BufReader::with_capacity(1 << 20, f))
    }
}

impl<R: Read> Reader<R> {
    /// Reads the header from `input`; `file` names it in errors.
    pub fn from_reader(file: &str, mut input: R) -> Result<Self, RecordError> {
        let file = file.to_string();
        let mut magic = [0u8; 8];
        let n = read_full(&mut input, &mut magic).map_err(io(&file))?;
        if n < magic.len() || &magic != MAGIC {
            return Err(RecordError::Corrupt {
                file,
                offset: 0,
                reason: "not an ATI recording (it does not start with \"ATIREC1\\n\")".into(),
            });
        }
        let mut r =
            Self { file, input, offset: MAGIC.len() as u64, header: empty_header(), last: None, buf: Vec::new() };
        let at = r.offset;
        if !r.record()? {
            return Err(r.corrupt(at, "the header is missing"));
        }
        let h = pb::Header::decode(r.buf.as_slice()).map_err(|e| r.corrupt(at, format!("not a header: {e}")))?;
        if h.version != VERSION {
            return Err(r.corrupt(at, format!("format version {} (this atid reads version {VERSION})", h.version)));
        }
        if h.period_ns == 0 || h.ticks_per_episode == 0 {
            return Err(r.corrupt(at, "the header's period and ticks per episode must be positive"));
        }
        r.header = Header {
            modality: h.modality,
            source_kind: h.source_kind,
            replay_kind: h.replay_kind,
            period: Duration::from_nanos(h.period_ns),
            ticks_per_episode: h.ticks_per_episode,
            signals: h.signals,
            knobs: h.knobs,
            atid_version: h.atid_version,
        };
        Ok(r)
    }

    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The file's name as given.
    pub fn file(&self) -> &str {
        &self.file
    }

    fn corrupt(&self, offset: u64, reason: impl Into<String>) -> RecordError {
        RecordError::Corrupt { file: self.file.clone(), offset, reason: reason.into() }
    }

    /// Reads the next record into `buf`, checked against its length and checksum; false at a
    /// clean end.
    fn record(&mut self) -> Result<bool, RecordError> {
        let at = self.offset;
        let mut head = [0u8; 8];
        let n = read_full(&mut self.input, &mut head).map_err(io(&self.file))?;
        if n == 0 {
            return Ok(false);
        }
        if n < head.len() {
            return Err(self.corrupt(at, format!("truncated: a record's 8-byte prefix has {n} bytes")));
        }
        let len = u32::from_le_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let crc = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
        if len > MAX_RECORD {
            return Err(self.corrupt(at, format!("a record of {len} bytes is over the {MAX_RECORD}-byte limit")));
        }
        // Read what is there, growing as it comes: a short file claiming a large record costs
        // its own size, not the claim.
        self.buf.clear();
        let got = (&mut self.input).take(len as u64).read_to_end(&mut self.buf).map_err(io(&self.file))?;
        if got < len {
            return Err(self.corrupt(at, format!("truncated: a record of {len} bytes has {got}")));
        }
        if crc32fast::hash(&self.buf) != crc {
            return Err(self.corrupt(at, "checksum mismatch: the record is corrupt"));
        }
        self.offset += 8 + len as u64;
        Ok(true)
    }

    /// The next tick; `None` at the end of the file.
    pub fn next_tick(&mut self) -> Result<Option<RawTick>, RecordError> {
        let at = self.offset;
        if !self.record()? {
            return Ok(None);
        }
        let t = pb::Tick::decode(self.buf.as_slice()).map_err(|e| self.corrupt(at, format!("not a tick: {e}")))?;
        let t = from_proto(t, &self.header).map_err(|r| self.corrupt(at, r))?;
        if self.last.is_some_and(|l| t.tick <= l) {
            return Err(self.corrupt(at, format!("tick {} does not follow tick {}", t.tick, self.last.unwrap_or(0))));
        }
        self.last = Some(t.tick);
        Ok(Some(t))
    }
}

/// What [`check`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    pub header: Header,
    pub ticks: u64,
    /// The last tick's number.
    pub last_tick: Option<u64>,
    pub bytes: u64,
}

/// Reads every record of `path`: the first bad one is an error naming the file and its offset.
pub fn check(path: &Path) -> Result<Checked, RecordError> {
    let mut r = Reader::open(path)?;
    let mut ticks = 0;
    while r.next_tick()?.is_some() {
        ticks += 1;
    }
    Ok(Checked { header: r.header.clone(), ticks, last_tick: r.last, bytes: r.offset })
}

/// A recording played tick by tick by a replay backend.
pub struct Player {
    reader: Reader,
    ahead: Option<RawTick>,
    ended: bool,
}

impl Player {
    /// Checks the whole file (so a bad record fails the build, not the run), then opens it.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        check(path)?;
        Ok(Self { reader: Reader::open(path)?, ahead: None, ended: false })
    }

    pub fn header(&self) -> &Header {
        self.reader.header()
    }

    /// The record of `tick`, if the recording has one. Ticks are asked for in increasing order;
    /// records of ticks that were skipped are passed over.
    pub fn at(&mut self, tick: u64) -> Result<Option<RawTick>, RecordError> {
        loop {
            if let Some(t) = self.ahead.take() {
                if t.tick == tick {
                    return Ok(Some(t));
                }
                if t.tick > tick {
                    self.ahead = Some(t);
                    return Ok(None);
                }
                continue;
            }
            if self.ended {
                return Ok(None);
            }
            match self.reader.next_tick()? {
                Some(t) => self.ahead = Some(t),
                None => self.ended = true,
            }
        }
    }

    /// Writes a recorded tick's readings into `out` as its backend gave them: `Ok(false)` for a
    /// tick that had nothing, the recorded error for one that failed.
    pub fn sample(t: Option<&RawTick>, out: &mut [f64]) -> Result<bool, BackendError> {
        let Some(t) = t else { return Ok(false) };
        match &t.status {
            RawStatus::Nothing => Ok(false),
            RawStatus::Error(e) => Err(BackendError::Device(format!("(recorded) {e}"))),
            RawStatus::Sampled => {
                for (o, v) in out.iter_mut().zip(&t.readings) {
                    *o = *v;
                }
                Ok(true)
            }
        }
    }
}

/// The first tick's input in `path` that has one.
pub fn first_input(path: &Path) -> Result<Option<RawInput>, RecordError> {
    let mut r = Reader::open(path)?;
    while let Some(t) = r.next_tick()? {
        if t.input.is_some() {
            return Ok(t.input);
        }
    }
    Ok(None)
}

/// A replay backend's build error for a recording that cannot be played.
pub fn build_error(e: RecordError) -> BackendError {
    BackendError::config("path", e.to_string())
}

fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

fn empty_header() -> Header {
    Header {
        modality: String::new(),
        source_kind: String::new(),
        replay_kind: String::new(),
        period: Duration::ZERO,
        ticks_per_episode: 0,
        signals: Vec::new(),
        knobs: Vec::new(),
        atid_version: String::new(),
    }
}

fn to_proto(t: &RawTick) -> pb::Tick {
    let (status, error) = match &t.status {
        RawStatus::Sampled => (pb::Status::Sampled, String::new()),
        RawStatus::Nothing => (pb::Status::Nothing, String::new()),
        RawStatus::Error(e) => (pb::Status::Error, e.clone()),
    };
    let input = t.input.as_ref().map(|i| match i {
        RawInput::Image { width, height, rgb, applied } => pb::tick::Input::Image(pb::Image {
            width: *width,
            height: *height,
            rgb: rgb.clone(),
            applied: applied.clone(),
        }),
        RawInput::Audio { sample_rate, frame, truth } => pb::tick::Input::Audio(pb::Audio {
            sample_rate: *sample_rate,
            frame: frame.clone(),
            speech: truth.as_ref().map(|t| t.speech.clone()).unwrap_or_default(),
            noise: truth.as_ref().map(|t| t.noise.clone()).unwrap_or_default(),
            truth: truth.as_ref().map(|t| pb::AudioTruth {
                target: t.target.map_or(-1, |c| i32::try_from(c).unwrap_or(i32::MAX)),
                span_start: t.span.0,
                span_end: t.span.1,
            }),
        }),
        RawInput::Samples(v) => pb::tick::Input::Samples(pb::Samples { values: v.clone() }),
    });
    pb::Tick { tick: t.tick, at_ns: t.at.0, status: status as i32, error, readings: t.readings.clone(), input }
}

fn from_proto(t: pb::Tick, h: &Header) -> Result<RawTick, String> {
    let status = match pb::Status::try_from(t.status) {
        Ok(pb::Status::Sampled) => RawStatus::Sampled,
        Ok(pb::Status::Nothing) => RawStatus::Nothing,
        Ok(pb::Status::Error) => RawStatus::Error(t.error),
        Err(_) => return Err(format!("tick {}: unknown status {}", t.tick, t.status)),
    };
    if status == RawStatus::Sampled && t.readings.len() != h.signals.len() {
        return Err(format!("tick {}: {} readings for {} signals", t.tick, t.readings.len(), h.signals.len()));
    }
    let input = match t.input {
        None => None,
        Some(pb::tick::Input::Image(i)) => {
            let want = u64::from(i.width) * u64::from(i.height) * 3;
            if i.width == 0 || i.height == 0 || i.rgb.len() as u64 != want {
                return Err(format!(
                    "tick {}: a {}×{} RGB frame needs {want} bytes, has {}",
                    t.tick,
                    i.width,
                    i.height,
                    i.rgb.len()
                ));
            }
            if i.applied.len() != h.knobs.len() {
                return Err(format!("tick {}: {} applied values for {} knobs", t.tick, i.applied.len(), h.knobs.len()));
            }
            Some(RawInput::Image { width: i.width, height: i.height, rgb: i.rgb, applied: i.applied })
        }
        Some(pb::tick::Input::Audio(a)) => {
            if !a.frame.iter().all(|v| v.is_finite()) {
                return Err(format!("tick {}: an audio sample is not finite", t.tick));
            }
            let truth = match a.truth {
                None => None,
                Some(tr) => {
                    if a.speech.len() != a.frame.len() || a.noise.len() != a.frame.len() || tr.span_start > tr.span_end
                    {
                        return Err(format!("tick {}: the audio truth does not match its frame", t.tick));
                    }
                    Some(AudioTruth {
                        speech: a.speech,
                        noise: a.noise,
                        target: u32::try_from(tr.target).ok(),
                        span: (tr.span_start, tr.span_end),
                    })
                }
            };
            Some(RawInput::Audio { sample_rate: a.sample_rate, frame: a.frame, truth })
        }
        Some(pb::tick::Input::Samples(s)) => Some(RawInput::Samples(s.values)),
    };
    Ok(RawTick { tick: t.tick, at: Timestamp(t.at_ns), status, readings: t.readings, input })
}

#[cfg(test)]
mod tests;
