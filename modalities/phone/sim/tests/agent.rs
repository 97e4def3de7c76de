//! The simulated agent over its socket, as the daemon's link talks to it: manual exposure, the
//! phone's own AE, and back.

use std::io::{Read, Write};
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixStream};
use std::sync::Arc;

use ati_bridge::{self as bridge, Applied, Body, Control, Decoder, Frame};
use ati_phone_sim::agent::{self, AgentConfig, Listener, World};

struct Host {
    s: UnixStream,
    d: Decoder,
    buf: Vec<u8>,
}

impl Host {
    fn next(&mut self) -> Body {
        let mut b = [0u8; 64 * 1024];
        loop {
            if let Some(m) = self.d.decode().expect("a well-formed message") {
                return m;
            }
            let n = self.s.read(&mut b).expect("read");
            assert!(n > 0, "the agent closed the stream");
            self.d.extend(&b[..n]);
        }
    }
    fn send(&mut self, body: Body) {
        self.buf.clear();
        bridge::encode(body, &mut self.buf);
        self.s.write_all(&self.buf).expect("write");
    }
    /// The next frame, skipping sensor samples and acks.
    fn frame(&mut self) -> (Frame, Applied) {
        loop {
            if let Body::Frame(f) = self.next() {
                let a = f.applied.expect("every frame says what it was taken with");
                return (f, a);
            }
        }
    }
}

/// A simulated agent on its own abstract socket, and a host that has exchanged hellos with it.
fn start(test: &str) -> (Host, bridge::Hello, agent::Agent) {
    let scenes = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../data/scenes");
    let cfg = AgentConfig { scenes: scenes.into(), fps: 500.0, ..AgentConfig::default() };
    let world = Arc::new(World::new(cfg).expect("the simulator"));
    let name = format!("ati-agent-{test}-test-{}", std::process::id());
    let agent = agent::spawn(world, Listener::bind(&format!("@{name}")).expect("listen"), |_| {});
    let s = UnixStream::connect_addr(&SocketAddr::from_abstract_name(&name).expect("name")).expect("connect");
    let mut h = Host { s, d: Decoder::new(bridge::MAX_MESSAGE), buf: Vec::new() };
    let phone = bridge::expect_hello(Some(h.next())).expect("the agent's hello");
    h.send(Body::Hello(bridge::hello("host", "agent test", 0)));
    (h, phone, agent)
}

fn mean_y(f: &Frame) -> f64 {
    let n = (f.width * f.height) as usize;
    f.data[..n].iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64
}

#[test]
fn the_phones_auto_exposure_runs_from_ae_on_until_a_manual_control() {
    let (mut h, phone, _agent) = start("ae");
    let depth = phone.cameras[0].pipeline_depth;

    // Manual and far too dark: the shortest exposure at the lowest ISO.
    h.send(Body::Control(Control {
        id: 1,
        exposure_ns: Some(20_000),
        iso: Some(50),
        ae: Some(false),
        ..Control::default()
    }));
    let (dark, a) = loop {
        let (f, a) = h.frame();
        if a.control_id == 1 {
            break (f, a);
        }
    };
    assert_eq!((a.exposure_ns, a.iso, a.ae), (20_000, 50, false));
    let dark_y = mean_y(&dark);

    // AE on: from the next frames on the phone meters and exposes by itself.
    h.send(Body::Control(Control { id: 2, ae: Some(true), ..Control::default() }));
    let mut seen = Vec::new();
    while seen.len() < 60 {
        let (f, a) = h.frame();
        if a.control_id == 2 {
            assert!(a.ae, "frames say AE is on");
            seen.push((mean_y(&f), a.exposure_ns as f64 * f64::from(a.iso)));
        }
    }
    let (bright_y, total) = seen[seen.len() - 1];
    assert!(total > 100.0 * 20_000.0 * 50.0, "AE raised exposure × ISO from 1e6 to {total:e}");
    assert!(bright_y > dark_y + 40.0, "mean luma {dark_y:.1} at the manual setting, {bright_y:.1} under AE");
    assert!(seen.windows(2).filter(|w| w[1].1 != w[0].1).count() > 10, "AE moves the exposure frame by frame");

    // A manual control ends AE, `depth` frames later like any control.
    h.send(Body::Control(Control {
        id: 3,
        exposure_ns: Some(5_000_000),
        iso: Some(200),
        ae: Some(false),
        ..Control::default()
    }));
    let mut after = 0;
    loop {
        let (_, a) = h.frame();
        if a.control_id == 3 {
            assert_eq!((a.exposure_ns, a.iso, a.ae), (5_000_000, 200, false), "manual again");
            break;
        }
        after += 1;
        assert!(a.ae && after < 100, "AE stays on until the control lands");
    }
    assert!(after >= depth as usize - 1, "the control took {after} frames, the pipeline is {depth} deep");
}

#[test]
fn a_control_the_agent_cannot_apply_is_refused_whole() {
    let (mut h, _, _agent) = start("refuse");
    let ack = |h: &mut Host| loop {
        if let Body::Ack(a) = h.next() {
            return a;
        }
    };
    h.send(Body::Control(Control {
        id: 1,
        exposure_ns: Some(2_000_000),
        iso: Some(400),
        ae: Some(false),
        ..Control::default()
    }));
    let a = ack(&mut h);
    assert!(a.ok, "{a:?}");
    // Exposure and ISO beside a crop: refused, and the exposure does not change either.
    h.send(Body::Control(Control {
        id: 2,
        exposure_ns: Some(8_000_000),
        iso: Some(100),
        roi: Some(0.5),
        ..Control::default()
    }));
    let a = ack(&mut h);
    assert!(!a.ok && a.control_id == 2 && a.error.contains("roi"), "{a:?}");
    assert_eq!((a.exposure_ns, a.iso), (2_000_000, 400), "the ack says what stays requested");
    h.send(Body::Control(Control { id: 3, hdr: Some(1), ..Control::default() }));
    let a = ack(&mut h);
    assert!(!a.ok && a.error.contains("hdr"), "{a:?}");
    for _ in 0..20 {
        let (_, a) = h.frame();
        assert_ne!(a.control_id, 2, "a refused control produced a frame");
        if a.control_id == 1 {
            assert_eq!((a.exposure_ns, a.iso), (2_000_000, 400));
        }
    }
}
