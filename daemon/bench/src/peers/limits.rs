//! The physical floors the stages are set against, measured in the same run on this machine:
//! copying a frame once (memory bandwidth), dense single-thread f32 arithmetic (GFLOP/s of an
//! sgemm), one `ln` + `exp` (the scalar rule's transcendentals), and a loopback TCP round trip
//! (what any RPC pays before it does anything).

use std::hint::black_box;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};

use nalgebra::DMatrix;

use super::timing::{Spread, calibrate, sample};

/// What this machine does, measured once per run.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Machine {
    /// Single-thread f32 GFLOP/s of a 256×256 sgemm (matrixmultiply, through nalgebra).
    pub sgemm_gflops: f64,
    /// ns for one `ln` followed by one `exp` (f64, dependent).
    pub ln_exp_ns: f64,
    /// ns for a 64-byte ping-pong over loopback TCP (one round trip, Nagle off).
    pub loopback_rtt_ns: f64,
}

/// ns to copy `bytes` once with the C library's memcpy (read once, write once): the floor of any
/// pass over a frame of that size.
pub fn copy_ns(bytes: usize, samples: usize) -> f64 {
    let src: Vec<u8> = (0..bytes).map(|i| (i * 31) as u8).collect();
    let mut dst = vec![0u8; bytes];
    let mut f = || {
        dst.copy_from_slice(black_box(&src));
        black_box(&mut dst);
    };
    let n = calibrate(&mut f);
    Spread::of(&sample(&mut f, n, samples)).median
}

fn sgemm_gflops(samples: usize) -> f64 {
    const N: usize = 256;
    let a = DMatrix::<f32>::from_fn(N, N, |i, j| ((i * 7 + j * 3) % 17) as f32 / 17.0);
    let b = DMatrix::<f32>::from_fn(N, N, |i, j| ((i * 5 + j * 11) % 13) as f32 / 13.0);
    let mut c = DMatrix::<f32>::zeros(N, N);
    let mut f = || {
        a.mul_to(black_box(&b), &mut c);
        black_box(&mut c);
    };
    let n = calibrate(&mut f);
    let ns = Spread::of(&sample(&mut f, n, samples)).median;
    2.0 * (N * N * N) as f64 / ns
}

fn ln_exp_ns(samples: usize) -> f64 {
    let mut x = 1.5f64;
    let mut f = || {
        // Dependent: each result feeds the next call, as in a map evaluation.
        x = black_box(x.ln().exp() + 1e-9);
    };
    let n = calibrate(&mut f);
    Spread::of(&sample(&mut f, n, samples)).median
}

fn loopback_rtt_ns(rounds: usize) -> Option<f64> {
    let l = TcpListener::bind("127.0.0.1:0").ok()?;
    let addr = l.local_addr().ok()?;
    let echo = std::thread::spawn(move || -> Option<()> {
        let (mut s, _) = l.accept().ok()?;
        s.set_nodelay(true).ok()?;
        let mut buf = [0u8; 64];
        loop {
            if s.read_exact(&mut buf).is_err() {
                return Some(());
            }
            s.write_all(&buf).ok()?;
        }
    });
    let mut c = TcpStream::connect(addr).ok()?;
    c.set_nodelay(true).ok()?;
    let mut buf = [7u8; 64];
    let mut times = Vec::with_capacity(rounds);
    for i in 0..rounds + 100 {
        let t = std::time::Instant::now();
        c.write_all(&buf).ok()?;
        c.read_exact(&mut buf).ok()?;
        if i >= 100 {
            times.push(t.elapsed().as_nanos() as f64);
        }
    }
    drop(c);
    let _ = echo.join();
    Some(Spread::of(&times).median)
}

impl Machine {
    pub fn measure(samples: usize) -> Machine {
        Machine {
            sgemm_gflops: sgemm_gflops(samples),
            ln_exp_ns: ln_exp_ns(samples),
            loopback_rtt_ns: loopback_rtt_ns(2000).unwrap_or(f64::NAN),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_floors_are_positive_and_finite() {
        let m = Machine::measure(3);
        assert!(m.sgemm_gflops.is_finite() && m.sgemm_gflops > 0.0, "{m:?}");
        assert!(m.ln_exp_ns.is_finite() && m.ln_exp_ns > 0.0, "{m:?}");
        assert!(m.loopback_rtt_ns.is_finite() && m.loopback_rtt_ns > 0.0, "{m:?}");
        assert!(copy_ns(1 << 16, 3) > 0.0);
    }
}
