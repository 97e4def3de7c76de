//! `ati-phone-sim device --listen 127.0.0.1:5555 --sandbox DIR`: an emulated phone that the real
//! adb server reaches with `adb connect 127.0.0.1:5555`.
//! `ati-phone-sim agent --listen @ati-camera|HOST:PORT`: the simulated camera agent alone.
//! `--faults ADDR` (device) takes fault commands while a host is attached ([`ati_phone_sim::faults`]).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context as _;
use ati_camera::track::Light;
use ati_phone_sim::agent::{self, AgentConfig, Listener, World};
use ati_phone_sim::device::{self, Phone};
use clap::{Args, Parser, Subcommand};

#[derive(Parser)]
#[command(version, about = "An emulated phone for ATI's adb camera backend")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// An adb device on TCP (`adb connect ADDR` reaches it), with shell, sync and localabstract.
    Device {
        #[arg(long, default_value = "127.0.0.1:5555")]
        listen: String,
        /// The folder that stands for /data/local/tmp (created if missing).
        #[arg(long)]
        sandbox: PathBuf,
        /// Take fault commands on this TCP address, one per line: `stall SECONDS`, `truncate`,
        /// `oversize`, `kill-agent` (each answered `ok …` or `error …`).
        #[arg(long, value_name = "ADDR")]
        faults: Option<String>,
        #[command(flatten)]
        camera: CameraArgs,
    },
    /// The simulated agent alone: `@NAME` (abstract unix socket) or HOST:PORT.
    Agent {
        #[arg(long, default_value = "@ati-camera")]
        listen: String,
        #[command(flatten)]
        camera: CameraArgs,
    },
}

#[derive(Args)]
struct CameraArgs {
    /// Folder with scenes.toml.
    #[arg(long, default_value = "data/scenes")]
    scenes: PathBuf,
    /// Show only this scene of the folder, every lap (the camera pointed at one object).
    #[arg(long)]
    scene: Option<String>,
    #[arg(long, default_value = "alternating", value_parser = ["bright", "dark", "alternating"])]
    light: String,
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// The exposure range the camera reports, µs.
    #[arg(long, default_value = "20,100000", value_delimiter = ',')]
    exposure_us: Vec<i64>,
    /// The ISO range the camera reports.
    #[arg(long, default_value = "50,3200", value_delimiter = ',')]
    iso: Vec<i32>,
    #[arg(long, default_value_t = 3)]
    pipeline_depth: u32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value = "SM-S931B")]
    model: String,
}

impl CameraArgs {
    fn world(&self) -> anyhow::Result<Arc<World>> {
        let light = match self.light.as_str() {
            "bright" => Light::Bright,
            "dark" => Light::Dark,
            _ => Light::Alternating,
        };
        let (e, i) = (&self.exposure_us, &self.iso);
        anyhow::ensure!(e.len() == 2 && e[0] > 0 && e[0] <= e[1], "--exposure-us MIN,MAX with 0 < MIN <= MAX");
        anyhow::ensure!(i.len() == 2 && i[0] > 0 && i[0] <= i[1], "--iso MIN,MAX with 0 < MIN <= MAX");
        let cfg = AgentConfig {
            scenes: self.scenes.clone(),
            scene: self.scene.clone(),
            light,
            fps: self.fps,
            exposure_ns: (e[0] * 1000, e[1] * 1000),
            iso: (i[0], i[1]),
            pipeline_depth: self.pipeline_depth,
            seed: self.seed,
            model: self.model.clone(),
        };
        Ok(Arc::new(World::new(cfg)?))
    }
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().cmd {
        Cmd::Device { listen, sandbox, faults, camera } => {
            let world = camera.world()?;
            std::fs::create_dir_all(&sandbox)
                .with_context(|| format!("cannot create the sandbox {}", sandbox.display()))?;
            let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
            rt.block_on(async move {
                let l = tokio::net::TcpListener::bind(&listen)
                    .await
                    .with_context(|| format!("cannot listen on {listen}"))?;
                eprintln!("ati-phone-sim: adb device {} on {listen} (sandbox {})", camera.model, sandbox.display());
                if let Some(addr) = faults {
                    let f = tokio::net::TcpListener::bind(&addr)
                        .await
                        .with_context(|| format!("cannot listen for faults on {addr}"))?;
                    eprintln!("ati-phone-sim: fault commands on {addr}");
                    tokio::spawn(ati_phone_sim::faults::serve(f, world.faults.clone()));
                }
                let phone = Arc::new(Phone::new(camera.model.clone(), sandbox, world));
                device::serve(l, phone).await.context("accept")
            })
        }
        Cmd::Agent { listen, camera } => {
            let world = camera.world()?;
            let l = Listener::bind(&listen)?;
            let a = agent::spawn(world, l, |line| eprintln!("{line}"));
            while a.is_running() {
                std::thread::sleep(std::time::Duration::from_millis(200));
            }
            Ok(())
        }
    }
}
