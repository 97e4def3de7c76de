//! An adb device over TCP: the transport protocol of AOSP `packages/modules/adb` (`protocol.txt`):
//! 24-byte little-endian headers (command, arg0, arg1, length, checksum, magic = !command), CNXN
//! to connect (this device sends no AUTH), OPEN/OKAY/WRTE/CLSE for streams. Each stream may have
//! one WRTE in flight until the peer's OKAY; this side acknowledges each WRTE once it has taken
//! the data in.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, mpsc};

use crate::agent::World;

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
/// The folder a shell user may write to on a phone; the sandbox stands for it.
pub const DEVICE_TMP: &str = "/data/local/tmp";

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

/// What the emulated phone is: its identity, its sandbox and the agent it can start.
pub struct Phone {
    pub model: String,
    pub sandbox: PathBuf,
    pub world: Arc<World>,
}

impl Phone {
    pub fn new(model: impl Into<String>, sandbox: PathBuf, world: Arc<World>) -> Self {
        Self { model: model.into(), sandbox, world }
    }

    fn banner(&self) -> Vec<u8> {
        let model = self.model.replace([' ', ';', '='], "_");
        format!(
            "device::ro.product.name=ati_phone_sim;ro.product.model={model};ro.product.device=ati_phone_sim;\
            features=shell_v2,cmd"
        )
        .into_bytes()
    }

    /// The sandbox path of a device path under /data/local/tmp (`None`: outside it, or `..`).
    pub fn map(&self, device_path: &str) -> Option<PathBuf> {
        let rest = device_path.strip_prefix(DEVICE_TMP)?;
        let rest = Path::new(rest.trim_start_matches('/'));
        if rest.components().any(|c| !matches!(c, Component::Normal(_))) {
            return None;
        }
        Some(self.sandbox.join(rest))
    }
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

struct Entry {
    remote: u32,
    inbound: mpsc::UnboundedSender<Vec<u8>>,
    ready: Arc<Semaphore>,
}

/// Accepts adb servers on `listener` until the task is dropped.
pub async fn serve(listener: TcpListener, phone: Arc<Phone>) -> std::io::Result<()> {
    loop {
        let (s, peer) = listener.accept().await?;
        let phone = phone.clone();
        tokio::spawn(async move {
            if let Err(e) = connection(s, phone).await {
                tracing::info!("adb connection from {peer} ended: {e}");
            }
        });
    }
}

async fn connection(s: TcpStream, phone: Arc<Phone>) -> std::io::Result<()> {
    s.set_nodelay(true)?;
    let (mut r, mut w) = s.into_split();
    let (tx, mut rx) = mpsc::unbounded_channel::<Packet>();
    let writer = tokio::spawn(async move {
        while let Some(p) = rx.recv().await {
            if w.write_all(&p.encode()).await.is_err() {
                return;
            }
        }
    });
    let mut streams: HashMap<u32, Entry> = HashMap::new();
    let mut next_id = 1u32;
    let mut maxdata = MAX_PAYLOAD as usize;
    let result = loop {
        let p = match read_packet(&mut r).await {
            Ok(Some(p)) => p,
            Ok(None) => break Ok(()),
            Err(e) => break Err(e),
        };
        match p.cmd {
            A_CNXN => {
                maxdata = (p.arg1 as usize).clamp(4096, MAX_PAYLOAD as usize);
                let _ = tx.send(Packet { cmd: A_CNXN, arg0: A_VERSION, arg1: MAX_PAYLOAD, data: phone.banner() });
            }
            A_AUTH => {
                // This device never asks for AUTH; a host that offers it first is answered with CNXN.
                let _ = tx.send(Packet { cmd: A_CNXN, arg0: A_VERSION, arg1: MAX_PAYLOAD, data: phone.banner() });
            }
            A_OPEN => {
                let service = String::from_utf8_lossy(&p.data).trim_end_matches('\0').to_string();
                let remote = p.arg0;
                let local = next_id;
                next_id = next_id.wrapping_add(1).max(1);
                let (itx, irx) = mpsc::unbounded_channel();
                let ready = Arc::new(Semaphore::new(1));
                let io = StreamIo {
                    local,
                    remote,
                    out: tx.clone(),
                    inbound: irx,
                    ready: ready.clone(),
                    maxdata,
                    pending: Vec::new(),
                };
                match crate::shell::service(&service, io, phone.clone()) {
                    Some(task) => {
                        streams.insert(local, Entry { remote, inbound: itx, ready });
                        let _ = tx.send(Packet { cmd: A_OKAY, arg0: local, arg1: remote, data: Vec::new() });
                        tokio::spawn(task);
                    }
                    None => {
                        tracing::info!("refused service `{service}`");
                        let _ = tx.send(Packet { cmd: A_CLSE, arg0: 0, arg1: remote, data: Vec::new() });
                    }
                }
            }
            A_WRTE => {
                if let Some(e) = streams.get(&p.arg1) {
                    let _ = e.inbound.send(p.data);
                    let _ = tx.send(Packet { cmd: A_OKAY, arg0: p.arg1, arg1: e.remote, data: Vec::new() });
                }
            }
            A_OKAY => {
                if let Some(e) = streams.get(&p.arg1)
                    && e.ready.available_permits() == 0
                {
                    e.ready.add_permits(1);
                }
            }
            A_CLSE => {
                if let Some(e) = streams.remove(&p.arg1) {
                    e.ready.close();
                }
            }
            _ => {}
        }
    };
    for e in streams.values() {
        e.ready.close();
    }
    drop(tx);
    writer.abort();
    result
}
