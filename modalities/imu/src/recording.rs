//! Real recordings, each format's units, axes and quaternion convention handled explicitly:
//!
//! | format | gyro | accel | mag | time | reference quaternion |
//! |---|---|---|---|---|---|
//! | x-IMU (`*_CalInertialAndMag.csv` + `*_Quaternion.csv`) | deg/s | g | gauss | packet numbers; samples at the
//! recording's rate | `Element 1..4` = w,x,y,z of earth → sensor: conjugated here |
//! | NGIMU (`sensors.csv` + `quaternion.csv`) | deg/s | g | µT | seconds | `W,X,Y,Z` of earth → sensor: conjugated here
//! |
//! | EuRoC IMU rows (`row_type = imu`) | rad/s | m/s² | — | seconds (absolute) | none |
//!
//! The conventions were checked on the data, not assumed: a Madgwick filter (β = 0.1) replayed on
//! each recording agrees with the reference to a few degrees of tilt with the convention above, and
//! is off by tens of degrees with the opposite one (x-IMU: 7.4° vs 111° RMS; NGIMU: 1.1° vs 5.9°);
//! the x-IMU's rate (not in its files) fits best at 256 Hz (7.4° vs 26° at 128 Hz, 21° at 512 Hz).
//! `tests/recordings.rs` asserts both.
//! Every data row must parse: a malformed one is an error naming the file and the line.

use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::{G, Sample};

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{line}: {reason}")]
    Row { file: String, line: usize, reason: String },
    #[error("{file}: {reason}")]
    Format { file: String, reason: String },
}

/// A replayable recording.
#[derive(Debug, Clone)]
pub struct Recording {
    pub name: String,
    pub samples: Vec<Sample>,
    /// Reference orientations (body → earth), by time.
    pub reference: Vec<(f64, UnitQuaternion<f64>)>,
    pub has_mag: bool,
    /// Whether the reference used the magnetometer (so its heading is referenced).
    pub reference_heading: bool,
}

fn read(path: &Path) -> Result<String, RecordingError> {
    std::fs::read_to_string(path).map_err(|source| RecordingError::Io { file: path.display().to_string(), source })
}

/// Parses numeric CSV rows after a header that must contain `must_contain`; each row needs at
/// least `cols` finite numbers. Returns (line number, values).
pub fn numeric_rows(
    file: &str,
    text: &str,
    must_contain: &str,
    cols: usize,
) -> Result<Vec<(usize, Vec<f64>)>, RecordingError> {
    let mut lines = text.lines().enumerate();
    let Some((_, header)) = lines.next() else {
        return Err(RecordingError::Format { file: file.into(), reason: "empty file".into() });
    };
    if !header.contains(must_contain) {
        return Err(RecordingError::Row {
            file: file.into(),
            line: 1,
            reason: format!("header should contain `{must_contain}`: `{header}`"),
        });
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let n = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let vals =
            parse_fields(line, cols).map_err(|reason| RecordingError::Row { file: file.into(), line: n, reason })?;
        rows.push((n, vals));
    }
    Ok(rows)
}

fn parse_fields(line: &str, cols: usize) -> Result<Vec<f64>, String> {
    let fields: Vec<&str> = line.split(',').collect();
    if fields.len() < cols {
        return Err(format!("{} fields, expected at least {cols}", fields.len()));
    }
    fields[..cols]
        .iter()
        .enumerate()
        .map(|(c, f)| match f.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(v) => Err(format!("column {}: {v} is not finite", c + 1)),
            Err(_) => Err(format!("column {}: `{}` is not a number", c + 1, f.trim())),
        })
        .collect()
}

fn quat_wxyz(w: f64, x: f64, y: f64, z: f64) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(w, x, y, z);
    (q.norm() > 0.5).then(|| UnitQuaternion::from_quaternion(q))
}

const DEG: f64 = std::f64::consts::PI / 180.0;

/// The formats [`discover`] recognises, by a CSV file's first line.
pub const FORMATS: &str = "x-IMU (`<stem>_CalInertialAndMag.csv` starting `Packet number,Gyroscope X (deg/s),…`, with \
    `<stem>_Quaternion.csv` beside it), \
NGIMU (`sensors.csv` starting `Time (s),Gyroscope X (deg/s),…`, with `quaternion.csv` beside it), \
EuRoC-derived rows (a CSV whose header has `row_type`, `t_abs`, `gx` and `ax`)";

/// What a CSV file's first line says it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Xio,
    Ngimu,
    Euroc,
    /// A reference-orientation file, read with its sensor file.
    Companion,
}

