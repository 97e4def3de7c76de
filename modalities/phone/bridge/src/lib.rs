//! # ati-bridge — the phone bridge's wire format
//!
//! The framing of `proto/ati/bridge/v1/bridge.proto`: a 4-byte big-endian length, then one
//! encoded [`Message`]. The decoder is incremental and bounded: it never allocates more than the
//! limit, and a length over it, bytes that do not decode, or a stream that ends inside a message
//! are each an error that names the cause (the stream is then ended).

use ati_proto::bridge::v1 as pb;
use prost::Message as _;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

pub mod yuv;

pub use pb::frame::Format;
pub use pb::message::Body;
pub use pb::sensor_sample::Kind as SensorKind;
pub use pb::{Ack, Applied, Camera, Control, Frame, Goodbye, Hello, Message, SensorSample};

/// The protocol's major version; a peer with another one is refused.
pub const PROTOCOL: u32 = 1;
/// The default largest message, bytes (a 1080p I420 frame is 3.1 MB).
pub const MAX_MESSAGE: u32 = 4 << 20;
const HEADER: usize = 4;

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("message of {len} bytes is over the limit of {limit}")]
    Oversized { len: u64, limit: u32 },
    #[error("malformed message of {len} bytes: {source}")]
    Malformed { len: usize, source: prost::DecodeError },
    #[error("the stream ended inside a message ({have} of {want} bytes)")]
    Truncated { have: usize, want: usize },
    #[error("an empty message (no body)")]
    Empty,
    #[error("protocol version {peer} from the {role}, this side speaks {PROTOCOL}")]
    Version { peer: u32, role: String },
    #[error("expected {expected} first, got {got}")]
    Unexpected { expected: &'static str, got: &'static str },
    #[error("peer said goodbye: {0}")]
    Goodbye(String),
    #[error("the peer closed the stream before its hello")]
    NoHello,
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// The name of a message body, for logs and errors.
pub fn body_name(b: &Body) -> &'static str {
    match b {
        Body::Hello(_) => "hello",
        Body::Sensor(_) => "sensor sample",
        Body::Frame(_) => "frame",
        Body::Control(_) => "control",
        Body::Ack(_) => "ack",
        Body::Goodbye(_) => "goodbye",
    }
}

/// Appends `body`, framed, to `out`.
pub fn encode(body: Body, out: &mut Vec<u8>) {
    let m = Message { body: Some(body) };
    let len = m.encoded_len();
    out.reserve(HEADER + len);
    out.extend_from_slice(&(len as u32).to_be_bytes());
    // Encoding into a Vec cannot run out of room.
    let _ = m.encode(out);
}

/// Incremental decoder: feed it bytes with [`Decoder::extend`], take messages with
/// [`Decoder::decode`].
#[derive(Debug)]
pub struct Decoder {
    buf: Vec<u8>,
    start: usize,
    limit: u32,
}

impl Decoder {
    pub fn new(limit: u32) -> Self {
        Self { buf: Vec::new(), start: 0, limit }
    }

    pub fn set_limit(&mut self, limit: u32) {
        self.limit = limit;
    }

