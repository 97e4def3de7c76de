//! adb's wire: the transport protocol's packets (AOSP `packages/modules/adb`, `protocol.txt`) —
//! 24-byte little-endian headers (command, arg0, arg1, length, checksum, magic = !command) — and
//! one open stream as a service sees it (one WRTE in flight until the peer's OKAY).

use std::sync::Arc;

use tokio::io::AsyncReadExt;
use tokio::sync::{Semaphore, mpsc};

pub const A_CNXN: u32 = 0x4e58_4e43;
pub const A_OPEN: u32 = 0x4e45_504f;
pub const A_OKAY: u32 = 0x5941_4b4f;
pub const A_WRTE: u32 = 0x4554_5257;
pub const A_CLSE: u32 = 0x4553_4c43;
pub const A_AUTH: u32 = 0x4854_5541;
/// Protocol version 1.0.0.1 (checksums may be skipped; this side still computes them).
pub const A_VERSION: u32 = 0x0100_0001;
/// The largest payload this device takes or sends.
pub const MAX_PAYLOAD: u32 = 256 * 1024;
/// The largest payload accepted from a host: newer adb servers send up to 1 MiB before they have
/// read this device's CNXN.
const MAX_INBOUND: u32 = 1 << 20;

#[derive(Debug, Clone)]
pub struct Packet {
    pub cmd: u32,
    pub arg0: u32,
    pub arg1: u32,
    pub data: Vec<u8>,
}

impl Packet {
    pub fn encode(&self) -> Vec<u8> {
        let sum = self.data.iter().map(|&b| u32::from(b)).fold(0u32, u32::wrapping_add);
        let mut b = Vec::with_capacity(24 + self.data.len());
        for v in [self.cmd, self.arg0, self.arg1, self.data.len() as u32, sum, self.cmd ^ 0xffff_ffff] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&self.data);
        b
    }
}

/// Reads one packet; `Ok(None)` at end of stream.
pub async fn read_packet(r: &mut (impl AsyncReadExt + Unpin)) -> std::io::Result<Option<Packet>> {
    let mut h = [0u8; 24];
    match r.read_exact(&mut h).await {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let w = |i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
    let (cmd, arg0, arg1, len, magic) = (w(0), w(4), w(8), w(12), w(20));
    let bad = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidData, m);
    if magic != cmd ^ 0xffff_ffff {
        return Err(bad(format!("bad magic {magic:08x} for command {cmd:08x}")));
    }
    if len > MAX_INBOUND {
        return Err(bad(format!("payload of {len} bytes")));
    }
    let mut data = vec![0u8; len as usize];
    r.read_exact(&mut data).await?;
    Ok(Some(Packet { cmd, arg0, arg1, data }))
}

/// One open stream, as a service sees it.
pub struct StreamIo {
    local: u32,
    remote: u32,
    out: mpsc::UnboundedSender<Packet>,
    inbound: mpsc::UnboundedReceiver<Vec<u8>>,
    ready: Arc<Semaphore>,
    maxdata: usize,
    pending: Vec<u8>,
}

impl StreamIo {
    /// Stream `local` of this side, `remote` of the peer's, writing packets to `out` in chunks
    /// of at most `maxdata` and reading what the transport puts on `inbound`; `ready` holds the
    /// one WRTE that may be in flight.
    pub(crate) fn new(
        (local, remote): (u32, u32),
        out: mpsc::UnboundedSender<Packet>,
        inbound: mpsc::UnboundedReceiver<Vec<u8>>,
        ready: Arc<Semaphore>,
        maxdata: usize,
    ) -> Self {
        Self { local, remote, out, inbound, ready, maxdata, pending: Vec::new() }
    }

    /// Sends `data` as WRTEs, each after the peer acknowledged the previous one.
    pub async fn write(&self, data: &[u8]) -> std::io::Result<()> {
        for chunk in data.chunks(self.maxdata.max(1)) {
            let permit =
                self.ready.acquire().await.map_err(|_| std::io::Error::from(std::io::ErrorKind::BrokenPipe))?;
            permit.forget();
            self.out
                .send(Packet { cmd: A_WRTE, arg0: self.local, arg1: self.remote, data: chunk.to_vec() })
                .map_err(|_| std::io::Error::from(std::io::ErrorKind::BrokenPipe))?;
        }
        Ok(())
    }

    /// The next bytes the peer wrote; `None` once it closed the stream.
    pub async fn read(&mut self) -> Option<Vec<u8>> {
        if !self.pending.is_empty() {
            return Some(std::mem::take(&mut self.pending));
        }
        self.inbound.recv().await
    }

    /// Exactly `n` bytes (`None` if the stream closed first).
    pub async fn read_exact(&mut self, n: usize) -> Option<Vec<u8>> {
        while self.pending.len() < n {
            let more = self.inbound.recv().await?;
            self.pending.extend(more);
        }
        let rest = self.pending.split_off(n);
        Some(std::mem::replace(&mut self.pending, rest))
    }

    pub fn close(&self) {
        let _ = self.out.send(Packet { cmd: A_CLSE, arg0: self.local, arg1: self.remote, data: Vec::new() });
        self.ready.close();
    }
}