fn kind_of(header: &str) -> Option<Kind> {
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let has = |c: &str| cols.contains(&c);
    match cols.first().copied() {
        Some("Packet number") if has("Gyroscope X (deg/s)") => Some(Kind::Xio),
        Some("Time (s)") if has("Gyroscope X (deg/s)") => Some(Kind::Ngimu),
        Some("Packet number") if has("Element 1") => Some(Kind::Companion),
        Some("Time (s)") if has("W") => Some(Kind::Companion),
        _ if has("row_type") && has("t_abs") && has("gx") && has("ax") => Some(Kind::Euroc),
        _ => None,
    }
}

/// Every recording under `dir` (three levels deep), each format recognised by its header, in
/// path order. A CSV that no format matches is an error naming it and the supported formats, as
/// is a folder with no recording at all.
pub fn discover(dir: &Path) -> Result<Vec<Recording>, RecordingError> {
    fn walk(d: &Path, depth: u32, out: &mut Vec<std::path::PathBuf>) -> Result<(), RecordingError> {
        let rd = std::fs::read_dir(d).map_err(|source| RecordingError::Io { file: d.display().to_string(), source })?;
        let mut entries: Vec<_> = rd.filter_map(Result::ok).map(|e| e.path()).collect();
        entries.sort();
        for p in entries {
            if p.is_dir() && depth < 3 {
                walk(&p, depth + 1, out)?;
            } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut files = Vec::new();
    walk(dir, 0, &mut files)?;
    let mut out = Vec::new();
    for p in &files {
        let file = p.display().to_string();
        let text = read(p)?;
        let header = text.lines().next().unwrap_or_default();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let parent = p.parent().unwrap_or(dir);
        match kind_of(header) {
            Some(Kind::Xio) => {
                let stem = name.strip_suffix("_CalInertialAndMag.csv").ok_or_else(|| RecordingError::Format {
                    file: file.clone(),
                    reason: "an x-IMU sensor file must be named <stem>_CalInertialAndMag.csv (its quaternions in \
                        <stem>_Quaternion.csv)"
                        .into(),
                })?;
                out.push(xio(parent, stem, 256.0)?);
            }
            Some(Kind::Ngimu) => {
                if name != "sensors.csv" {
                    return Err(RecordingError::Format {
                        file,
                        reason: "an NGIMU sensor file must be named sensors.csv (its quaternions in quaternion.csv)"
                            .into(),
                    });
                }
                out.push(ngimu(parent, false)?);
            }
            Some(Kind::Euroc) => out.push(euroc(p)?),
            Some(Kind::Companion) => {}
            None => {
                let first: String = header.chars().take(60).collect();
                return Err(RecordingError::Format {
                    file,
                    reason: format!("not a supported IMU recording (first line `{first}`); supported: {FORMATS}"),
                });
            }
        }
    }
    if out.is_empty() {
        return Err(RecordingError::Format {
            file: dir.display().to_string(),
            reason: format!("no IMU recording found; supported: {FORMATS}"),
        });
    }
    Ok(out)
}

/// An x-IMU recording: `<stem>_CalInertialAndMag.csv` and `<stem>_Quaternion.csv` in `dir`,
/// sampled at `rate_hz` (the x-IMU's calibrated-data rate; packet numbers carry no time).
pub fn xio(dir: &Path, stem: &str, rate_hz: f64) -> Result<Recording, RecordingError> {
    let p = dir.join(format!("{stem}_CalInertialAndMag.csv"));
    let file = p.display().to_string();
    let rows = numeric_rows(&file, &read(&p)?, "Gyroscope X (deg/s)", 10)?;
    if rows.is_empty() {
        return Err(RecordingError::Format { file, reason: "no samples".into() });
    }
    let packets: Vec<f64> = rows.iter().map(|(_, v)| v[0]).collect();
    let samples: Vec<Sample> = rows
        .iter()
        .enumerate()
        .map(|(i, (_, v))| Sample {
            t_s: i as f64 / rate_hz,
            gyro: Vector3::new(v[1], v[2], v[3]) * DEG,
            acc: Vector3::new(v[4], v[5], v[6]) * G,
            mag: Some(Vector3::new(v[7], v[8], v[9])),
        })
        .collect();
    let qp = dir.join(format!("{stem}_Quaternion.csv"));
    let qfile = qp.display().to_string();
    let mut reference = Vec::new();
    for (line, v) in numeric_rows(&qfile, &read(&qp)?, "Element 1", 5)? {
        // Earth → sensor in the file: the body → earth orientation is its conjugate.
        let q = quat_wxyz(v[1], v[2], v[3], v[4]).ok_or_else(|| RecordingError::Row {
            file: qfile.clone(),
            line,
            reason: "zero quaternion".into(),
        })?;
        // The packet's time, interpolated between the sensor packets around it.
        let k = packets.partition_point(|p| *p < v[0]);
        let t = match (k.checked_sub(1), packets.get(k)) {
            (Some(a), Some(&pb)) => {
                let pa = packets[a];
                (a as f64 + (v[0] - pa) / (pb - pa).max(1e-9)) / rate_hz
            }
            _ => continue,
        };
        reference.push((t, q.inverse()));
    }
    Ok(Recording { name: format!("xio/{stem}"), samples, reference, has_mag: true, reference_heading: true })
}

/// An NGIMU recording: `sensors.csv` and `quaternion.csv` in `dir`. `reference_heading`: whether
/// the device's AHRS used its magnetometer (`/ahrs/magnetometer` in its Settings.txt).
pub fn ngimu(dir: &Path, reference_heading: bool) -> Result<Recording, RecordingError> {
    let p = dir.join("sensors.csv");
    let file = p.display().to_string();
    let samples: Vec<Sample> = numeric_rows(&file, &read(&p)?, "Gyroscope X (deg/s)", 10)?
        .into_iter()
        .map(|(_, v)| Sample {
            t_s: v[0],
            gyro: Vector3::new(v[1], v[2], v[3]) * DEG,
            acc: Vector3::new(v[4], v[5], v[6]) * G,
            mag: Some(Vector3::new(v[7], v[8], v[9])),
        })
        .collect();
    check_time(&file, &samples)?;
    let qp = dir.join("quaternion.csv");
    let qfile = qp.display().to_string();
    let mut reference = Vec::new();
    for (line, v) in numeric_rows(&qfile, &read(&qp)?, "W", 5)? {
        let q = quat_wxyz(v[1], v[2], v[3], v[4]).ok_or_else(|| RecordingError::Row {
            file: qfile.clone(),
            line,
            reason: "zero quaternion".into(),
        })?;
        // Earth → sensor in the file (checked on the data, see the module doc).
        reference.push((v[0], q.inverse()));
    }
    Ok(Recording { name: "ngimu".into(), samples, reference, has_mag: true, reference_heading })
}

/// The IMU rows of a EuRoC-derived CSV (`row_type,t_abs,…,gx,gy,gz,ax,ay,az,…`); other row types
/// are skipped. No reference orientation.
pub fn euroc(path: &Path) -> Result<Recording, RecordingError> {
    let file = path.display().to_string();
    let text = read(path)?;
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, h)| h).unwrap_or_default();
    let cols: Vec<&str> = header.split(',').collect();
    let col = |name: &str| {
        cols.iter().position(|c| c.trim() == name).ok_or_else(|| RecordingError::Row {
            file: file.clone(),
            line: 1,
            reason: format!("no `{name}` column"),
        })
    };
    let (t, gx, ax) = (col("t_abs")?, col("gx")?, col("ax")?);
    let mut samples = Vec::new();
    for (i, line) in lines {
        if !line.starts_with("imu,") {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64, RecordingError> {
            let s = f.get(c).map(|s| s.trim()).unwrap_or("");
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(RecordingError::Row {
                    file: file.clone(),
                    line: i + 1,
                    reason: format!("column {}: `{s}` is not a finite number", c + 1),
                }),
            }
        };
        samples.push(Sample {
            t_s: num(t)?,
            gyro: Vector3::new(num(gx)?, num(gx + 1)?, num(gx + 2)?),
            acc: Vector3::new(num(ax)?, num(ax + 1)?, num(ax + 2)?),
            mag: None,
        });
    }
    if samples.is_empty() {
        return Err(RecordingError::Format { file, reason: "no imu rows".into() });
    }
    check_time(&file, &samples)?;
    let t0 = samples[0].t_s;
    for s in &mut samples {
        s.t_s -= t0;
    }
    Ok(Recording {
        name: "euroc_v1_01_easy".into(),
        samples,
        reference: Vec::new(),
        has_mag: false,
        reference_heading: false,
    })
}

fn check_time(file: &str, s: &[Sample]) -> Result<(), RecordingError> {
    match s.windows(2).position(|w| w[1].t_s <= w[0].t_s) {
        Some(i) => Err(RecordingError::Format {
            file: file.into(),
            reason: format!("time does not increase at sample {}", i + 1),
        }),
        None => Ok(()),
    }
}

impl Recording {
    /// The reference orientation nearest in time to `t_s`, if within `tolerance_s`.
    pub fn reference_at(&self, t_s: f64, tolerance_s: f64) -> Option<&UnitQuaternion<f64>> {
        let k = self.reference.partition_point(|(t, _)| *t < t_s);
        let best = [k.checked_sub(1), Some(k)]
            .into_iter()
            .flatten()
            .filter_map(|i| self.reference.get(i))
            .min_by(|a, b| (a.0 - t_s).abs().total_cmp(&(b.0 - t_s).abs()))?;
        ((best.0 - t_s).abs() <= tolerance_s).then_some(&best.1)
    }

    pub fn duration_s(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }
}
