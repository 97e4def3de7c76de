//! Admission of gRPC connections: a connection reaches the HTTP/2 server only once its client has
//! sent HTTP/2's 24-byte connection preface within the header timeout, and at most
//! `max_grpc_connections` are open at once.
//!
//! tonic's server waits for the preface for as long as the client likes, so a client that opens
//! connections and sends nothing (or trickles bytes) would hold them open forever. Here each
//! accepted connection reads the preface on its own task under a timeout; a stalled or non-HTTP/2
//! client is closed and counted (`atid_connections_refused_total`), and the bytes read are given
//! back to the server in front of the stream. With TLS the handshake comes first, inside the same
//! timeout; a failed handshake is closed and counted too.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::server::{Connected, TcpConnectInfo};
use tracing::{debug, warn};

/// What every HTTP/2 client sends first (RFC 9113 §3.4).
pub const PREFACE: &[u8; 24] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";

/// Connections closed before they reached the server, by reason.
#[derive(Debug, Default)]
pub struct Refused {
    /// No complete preface within the header timeout.
    pub stalled: AtomicU64,
    /// The first 24 bytes were not the preface (not an HTTP/2 client).
    pub not_http2: AtomicU64,
    /// The TLS handshake failed (no TLS, an unknown CA, no client certificate under mutual TLS).
    pub tls: AtomicU64,
}

/// An accepted connection, in the clear or inside TLS.
pub enum Io {
    Plain(TcpStream),
    Tls(Box<tokio_rustls::server::TlsStream<TcpStream>>),
}

impl Io {
    fn tcp(&self) -> &TcpStream {
        match self {
            Io::Plain(s) => s,
            Io::Tls(s) => s.get_ref().0,
        }
    }

    /// `stream` as it is, or after a TLS handshake with `tls`.
    pub async fn accept(stream: TcpStream, tls: Option<&crate::tls::Tls>) -> io::Result<Io> {
        match tls {
            None => Ok(Io::Plain(stream)),
            Some(t) => Ok(Io::Tls(Box::new(t.acceptor().accept(stream).await?))),
        }
    }
}

macro_rules! io_delegate {
    ($self:ident, $s:ident => $e:expr) => {
        match $self.get_mut() {
            Io::Plain($s) => $e,
            Io::Tls($s) => {
                let $s = $s.as_mut();
                $e
            }
        }
    };
}

impl AsyncRead for Io {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        io_delegate!(self, s => Pin::new(s).poll_read(cx, buf))
    }
}

impl AsyncWrite for Io {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        io_delegate!(self, s => Pin::new(s).poll_write(cx, buf))
    }
    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        io_delegate!(self, s => Pin::new(s).poll_write_vectored(cx, bufs))
    }
    fn is_write_vectored(&self) -> bool {
        match self {
            Io::Plain(s) => s.is_write_vectored(),
            Io::Tls(s) => s.is_write_vectored(),
        }
    }
    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        io_delegate!(self, s => Pin::new(s).poll_flush(cx))
    }
    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        io_delegate!(self, s => Pin::new(s).poll_shutdown(cx))
    }
}

/// A connection whose preface has been read and checked; reads give it back first.
pub struct Admitted {
    stream: Io,
    served: usize,
    _slot: OwnedSemaphorePermit,
}

impl Connected for Admitted {
    type ConnectInfo = TcpConnectInfo;
    fn connect_info(&self) -> TcpConnectInfo {
        self.stream.tcp().connect_info()
    }
}

