//! Faults a test injects into the emulated phone while a host is attached: what a phone's camera
//! agent does wrong in the field, on command. `ati-phone-sim device --faults ADDR` takes one
//! command per line on TCP and answers `ok …` or `error …`:
//!
//! - `stall SECONDS`: the agent's session keeps its socket open and sends nothing (no frame, no
//!   sensor sample, no ack) for that long — a hung camera HAL;
//! - `truncate`: the next frame is cut off halfway and the connection closed — the agent died
//!   mid-write;
//! - `oversize`: the next message announces 64 MiB (over any host's limit), then the stream goes
//!   on — a corrupted length;
//! - `kill-agent`: every running agent dies at once without a goodbye (its shell exits 137), as a
//!   process killed by the low-memory killer does; the next `app_process` starts a new one.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The longest stall a command may ask for.
const MAX_STALL: Duration = Duration::from_secs(600);
/// What `oversize` announces.
pub const OVERSIZE: u32 = 64 << 20;

/// The faults pending for the agent's sessions; shared by every session of one phone.
#[derive(Debug, Default)]
pub struct Faults {
    stall_until: Mutex<Option<Instant>>,
    truncate: AtomicBool,
    oversize: AtomicBool,
    kills: AtomicU64,
}

/// What a session does with its next frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    Send,
    Stall,
    Truncate,
    Oversize,
}

impl Faults {
    /// Applies one command line; the reply to send back.
    pub fn command(&self, line: &str) -> Result<String, String> {
        let mut w = line.split_whitespace();
        match (w.next(), w.next(), w.next()) {
            (Some("stall"), Some(s), None) => {
                let secs: f64 = s.parse().map_err(|_| format!("stall: `{s}` is not a number of seconds"))?;
                if !(secs.is_finite() && secs > 0.0 && secs <= MAX_STALL.as_secs_f64()) {
                    return Err(format!("stall: {secs} s is outside (0, {}] s", MAX_STALL.as_secs()));
                }
                *self.stall_until.lock().unwrap_or_else(|p| p.into_inner()) =
                    Some(Instant::now() + Duration::from_secs_f64(secs));
                Ok(format!("stalling for {secs} s"))
            }
            (Some("truncate"), None, None) => {
                self.truncate.store(true, Ordering::Relaxed);
                Ok("the next frame is cut off".into())
            }
            (Some("oversize"), None, None) => {
                self.oversize.store(true, Ordering::Relaxed);
                Ok(format!("the next message announces {OVERSIZE} bytes"))
            }
            (Some("kill-agent"), None, None) => {
                let n = self.kills.fetch_add(1, Ordering::Relaxed) + 1;
                Ok(format!("agents killed (kill {n})"))
            }
            _ => Err(format!("unknown command `{}`: stall SECONDS | truncate | oversize | kill-agent", line.trim())),
        }
    }

    /// Kills so far: an agent started at `k` dies once this differs.
    pub fn kills(&self) -> u64 {
        self.kills.load(Ordering::Relaxed)
    }

    /// What to do with the next frame (a truncation or oversize is taken by the one session that asks).
    pub fn next(&self) -> Next {
        let mut stall = self.stall_until.lock().unwrap_or_else(|p| p.into_inner());
        match *stall {
            Some(t) if Instant::now() < t => return Next::Stall,
            Some(_) => *stall = None,
            None => {}
        }
        drop(stall);
        if self.truncate.swap(false, Ordering::Relaxed) {
            Next::Truncate
        } else if self.oversize.swap(false, Ordering::Relaxed) {
            Next::Oversize
        } else {
            Next::Send
        }
    }
}

/// Serves fault commands on `listener` until the task is dropped.
pub async fn serve(listener: tokio::net::TcpListener, faults: std::sync::Arc<Faults>) -> std::io::Result<()> {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt};
    loop {
        let (s, _) = listener.accept().await?;
        let faults = faults.clone();
        tokio::spawn(async move {
            let (r, mut w) = s.into_split();
            let mut lines = tokio::io::BufReader::new(r).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                let reply = match faults.command(&line) {
                    Ok(m) => {
                        tracing::info!("fault: {m}");
                        format!("ok {m}\n")
                    }
                    Err(m) => format!("error {m}\n"),
                };
                if w.write_all(reply.as_bytes()).await.is_err() {
                    return;
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_set_one_fault_each_and_bad_ones_are_named() {
        let f = Faults::default();
        assert_eq!(f.next(), Next::Send);
        assert!(f.command("truncate").is_ok());
        assert!(f.command("oversize").is_ok());
        assert_eq!((f.next(), f.next(), f.next()), (Next::Truncate, Next::Oversize, Next::Send));
        assert_eq!(f.command("kill-agent").map(|_| f.kills()), Ok(1));
        assert!(f.command("stall 0.05").is_ok());
        assert_eq!(f.next(), Next::Stall);
        std::thread::sleep(Duration::from_millis(80));
        assert_eq!(f.next(), Next::Send);
        for bad in ["stall", "stall x", "stall -1", "stall NaN", "stall 9999", "reboot", "truncate now"] {
            assert!(f.command(bad).is_err(), "{bad}");
        }
        assert_eq!(
            f.command("reboot").unwrap_err(),
            "unknown command `reboot`: stall SECONDS | truncate | oversize | kill-agent"
        );
    }
}
