//! The bridge through adb against a direct socket, in one run (`cargo bench -p ati-phone-sim`,
//! or `./dev bench`): frames from a phone-side sender to atid's decoder, and a control's round
//! trip, over (a) a direct abstract unix socket and (b) Debian's real adb server and the emulated
//! phone's `localabstract:` relay. Rounds alternate between the two paths so that both see the
//! same machine load; the report gives medians and their ratio, and the cost of turning a frame
//! into its QV on the host (the same on either path). Needs `adb` on PATH (`./dev setup`).
//!
//! Writes target/bench/phone.md.

use std::io::Write;
use std::os::linux::net::SocketAddrExt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ati_camera::photo::Frame as Rgb;
use ati_camera::quality::{QvScratch, quality};
use ati_camera::sensor::{Capture, SensorModel};
use ati_phone::adb::AdbServer;
use ati_phone::bridge::{self, Ack, Applied, Body, Control, Decoder, Format, Frame};
use ati_phone::yuv;
use ati_phone_sim::agent::{AgentConfig, World};
use ati_phone_sim::device::{self, Phone};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const ROUNDS: usize = 5;
const PINGS: usize = 200;

/// A phone-side sender: per connection, `frames` frames of w×h as fast as the reader takes them,
/// then answers each control with an ack at once.
fn sender(name: &str, w: usize, h: usize, frames: usize) {
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name).expect("name");
    let l = std::os::unix::net::UnixListener::bind_addr(&addr).expect("bind");
    let mut pixels = vec![0u8; w * h * 3];
    for (i, p) in pixels.iter_mut().enumerate() {
        *p = (i * 7 % 251) as u8;
    }
    let i420 = yuv::rgb_to_i420(&pixels, w, h);
    std::thread::spawn(move || {
        for conn in l.incoming() {
            let Ok(mut c) = conn else { continue };
            let data = i420.clone();
            std::thread::spawn(move || {
                let mut buf = Vec::new();
                for n in 0..frames {
                    buf.clear();
                    let f = Frame {
                        frame_number: n as u64,
                        width: w as u32,
                        height: h as u32,
                        format: Format::I420 as i32,
                        data: data.clone(),
                        applied: Some(Applied { exposure_ns: 10_000_000, iso: 400, ..Applied::default() }),
                        ..Frame::default()
                    };
                    bridge::encode(Body::Frame(f), &mut buf);
                    if c.write_all(&buf).is_err() {
                        return;
                    }
                }
                let mut d = Decoder::new(bridge::MAX_MESSAGE);
                let mut rbuf = [0u8; 4096];
                loop {
                    let n = match std::io::Read::read(&mut c, &mut rbuf) {
                        Ok(0) | Err(_) => return,
                        Ok(n) => n,
                    };
                    d.extend(&rbuf[..n]);
                    while let Ok(Some(Body::Control(ctl))) = d.decode() {
                        buf.clear();
                        bridge::encode(Body::Ack(Ack { control_id: ctl.id, ok: true, ..Ack::default() }), &mut buf);
                        if c.write_all(&buf).is_err() {
                            return;
                        }
                    }
                }
            });
        }
    });
}

trait Stream: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send {}
impl<T: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send> Stream for T {}

struct Round {
    frames_s: f64,
    mb_s: f64,
    rtt_us: Vec<f64>,
}