impl AsyncRead for Admitted {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        if self.served < PREFACE.len() {
            let n = buf.remaining().min(PREFACE.len() - self.served);
            buf.put_slice(&PREFACE[self.served..self.served + n]);
            self.served += n;
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for Admitted {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

/// The next connection of `l`, with `TCP_NODELAY`. A failed accept (out of descriptors and the
/// like) is logged and retried after 50 ms: the server keeps serving.
pub async fn accept(l: &TcpListener, what: &str) -> (TcpStream, std::net::SocketAddr) {
    loop {
        match l.accept().await {
            Ok((s, peer)) => {
                let _ = s.set_nodelay(true);
                return (s, peer);
            }
            Err(e) => {
                warn!(error = %e, "{what} accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
}

/// The admitted connections of `l`, for `Server::serve_with_incoming_shutdown`. The accept loop
/// ends when the server drops the stream.
pub fn incoming(
    l: TcpListener,
    preface_timeout: Duration,
    max_connections: usize,
    refused: Arc<Refused>,
    tls: Option<Arc<crate::tls::Tls>>,
) -> ReceiverStream<io::Result<Admitted>> {
    let (tx, rx) = mpsc::channel(64);
    let slots = Arc::new(Semaphore::new(max_connections.max(1)));
    tokio::spawn(async move {
        loop {
            let slot = tokio::select! {
                s = slots.clone().acquire_owned() => match s { Ok(s) => s, Err(_) => return },
                _ = tx.closed() => return,
            };
            let (stream, peer) = tokio::select! {
                a = accept(&l, "gRPC") => a,
                _ = tx.closed() => return,
            };
            let (tx, refused, tls) = (tx.clone(), refused.clone(), tls.clone());
            tokio::spawn(async move {
                let mut first = [0u8; PREFACE.len()];
                let admit = async {
                    let mut io = Io::accept(stream, tls.as_deref()).await.map_err(|e| (true, e))?;
                    io.read_exact(&mut first).await.map_err(|e| (false, e))?;
                    Ok::<Io, (bool, io::Error)>(io)
                };
                match tokio::time::timeout(preface_timeout, admit).await {
                    Ok(Ok(stream)) if &first == PREFACE => {
                        let _ = tx.send(Ok(Admitted { stream, served: 0, _slot: slot })).await;
                    }
                    Ok(Err((true, e))) => {
                        refused.tls.fetch_add(1, Ordering::Relaxed);
                        debug!(%peer, error = %e, "gRPC: TLS handshake failed; closed");
                    }
                    Ok(Ok(_)) => {
                        refused.not_http2.fetch_add(1, Ordering::Relaxed);
                        debug!(%peer, "gRPC: not an HTTP/2 client; closed");
                    }
                    Ok(Err((false, e))) => debug!(%peer, error = %e, "gRPC: closed before its preface"),
                    Err(_) => {
                        refused.stalled.fetch_add(1, Ordering::Relaxed);
                        debug!(%peer, "gRPC: no HTTP/2 preface within the header timeout; closed");
                    }
                }
            });
        }
    });
    ReceiverStream::new(rx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncWriteExt;
    use tokio_stream::StreamExt;

    async fn listener() -> (TcpListener, std::net::SocketAddr) {
        let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let a = l.local_addr().unwrap();
        (l, a)
    }

    #[tokio::test]
    async fn a_client_that_sends_the_preface_is_admitted_and_reads_it_back() {
        let (l, a) = listener().await;
        let refused = Arc::new(Refused::default());
        let mut s = incoming(l, Duration::from_secs(5), 4, refused.clone(), None);
        let mut c = TcpStream::connect(a).await.unwrap();
        c.write_all(PREFACE).await.unwrap();
        c.write_all(b"frames").await.unwrap();
        let mut admitted = s.next().await.unwrap().unwrap();
        let mut got = vec![0u8; PREFACE.len() + 6];
        admitted.read_exact(&mut got).await.unwrap();
        assert_eq!(&got[..24], PREFACE);
        assert_eq!(&got[24..], b"frames");
        assert_eq!(refused.stalled.load(Ordering::Relaxed), 0);
    }

    #[tokio::test]
    async fn a_stalled_or_foreign_client_is_closed_and_counted() {
        let (l, a) = listener().await;
        let refused = Arc::new(Refused::default());
        let mut s = incoming(l, Duration::from_millis(300), 4, refused.clone(), None);
        let mut stalled = TcpStream::connect(a).await.unwrap();
        stalled.write_all(&PREFACE[..10]).await.unwrap();
        let mut foreign = TcpStream::connect(a).await.unwrap();
        foreign.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").await.unwrap();
        // Neither is ever admitted; both are closed (EOF, or a reset where bytes were left unread)
        // and counted.
        let mut buf = [0u8; 1];
        for s in [&mut stalled, &mut foreign] {
            let r = s.read(&mut buf).await;
            assert!(
                matches!(r, Ok(0)) || r.as_ref().is_err_and(|e| e.kind() == io::ErrorKind::ConnectionReset),
                "{r:?}"
            );
        }
        assert_eq!(refused.stalled.load(Ordering::Relaxed), 1);
        assert_eq!(refused.not_http2.load(Ordering::Relaxed), 1);
        assert!(tokio::time::timeout(Duration::from_millis(10), s.next()).await.is_err(), "nothing admitted");
    }

    #[tokio::test]
    async fn connections_past_the_cap_wait_for_a_slot() {
        let (l, a) = listener().await;
        let mut s = incoming(l, Duration::from_secs(5), 1, Arc::new(Refused::default()), None);
        let mut c1 = TcpStream::connect(a).await.unwrap();
        c1.write_all(PREFACE).await.unwrap();
        let first = s.next().await.unwrap().unwrap();
        let mut c2 = TcpStream::connect(a).await.unwrap();
        c2.write_all(PREFACE).await.unwrap();
        assert!(
            tokio::time::timeout(Duration::from_millis(300), s.next()).await.is_err(),
            "the second waits while the first is open"
        );
        drop(first);
        assert!(s.next().await.is_some(), "admitted once the first closed");
    }
}