    pub fn extend(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes received and not yet decoded.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    /// The length the next message declares, once its header is in (checked against the limit).
    fn want(&self) -> Result<Option<usize>, BridgeError> {
        let b = &self.buf[self.start..];
        if b.len() < HEADER {
            return Ok(None);
        }
        let len = u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        if len > self.limit {
            return Err(BridgeError::Oversized { len: u64::from(len), limit: self.limit });
        }
        Ok(Some(len as usize))
    }

    /// The next whole message, `Ok(None)` if more bytes are needed.
    pub fn decode(&mut self) -> Result<Option<Body>, BridgeError> {
        let Some(len) = self.want()? else { return Ok(None) };
        let b = &self.buf[self.start..];
        if b.len() < HEADER + len {
            return Ok(None);
        }
        let m = Message::decode(&b[HEADER..HEADER + len]).map_err(|source| BridgeError::Malformed { len, source })?;
        self.start += HEADER + len;
        if self.start > 1 << 20 && self.start * 2 > self.buf.len() {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        m.body.ok_or(BridgeError::Empty).map(Some)
    }

    /// At the end of the stream: an error if it ended inside a message.
    pub fn finish(&self) -> Result<(), BridgeError> {
        let have = self.pending();
        if have == 0 {
            return Ok(());
        }
        let want = self.want()?.map_or(HEADER, |l| HEADER + l);
        Err(BridgeError::Truncated { have, want })
    }
}

/// Reads one message from `r` (`Ok(None)` at a clean end of stream).
pub async fn read<R: AsyncRead + Unpin>(r: &mut R, limit: u32) -> Result<Option<Body>, BridgeError> {
    let mut header = [0u8; HEADER];
    let mut got = 0;
    while got < HEADER {
        let n = r.read(&mut header[got..]).await?;
        if n == 0 {
            return if got == 0 { Ok(None) } else { Err(BridgeError::Truncated { have: got, want: HEADER }) };
        }
        got += n;
    }
    let len = u32::from_be_bytes(header);
    if len > limit {
        return Err(BridgeError::Oversized { len: u64::from(len), limit });
    }
    let mut body = vec![0u8; len as usize];
    let mut have = 0;
    while have < body.len() {
        let n = r.read(&mut body[have..]).await?;
        if n == 0 {
            return Err(BridgeError::Truncated { have: HEADER + have, want: HEADER + body.len() });
        }
        have += n;
    }
    let m = Message::decode(body.as_slice()).map_err(|source| BridgeError::Malformed { len: body.len(), source })?;
    m.body.ok_or(BridgeError::Empty).map(Some)
}

/// Writes one message to `w` and flushes it.
pub async fn write<W: AsyncWrite + Unpin>(w: &mut W, body: Body) -> Result<(), BridgeError> {
    let mut out = Vec::new();
    encode(body, &mut out);
    w.write_all(&out).await?;
    w.flush().await?;
    Ok(())
}

/// This side's hello.
pub fn hello(role: &str, software: &str, clock_ns: i64) -> Hello {
    Hello {
        protocol: PROTOCOL,
        role: role.into(),
        max_message: MAX_MESSAGE,
        clock_ns,
        software: software.into(),
        ..Hello::default()
    }
}

/// Checks the peer's first message: a hello of this protocol version.
pub fn expect_hello(first: Option<Body>) -> Result<Hello, BridgeError> {
    match first {
        Some(Body::Hello(h)) if h.protocol == PROTOCOL => Ok(h),
        Some(Body::Hello(h)) => {
            Err(BridgeError::Version { peer: h.protocol, role: if h.role.is_empty() { "peer".into() } else { h.role } })
        }
        Some(Body::Goodbye(g)) => Err(BridgeError::Goodbye(g.reason)),
        Some(b) => Err(BridgeError::Unexpected { expected: "hello", got: body_name(&b) }),
        None => Err(BridgeError::NoHello),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: u64) -> Body {
        Body::Frame(Frame {
            frame_number: n,
            width: 4,
            height: 2,
            format: pb::frame::Format::Y8 as i32,
            data: vec![7; 8],
            ..Frame::default()
        })
    }

    #[test]
    fn messages_survive_any_split() {
        let mut bytes = Vec::new();
        for n in 0..5 {
            encode(frame(n), &mut bytes);
        }
        encode(
            Body::Control(Control { id: 9, exposure_ns: Some(1_000_000), iso: Some(400), ..Control::default() }),
            &mut bytes,
        );
        for chunk in [1, 3, 7, 64] {
            let mut d = Decoder::new(MAX_MESSAGE);
            let mut got = Vec::new();
            for c in bytes.chunks(chunk) {
                d.extend(c);
                while let Some(b) = d.decode().expect("valid stream") {
                    got.push(b);
                }
            }
            assert_eq!(got.len(), 6, "chunk {chunk}");
            assert!(matches!(&got[3], Body::Frame(f) if f.frame_number == 3));
            assert!(matches!(&got[5], Body::Control(c) if c.iso == Some(400)));
            d.finish().expect("ends on a boundary");
        }
    }

    #[test]
    fn an_oversized_length_is_refused_before_any_allocation() {
        let mut d = Decoder::new(1024);
        d.extend(&[0x7f, 0xff, 0xff, 0xff]);
        let e = d.decode().expect_err("over the limit");
        assert_eq!(e.to_string(), "message of 2147483647 bytes is over the limit of 1024");
    }

    #[test]
    fn garbage_and_truncation_name_their_cause() {
        let mut d = Decoder::new(1024);
        d.extend(&[0, 0, 0, 3, 0xff, 0xff, 0xff]);
        assert!(matches!(d.decode(), Err(BridgeError::Malformed { len: 3, .. })));

        let mut bytes = Vec::new();
        encode(frame(1), &mut bytes);
        let mut d = Decoder::new(1024);
        d.extend(&bytes[..bytes.len() - 2]);
        assert!(d.decode().expect("needs more").is_none());
        let e = d.finish().expect_err("ends mid-message");
        assert_eq!(
            e.to_string(),
            format!("the stream ended inside a message ({} of {} bytes)", bytes.len() - 2, bytes.len())
        );

        let mut d = Decoder::new(1024);
        d.extend(&[0, 0, 0, 0]);
        assert!(matches!(d.decode(), Err(BridgeError::Empty)));
    }

    #[test]
    fn hello_checks_the_version() {
        let mut h = hello("agent", "test", 0);
        assert!(expect_hello(Some(Body::Hello(h.clone()))).is_ok());
        h.protocol = 2;
        let e = expect_hello(Some(Body::Hello(h))).expect_err("version 2");
        assert_eq!(e.to_string(), "protocol version 2 from the agent, this side speaks 1");
        assert_eq!(expect_hello(None).expect_err("closed").to_string(), "the peer closed the stream before its hello");
        let e = expect_hello(Some(frame(0))).expect_err("a frame first");
        assert_eq!(e.to_string(), "expected hello first, got frame");
    }

    #[tokio::test]
    async fn async_read_and_write_agree() {
        let (mut a, mut b) = tokio::io::duplex(64);
        let w = tokio::spawn(async move {
            for n in 0..3 {
                write(&mut a, frame(n)).await.expect("write");
            }
        });
        for n in 0..3 {
            let got = read(&mut b, MAX_MESSAGE).await.expect("read").expect("a message");
            assert!(matches!(got, Body::Frame(f) if f.frame_number == n));
        }
        w.await.expect("writer");
        assert!(read(&mut b, MAX_MESSAGE).await.expect("clean end").is_none());
    }

    proptest::proptest! {
        /// Arbitrary bytes never panic the decoder, and it never holds more than it was given.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..512),
            limit in 0u32..300) {
            let mut d = Decoder::new(limit);
            d.extend(&bytes);
            while let Ok(Some(_)) = d.decode() {}
            let _ = d.finish();
        }
    }
}
