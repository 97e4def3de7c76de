//! An adb device over TCP: the transport of AOSP `packages/modules/adb` ([`crate::wire`]'s
//! packets), CNXN to connect (this device sends no AUTH), OPEN/OKAY/WRTE/CLSE for streams, each
//! OPEN handed to the service it names (`shell`, `sync:`, `localabstract:`). Each stream may have
//! one WRTE in flight until the peer's OKAY; this side acknowledges each WRTE once it has taken
//! the data in.

use std::collections::HashMap;
use std::sync::Arc;

use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, mpsc};

pub use crate::phone::Phone;
use crate::wire::{
    A_AUTH, A_CLSE, A_CNXN, A_OKAY, A_OPEN, A_VERSION, A_WRTE, MAX_PAYLOAD, Packet, StreamIo, read_packet,
};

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
                let io = StreamIo::new((local, remote), tx.clone(), irx, ready.clone(), maxdata);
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
