//! What the in-process L4 costs in resident memory and time per call, with ONNX Runtime's arena
//! and without: `cargo run --release -p ati-l4-models --example l4_memory -- [arena|lean] [calls] [arena|lean (L3)]`.
//! Loads the camera's L3 session (arena, as the daemon does) and the L4 model in the given mode
//! behind `LocalL4` (its own thread, as `atid serve` runs it), runs one L3 call per L4 call on a
//! 320×240 frame, and prints VmRSS after each stage and the median times. Run each mode in its own
//! process: freed memory is not always returned to the OS.

use std::path::Path;
use std::time::Instant;

use ati_camera::classifier::{self, Classifier, INPUT, Memory, View};
use ati_camera::photo::Frame;
use ati_l4::escalator::ImageL4;
use ati_l4::local::LocalL4;
use ati_l4_models::ImagenetL4;

fn rss_mb() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .unwrap_or(f64::NAN)
        / 1024.0
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let memory = match args.next().as_deref() {
        Some("lean") => Memory::Lean,
        Some("arena") | None => Memory::Arena,
        Some(o) => anyhow::bail!("unknown mode {o} (arena|lean)"),
    };
    let calls: usize = args.next().map(|c| c.parse()).transpose()?.unwrap_or(20);
    let l3_memory = if args.next().as_deref() == Some("lean") { Memory::Lean } else { Memory::Arena };
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/efficientnet-lite0");
    println!("L4 {memory:?}, L3 {l3_memory:?}, {calls} calls");
    println!("start: {:.1} MB", rss_mb());
    let mut l3 =
        Classifier::load_with(&dir.join("efficientnet_lite0.onnx"), &dir.join("imagenet_labels.txt"), 1, l3_memory)?;
    println!("L3 session loaded: {:.1} MB", rss_mb());
    let l4 = LocalL4::new(std::sync::Arc::new(ImagenetL4::load_with(&dir, 1, memory)?))?;
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    println!("L4 session loaded: {:.1} MB", rss_mb());
    let frame = Frame { width: 320, height: 240, rgb: (0..320 * 240 * 3).map(|i| ((i * 7) % 251) as u8).collect() };
    let mut input = vec![0.0f32; 3 * INPUT * INPUT];
    let (mut t3, mut t4) = (Vec::new(), Vec::new());
    for i in 0..calls {
        let t = Instant::now();
        classifier::preprocess(&frame, View::centre(320, 240), &mut input);
        l3.classify(&input, 1)?;
        t3.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        rt.block_on(l4.classify_rgb(320, 240, frame.rgb.clone(), std::time::Duration::from_secs(10)))
            .map_err(|e| anyhow::anyhow!("L4: {e}"))?;
        t4.push(t.elapsed().as_secs_f64() * 1e3);
        if i == 0 {
            println!("after the first L3 + L4 call: {:.1} MB", rss_mb());
        }
    }
    println!("after {calls} calls: {:.1} MB", rss_mb());
    println!("median L3 {:.2} ms, L4 (6-view TTA) {:.2} ms", median(t3), median(t4));
    Ok(())
}
