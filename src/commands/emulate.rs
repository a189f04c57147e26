//! `cannula emulate aurora|encoder-board|bench`: byte-level peers of the real
//! devices, driven by the twin's plant on the wall clock, for tests and demos.

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use cannula_recorder::emulator::{self, BoardListen, EmulatorOptions, Fault};
use cannula_recorder::{TwinConfig, protocol};

use super::load_robot;

static STOP: AtomicBool = AtomicBool::new(false);

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Device {
    /// The NDI Aurora on a pseudo-terminal.
    Aurora,
    /// The encoder board on TCP or a pseudo-terminal.
    EncoderBoard,
    /// Both, on one plant: the board's setpoints move what the Aurora sees.
    Bench,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    device: Device,
    /// A stable path for the Aurora's pseudo-terminal (a symlink, kept across an unplug fault).
    #[arg(long)]
    aurora_link: Option<PathBuf>,
    /// Where the board listens: tcp:HOST:PORT (port 0 picks a free one), pty or pty:LINK.
    #[arg(long, default_value = "tcp:127.0.0.1:7000")]
    board: String,
    /// Robot description file (default: the built-in three-arm tool).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// The arm the tip sensor is on.
    #[arg(long, default_value_t = 1)]
    arm: usize,
    /// Seed of the twin's noise and deviations.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Moves the robot by this protocol when there is no board (aurora alone).
    #[arg(long)]
    protocol: Option<String>,
    /// DEVICE:KIND@START[+DURATION], s after tracking (TSTART) or streaming (START) begins.
    /// KIND: crc, garbage, missing-tool, stall, unplug. Repeatable.
    #[arg(long)]
    fault: Vec<String>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let robot = load_robot(args.robot.as_deref())?;
    robot.arm(args.arm).with_context(|| format!("--arm {}", args.arm))?;
    let faults = args
        .fault
        .iter()
        .map(|f| f.parse::<Fault>().map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let protocol = args
        .protocol
        .as_deref()
        .map(|p| protocol::resolve(p, &robot, Some(args.arm)))
        .transpose()?;
    let board: BoardListen = args.board.parse().map_err(anyhow::Error::msg)?;
    let options = EmulatorOptions {
        aurora: matches!(args.device, Device::Aurora | Device::Bench).then(|| args.aurora_link.clone()),
        board: matches!(args.device, Device::EncoderBoard | Device::Bench).then_some(board),
        seed: args.seed,
        arm: args.arm,
        protocol,
        faults,
        twin: TwinConfig::default(),
    };
    ctrlc::set_handler(|| STOP.store(true, Ordering::Relaxed)).context("installing the Ctrl-C handler")?;
    if let Some(d) = args.duration {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration {d}: must be positive");
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs_f64(d));
            STOP.store(true, Ordering::Relaxed);
        });
    }
    emulator::run(&robot, &options, &STOP, |line| {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    })?;
    Ok(())
}