/// Reads `frames` frames and decodes each, then `PINGS` control round trips.
async fn round(mut s: Box<dyn Stream>, frames: usize) -> Round {
    let mut d = Decoder::new(bridge::MAX_MESSAGE);
    let mut buf = vec![0u8; 256 * 1024];
    let (mut got, mut bytes) = (0, 0usize);
    let t = Instant::now();
    while got < frames {
        let n = s.read(&mut buf).await.expect("read");
        assert!(n > 0, "the sender closed after {got} frames");
        bytes += n;
        d.extend(&buf[..n]);
        while let Some(b) = d.decode().expect("decode") {
            if matches!(b, Body::Frame(_)) {
                got += 1;
            }
        }
    }
    let el = t.elapsed().as_secs_f64();
    let mut rtt_us = Vec::with_capacity(PINGS);
    let mut out = Vec::new();
    for id in 1..=PINGS as u64 {
        out.clear();
        bridge::encode(
            Body::Control(Control { id, exposure_ns: Some(1_000_000), iso: Some(100), ..Control::default() }),
            &mut out,
        );
        let t = Instant::now();
        s.write_all(&out).await.expect("write");
        loop {
            if let Some(Body::Ack(a)) = d.decode().expect("decode")
                && a.control_id == id
            {
                break;
            }
            let n = s.read(&mut buf).await.expect("read");
            assert!(n > 0);
            d.extend(&buf[..n]);
        }
        rtt_us.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Round { frames_s: frames as f64 / el, mb_s: bytes as f64 / el / 1e6, rtt_us }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn p99(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[(v.len() * 99 / 100).min(v.len() - 1)]
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let adb_port = std::net::TcpListener::bind("127.0.0.1:0").expect("port").local_addr().expect("addr").port();
    let st = std::process::Command::new("adb")
        .args(["-P", &adb_port.to_string(), "start-server"])
        .output()
        .expect("`adb` not found: ./dev setup installs it");
    assert!(st.status.success(), "adb start-server");
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../..");
    let sandbox = tempfile_dir();
    let world = Arc::new(
        World::new(AgentConfig { scenes: root.join("data/scenes"), ..AgentConfig::default() }).expect("scenes"),
    );
    let dev = std::net::TcpListener::bind("127.0.0.1:0").expect("device port");
    let dev_addr = dev.local_addr().expect("addr").to_string();
    dev.set_nonblocking(true).expect("nonblocking");
    let phone = Arc::new(Phone::new("SM-S931B", sandbox.clone(), world));
    rt.spawn(async move {
        let l = tokio::net::TcpListener::from_std(dev).expect("listener");
        let _ = device::serve(l, phone).await;
    });
    let adb = AdbServer::new(format!("127.0.0.1:{adb_port}"));
    rt.block_on(async {
        adb.connect_device(&dev_addr).await.expect("adb connect");
        let t = Instant::now();
        while !adb.devices().await.expect("devices").iter().any(|d| d.serial == dev_addr && d.state == "device") {
            assert!(t.elapsed() < Duration::from_secs(10), "the emulated phone did not come up");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });

    let mut md = String::from("# The phone bridge: adb's localabstract relay against a direct socket\n\n");
    md += &format!(
        "One run, {ROUNDS} alternating rounds per size and path; frames decoded by atid's bridge decoder; a control \
            round trip is Control → Ack ({PINGS} per round). Debian adb {} server on loopback, the emulated phone's \
            transport in this process.\n\n",
        adb_version()
    );
    md += "| frame | path | frames/s | MB/s | control RTT median µs | p99 µs |\n|---|---|---:|---:|---:|---:|\n";
    let mut summary = Vec::new();
    for (w, h, frames) in [(320usize, 240usize, 600usize), (640, 480, 200)] {
        let name = format!("ati-bench-{w}x{h}-{}", std::process::id());
        sender(&name, w, h, frames);
        let mut res: [Vec<Round>; 2] = [Vec::new(), Vec::new()];
        for _ in 0..ROUNDS {
            for (k, path) in ["direct", "adb"].iter().enumerate() {
                let r = rt.block_on(async {
                    let s: Box<dyn Stream> = if *path == "direct" {
                        let a = std::os::unix::net::SocketAddr::from_abstract_name(&name).expect("name");
                        let u = std::os::unix::net::UnixStream::connect_addr(&a).expect("connect");
                        u.set_nonblocking(true).expect("nonblocking");
                        Box::new(tokio::net::UnixStream::from_std(u).expect("tokio"))
                    } else {
                        Box::new(adb.localabstract(Some(&dev_addr), &name).await.expect("localabstract"))
                    };
                    round(s, frames).await
                });
                res[k].push(r);
            }
        }
        let mut row = |k: usize, path: &str| {
            let mut fps: Vec<f64> = res[k].iter().map(|r| r.frames_s).collect();
            let mut mbs: Vec<f64> = res[k].iter().map(|r| r.mb_s).collect();
            let mut rtt: Vec<f64> = res[k].iter().flat_map(|r| r.rtt_us.iter().copied()).collect();
            let (f, m, r50, r99) = (median(&mut fps), median(&mut mbs), median(&mut rtt), p99(&mut rtt));
            md += &format!("| {w}×{h} | {path} | {f:.0} | {m:.0} | {r50:.0} | {r99:.0} |\n");
            (f, r50)
        };
        let (fd, rd) = row(0, "direct");
        let (fa, ra) = row(1, "adb");
        summary.push(format!(
            "{w}×{h}: adb sustains {:.2}× the direct frame rate ({fa:.0} vs {fd:.0} frames/s); a \
            control's round trip is {:.1}× ({ra:.0} vs {rd:.0} µs, +{:.0} µs through adb)",
            fa / fd,
            ra / rd,
            ra - rd
        ));
    }
    // The host's cost per frame after transfer: I420 → RGB → QV, as the adb backend does.
    let mut qv_rows = String::new();
    for (w, h) in [(320usize, 240usize), (640, 480)] {
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 13 % 256) as u8).collect();
        let i420 = yuv::rgb_to_i420(&rgb, w, h);
        let mut scratch = QvScratch::default();
        let mut t = Vec::new();
        for _ in 0..50 {
            let s = Instant::now();
            let f = Rgb { width: w, height: h, rgb: yuv::i420_to_rgb(&i420, w, h) };
            std::hint::black_box(quality(
                &f,
                Capture { exposure_s: 0.01, iso: 400.0 },
                &SensorModel::PHONE,
                &mut scratch,
            ));
            t.push(s.elapsed().as_secs_f64() * 1e3);
        }
        qv_rows += &format!("| {w}×{h} | {:.2} |\n", median(&mut t));
    }
    md += "\n| frame | I420 → RGB → QV on the host, median ms |\n|---|---:|\n";
    md += &qv_rows;
    md += "\n";
    for s in &summary {
        md += &format!("- {s}\n");
    }
    print!("{md}");
    let out = root.join("target/bench");
    let _ = std::fs::create_dir_all(&out);
    let _ = std::fs::write(out.join("phone.md"), &md);
    let _ = std::process::Command::new("adb").args(["-P", &adb_port.to_string(), "kill-server"]).output();
    let _ = std::fs::remove_dir_all(&sandbox);
}

fn adb_version() -> String {
    std::process::Command::new("adb")
        .arg("version")
        .output()
        .ok()
        .and_then(|o| {
            String::from_utf8_lossy(&o.stdout).lines().find_map(|l| l.strip_prefix("Version ").map(str::to_string))
        })
        .unwrap_or_else(|| "?".into())
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ati-phone-bench-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&d);
    d
}
