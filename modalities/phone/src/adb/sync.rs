//! The `sync:` service (AOSP `docs/dev/sync.md`): 4-byte ids and little-endian lengths. SEND
//! carries `path,mode`, then DATA chunks of at most 64 KiB, then DONE with the mtime; the device
//! answers OKAY or FAIL with a message. STAT answers mode, size and mtime (all zero: no file).

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use super::AdbError;

/// The largest DATA chunk the protocol allows.
pub const MAX_CHUNK: usize = 64 * 1024;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stat {
    pub mode: u32,
    pub size: u32,
    pub mtime: u32,
}

async fn put(s: &mut TcpStream, id: &[u8; 4], payload: &[u8]) -> Result<(), AdbError> {
    let mut b = Vec::with_capacity(8 + payload.len());
    b.extend_from_slice(id);
    b.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    b.extend_from_slice(payload);
    s.write_all(&b).await?;
    Ok(())
}

async fn u32_le(s: &mut TcpStream) -> Result<u32, AdbError> {
    let mut b = [0u8; 4];
    s.read_exact(&mut b).await?;
    Ok(u32::from_le_bytes(b))
}

pub async fn send(s: &mut TcpStream, data: &[u8], remote: &str, mode: u32, mtime: u32) -> Result<(), AdbError> {
    let header = format!("{remote},{mode}");
    if header.len() > 1024 {
        return Err(AdbError::Protocol(format!("remote path of {} bytes is over sync's 1024", remote.len())));
    }
    put(s, b"SEND", header.as_bytes()).await?;
    for chunk in data.chunks(MAX_CHUNK) {
        put(s, b"DATA", chunk).await?;
    }
    let mut done = Vec::with_capacity(8);
    done.extend_from_slice(b"DONE");
    done.extend_from_slice(&mtime.to_le_bytes());
    s.write_all(&done).await?;
    let mut id = [0u8; 4];
    s.read_exact(&mut id).await?;
    let len = u32_le(s).await?;
    match &id {
        b"OKAY" => {}
        b"FAIL" => {
            let mut msg = vec![0u8; (len as usize).min(64 * 1024)];
            s.read_exact(&mut msg).await?;
            return Err(AdbError::Device(format!("push to {remote}: {}", String::from_utf8_lossy(&msg))));
        }
        other => return Err(AdbError::Protocol(format!("sync SEND answered {:?}", String::from_utf8_lossy(other)))),
    }
    put(s, b"QUIT", &[]).await
}

pub async fn stat(s: &mut TcpStream, remote: &str) -> Result<Option<Stat>, AdbError> {
    put(s, b"STAT", remote.as_bytes()).await?;
    let mut id = [0u8; 4];
    s.read_exact(&mut id).await?;
    if &id != b"STAT" {
        return Err(AdbError::Protocol(format!("sync STAT answered {:?}", String::from_utf8_lossy(&id))));
    }
    let st = Stat { mode: u32_le(s).await?, size: u32_le(s).await?, mtime: u32_le(s).await? };
    put(s, b"QUIT", &[]).await?;
    Ok((st.mode != 0).then_some(st))
}
