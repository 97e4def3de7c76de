//! Keyword clips synthesised with Debian's `espeak-ng` (a voice and a speed per clip) and
//! resampled to 16 kHz mono 16-bit with `sox`, as the experiments use them.

use std::io::Write;
use std::process::{Command, Stdio};

use dasp::Sample;

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("cannot run `{tool}` ({reason}); install Debian's espeak-ng and sox (`./dev setup` does)")]
    Tool { tool: &'static str, reason: String },
    #[error("`{tool}` failed for {what}: {stderr}")]
    Failed { tool: &'static str, what: String, stderr: String },
    #[error("`{tool}` produced no usable WAV for {what}: {reason}")]
    Output { tool: &'static str, what: String, reason: String },
}

/// A word spoken by `voice` (e.g. `en-us`, `en-gb`, `en-us+f3`) at `speed` words per minute, as
/// 16 kHz samples in [-1, 1).
pub fn speak(word: &str, voice: &str, speed: u32) -> Result<Vec<f32>, SynthError> {
    let what = format!("\"{word}\" ({voice}, {speed} wpm)");
    let espeak = Command::new("espeak-ng")
        .args(["-v", voice, "-s", &speed.to_string(), "--stdout", word])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| SynthError::Tool { tool: "espeak-ng", reason: e.to_string() })?;
    if !espeak.status.success() || espeak.stdout.is_empty() {
        return Err(SynthError::Failed {
            tool: "espeak-ng",
            what,
            stderr: String::from_utf8_lossy(&espeak.stderr).trim().to_string(),
        });
    }
    let mut sox = Command::new("sox")
        // -R: sox dithers the 16-bit output with a fresh random seed unless asked to repeat.
        .args([
            "-R",
            "-t",
            "wav",
            "-",
            "-t",
            "raw",
            "-r",
            "16000",
            "-c",
            "1",
            "-b",
            "16",
            "-e",
            "signed-integer",
            "--endian",
            "little",
            "-",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| SynthError::Tool { tool: "sox", reason: e.to_string() })?;
    // espeak-ng's WAV header has no length when it writes to a pipe; sox reads to the end, and
    // writes raw samples (a WAV header on a pipe would have no length either).
    if let Some(mut stdin) = sox.stdin.take() {
        stdin.write_all(&espeak.stdout).map_err(|e| SynthError::Output {
            tool: "sox",
            what: what.clone(),
            reason: e.to_string(),
        })?;
    }
    let out = sox.wait_with_output().map_err(|e| SynthError::Tool { tool: "sox", reason: e.to_string() })?;
    if !out.status.success() {
        return Err(SynthError::Failed {
            tool: "sox",
            what,
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    if out.stdout.len() < 2 {
        return Err(SynthError::Output { tool: "sox", what, reason: "no samples".into() });
    }
    Ok(out.stdout.chunks_exact(2).map(|b| i16::from_le_bytes([b[0], b[1]]).to_sample::<f32>()).collect())
}
