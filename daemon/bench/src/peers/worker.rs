//! The Python side: `peers.py` as a child process, one JSON object per line each way.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use serde_json::{Value, json};

use super::PeersError;

/// A running `peers.py` worker.
pub struct Worker {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Worker {
    /// Starts `python script`; the worker's stderr goes to `log`.
    pub fn start(python: &Path, script: &Path, log: &Path) -> Result<Self, PeersError> {
        let err = std::fs::File::create(log).map_err(|e| PeersError::Io(format!("creating {}: {e}", log.display())))?;
        let mut child = Command::new(python)
            .arg("-u")
            .arg(script)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(err)
            .spawn()
            .map_err(|e| {
                PeersError::Python(format!(
                    "cannot start {} {}: {e} (run ./dev setup)",
                    python.display(),
                    script.display()
                ))
            })?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            return Err(PeersError::Python("the worker's pipes were not opened".into()));
        };
        Ok(Self { child, stdin, stdout: BufReader::new(stdout) })
    }

    fn call(&mut self, msg: &Value) -> Result<Value, PeersError> {
        let lost = |e: String| {
            PeersError::Python(format!("the Python worker is gone ({e}); see target/bench/peers-python.log"))
        };
        writeln!(self.stdin, "{msg}").and_then(|()| self.stdin.flush()).map_err(|e| lost(e.to_string()))?;
        let mut line = String::new();
        let n = self.stdout.read_line(&mut line).map_err(|e| lost(e.to_string()))?;
        if n == 0 {
            return Err(lost("end of output".into()));
        }
        serde_json::from_str(&line).map_err(|e| PeersError::Python(format!("the worker said {line:?}: {e}")))
    }

    /// Sets up `stage`; its output on the shared inputs, or the peer's own error (which is a
    /// result: the peer is reported as unavailable).
    pub fn setup(&mut self, stage: &str, args: Value) -> Result<Result<Value, String>, PeersError> {
        let r = self.call(&json!({"cmd": "setup", "stage": stage, "args": args}))?;
        Ok(if r["ok"].as_bool() == Some(true) {
            Ok(r["check"].clone())
        } else {
            Err(r["error"].as_str().unwrap_or("unknown error").to_string())
        })
    }

    /// The peers' package versions (name → version).
    pub fn versions(&mut self) -> Result<Value, PeersError> {
        Ok(self.call(&json!({"cmd": "versions"}))?["check"].clone())
    }

    /// `samples` samples of the stage set up last, in ns per call.
    pub fn run(&mut self, samples: usize) -> Result<Vec<f64>, PeersError> {
        let r = self.call(&json!({"cmd": "run", "samples": samples}))?;
        if r["ok"].as_bool() != Some(true) {
            return Err(PeersError::Python(format!("run failed: {}", r["error"])));
        }
        Ok(r["ns_per_iter"].as_array().map(|v| v.iter().filter_map(Value::as_f64).collect()).unwrap_or_default())
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "{}", json!({"cmd": "quit"}));
        let _ = self.stdin.flush();
        if self.child.try_wait().ok().flatten().is_none() {
            std::thread::sleep(std::time::Duration::from_millis(200));
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}
