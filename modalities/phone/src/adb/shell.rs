//! The shell protocol v2 (AOSP `shell_protocol.h`): packets of a 1-byte id, a little-endian u32
//! length and the data. Ids: 0 stdin, 1 stdout, 2 stderr, 3 exit (one byte: the code),
//! 4 close-stdin, 5 window-size.

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use super::AdbError;

pub const STDIN: u8 = 0;
pub const STDOUT: u8 = 1;
pub const STDERR: u8 = 2;
pub const EXIT: u8 = 3;
/// A shell packet larger than this is a protocol error (adb's own buffers are smaller).
const MAX_PACKET: usize = 1 << 20;

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ShellEvent {
    Stdout(Vec<u8>),
    Stderr(Vec<u8>),
    /// The command ended with this code; nothing follows.
    Exit(u8),
}

/// A running shell command.
#[derive(Debug)]
pub struct Shell {
    stream: TcpStream,
}

impl Shell {
    pub(crate) fn new(stream: TcpStream) -> Self {
        Self { stream }
    }

    /// The next output packet; `Ok(None)` when the stream ends without an exit packet.
    pub async fn next(&mut self) -> Result<Option<ShellEvent>, AdbError> {
        loop {
            let mut h = [0u8; 5];
            match self.stream.read_exact(&mut h).await {
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
                Err(e) => return Err(e.into()),
            }
            let len = u32::from_le_bytes([h[1], h[2], h[3], h[4]]) as usize;
            if len > MAX_PACKET {
                return Err(AdbError::Protocol(format!("shell packet of {len} bytes")));
            }
            let mut data = vec![0u8; len];
            self.stream.read_exact(&mut data).await?;
            match h[0] {
                STDOUT => return Ok(Some(ShellEvent::Stdout(data))),
                STDERR => return Ok(Some(ShellEvent::Stderr(data))),
                EXIT => return Ok(Some(ShellEvent::Exit(data.first().copied().unwrap_or(255)))),
                _ => continue,
            }
        }
    }

    /// Sends bytes to the command's stdin.
    pub async fn stdin(&mut self, data: &[u8]) -> Result<(), AdbError> {
        let mut p = Vec::with_capacity(5 + data.len());
        p.push(STDIN);
        p.extend_from_slice(&(data.len() as u32).to_le_bytes());
        p.extend_from_slice(data);
        self.stream.write_all(&p).await?;
        Ok(())
    }

    /// Reads to the end: (stdout, stderr, exit code; 255 if the stream ended without one).
    pub async fn collect(&mut self) -> Result<(String, String, u8), AdbError> {
        let (mut out, mut err) = (Vec::new(), Vec::new());
        loop {
            match self.next().await? {
                Some(ShellEvent::Stdout(d)) => out.extend(d),
                Some(ShellEvent::Stderr(d)) => err.extend(d),
                Some(ShellEvent::Exit(c)) => {
                    return Ok((String::from_utf8_lossy(&out).into(), String::from_utf8_lossy(&err).into(), c));
                }
                None => return Ok((String::from_utf8_lossy(&out).into(), String::from_utf8_lossy(&err).into(), 255)),
            }
        }
    }
}
