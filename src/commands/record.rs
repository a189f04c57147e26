//! `cannula record`: run a protocol on the digital twin, or record a bench
//! (Aurora, encoder board, command stream; each falling back to the twin)
//! into an MCAP log.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use cannula_recorder::bench::{self, BenchOptions, CommandSource, EncoderSource, TrackerSource};
use cannula_recorder::{RecordOptions, TwinConfig, protocol};

use super::{DataSkipped, load_robot};

static STOP: AtomicBool = AtomicBool::new(false);

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A built-in protocol (see `cannula protocols`) or a protocol .toml file.
    #[arg(long, required_unless_present = "commands", conflicts_with = "commands")]
    protocol: Option<String>,
    /// Commands instead of a protocol: csv:FILE (or FILE.csv) of `t_s,<joint>,...` rows (SI),
    /// or udp:HOST:PORT for JSON lines like {"arm1/distal": 0.5} (SI): on loopback only,
    /// or from any address with udp:HOST:PORT?key=FILE, each datagram signed
    /// (`cannula send`). Port 0 binds a free port and prints it.
    #[arg(long)]
    commands: Option<String>,
    /// Tracker: twin (default) or aurora:/dev/PORT[?baud=115200&reference=port:1&tip=port:2&mode=bx|tx].
    #[arg(long, default_value = "twin")]
    tracker: String,
    /// Encoders: twin (default), serial:/dev/PORT[?baud=115200] or tcp:HOST:PORT.
    #[arg(long, default_value = "twin")]
    encoders: String,
    /// Stream the replay overlays to a running Rerun viewer while recording
    /// (default URL rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, num_args = 0..=1, default_missing_value = crate::live::DEFAULT_URL)]
    live: Option<String>,
    /// Seconds to record (default: the protocol's length; required for udp commands
    /// unless you stop with Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// Robot description file (default: the built-in three-arm tool).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// The arm to drive (default: the protocol's, usually 1).
    #[arg(long)]
    arm: Option<usize>,
    /// Seed of the twin's noise and deviations.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A TOML file of twin parameters (SI, names as in docs/twin.md); the rest keep their defaults.
    #[arg(long, value_name = "FILE")]
    twin_config: Option<PathBuf>,
    /// The twin's parameters, from `--twin-config` (set by `run`).
    #[arg(skip)]
    twin: Box<TwinConfig>,
    /// Start of the log: Unix seconds, or UTC as 2026-01-31T12:00:00Z (default: now).
    #[arg(long)]
    start_time: Option<String>,
    /// Pace the virtual clock to the wall clock.
    #[arg(long)]
    realtime: bool,
    /// A calibration file (`cannula calibrate --out`) of the recorded arm: the
    /// protocol's joints become the desired ones (logged on
    /// /cannula/joints/desired), and the commands sent pre-compensate the
    /// fitted delay, geometry, static models, hysteresis and coupling.
    #[arg(long, value_name = "CAL.toml")]
    calibration: Option<PathBuf>,
    /// Slew a protocol or CSV that asks a joint to move faster than the robot
    /// file's max_speed allows (or to start away from home), instead of
    /// refusing it. Every command is slewed to the maximum speed either way;
    /// each slew is noted on /cannula/events.
    #[arg(long)]
    allow_slew: bool,
    /// Overwrite the output if it exists.
    #[arg(long)]
    force: bool,
    /// Output log.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(mut args: Args) -> anyhow::Result<()> {
    let robot = load_robot(args.robot.as_deref())?;
    if let Some(p) = &args.twin_config {
        args.twin = Box::new(TwinConfig::from_file(p)?);
    }
    let start_time_ns = match &args.start_time {
        Some(s) => parse_start_time(s).with_context(|| format!("--start-time {s}"))?,
        None => now_ns(),
    };
    if let Some(d) = args.duration {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration {d}: must be a positive number of seconds"
        );
    }
    let tracker = bench::parse_tracker_url(&args.tracker).map_err(|e| anyhow::anyhow!("--tracker {e}"))?;
    let encoders = bench::parse_encoder_url(&args.encoders).map_err(|e| anyhow::anyhow!("--encoders {e}"))?;
    let commands = match (&args.protocol, &args.commands) {
        (Some(p), _) => CommandSource::Protocol(protocol::resolve(p, &robot, args.arm)?),
        (None, Some(c)) => {
            if let Some(rest) = c.strip_prefix("udp:") {
                CommandSource::Udp(
                    bench::keyed::parse_udp_url(rest)
                        .map_err(anyhow::Error::msg)
                        .context("--commands")?,
                )
            } else {
                let path = c.strip_prefix("csv:").unwrap_or(c);
                let text = std::fs::read_to_string(path).with_context(|| format!("reading commands {path}"))?;
                CommandSource::Protocol(protocol::from_csv_str(&text, path, args.arm.unwrap_or(1))?)
            }
        }
        (None, None) => anyhow::bail!("give --protocol NAME|FILE or --commands csv:FILE|udp:HOST:PORT"),
    };
    // Ctrl-C (and SIGTERM) end the recording cleanly; a second one is not needed.
    ctrlc::set_handler(|| STOP.store(true, Ordering::Relaxed)).context("installing the Ctrl-C handler")?;
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = indicatif::ProgressBar::new(1000);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} recording [{bar:40}] {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    });
    let live_arm = args.arm.unwrap_or(match &commands {
        CommandSource::Protocol(p) => p.arm,
        CommandSource::Udp(_) => 1,
    });
    let (tap, live) = match &args.live {
        Some(url) => match crate::live::Live::start(url, &robot, live_arm, start_time_ns)? {
            Some((tx, live)) => (Some(tx), Some(live)),
            None => (None, None),
        },
        None => (None, None),
    };
    let result = record_with(args, robot, start_time_ns, tracker, encoders, commands, tap, bar);
    if let Some(live) = live {
        live.finish();
    }
    result
}

/// What both recording paths take from `run`.
struct Recording {
    robot: cannula_model::Robot,
    start_time_ns: i64,
    tap: Option<std::sync::mpsc::SyncSender<cannula_recorder::LiveSample>>,
    bar: Option<indicatif::ProgressBar>,
}

#[allow(clippy::too_many_arguments)]
fn record_with(
    args: Args,
    robot: cannula_model::Robot,
    start_time_ns: i64,
    tracker: TrackerSource,
    encoders: EncoderSource,
    commands: CommandSource,
    tap: Option<std::sync::mpsc::SyncSender<cannula_recorder::LiveSample>>,
    bar: Option<indicatif::ProgressBar>,
) -> anyhow::Result<()> {
    let on_device = !matches!(tracker, TrackerSource::Twin)
        || !matches!(encoders, EncoderSource::Twin)
        || matches!(commands, CommandSource::Udp(_));
    if args.calibration.is_some() && matches!(commands, CommandSource::Udp(_)) {
        anyhow::bail!(
            "--calibration pre-compensates a protocol's or a CSV's desired joints; UDP commands are sent as they come"
        );
    }
    let r = Recording {
        robot,
        start_time_ns,
        tap,
        bar,
    };
    match commands {
        CommandSource::Protocol(protocol) if !on_device => record_twin(args, r, protocol),
        commands => record_bench(args, r, tracker, encoders, commands),
    }
}

/// A protocol on the digital twin, on its virtual clock.
fn record_twin(args: Args, r: Recording, protocol: protocol::Protocol) -> anyhow::Result<()> {
    let Recording {
        robot,
        start_time_ns,
        tap,
        bar,
    } = r;
    let compensation = compensation_for(&args, &robot, args.arm.unwrap_or(protocol.arm))?;
    let mut options = RecordOptions {
        compensation,
        protocol,
        arm: args.arm,
        seed: args.seed,
        start_time_ns,
        realtime: args.realtime,
        out: args.out.clone(),
        overwrite: args.force,
        twin: (*args.twin).clone(),
        tap,
        allow_slew: args.allow_slew,
    };
    if let Some(d) = args.duration {
        options.protocol.duration_s = options.protocol.duration_s.min(d);
    }
    let summary = cannula_recorder::record(&robot, &options, &STOP, |t, total| show(&bar, t, Some(total)))
        .with_context(|| format!("recording {}", args.out.display()))?;
    finish(bar, summary.slewed);
    let total: u64 = summary.messages.values().sum();
    if summary.interrupted {
        eprintln!(
            "stopped at {:.1} s of {:.1} s; the log is complete up to there: {total} messages in {}",
            summary.recorded_s,
            summary.protocol_s,
            args.out.display()
        );
    } else if std::io::stderr().is_terminal() {
        eprintln!(
            "recorded {:.1} s, {total} messages, to {}",
            summary.recorded_s,
            args.out.display()
        );
    }
    Ok(())
}

/// A bench: real or emulated devices, or UDP commands, on the wall clock.
fn record_bench(
    args: Args,
    r: Recording,
    tracker: TrackerSource,
    encoders: EncoderSource,
    commands: CommandSource,
) -> anyhow::Result<()> {
    let Recording {
        robot,
        start_time_ns,
        tap,
        bar,
    } = r;
    let arm = match (&commands, args.arm) {
        (_, Some(a)) => a,
        (CommandSource::Protocol(p), None) => p.arm,
        (CommandSource::Udp(_), None) => 1,
    };
    let commands = match commands {
        CommandSource::Protocol(mut p) => {
            p.arm = arm;
            p.resolve_tips(&robot)?;
            CommandSource::Protocol(p)
        }
        c => c,
    };
    let source_text = format!(
        "tracker {} · encoders {} · commands {}",
        args.tracker,
        args.encoders,
        args.commands
            .clone()
            .or(args.protocol.clone().map(|p| format!("protocol {p}")))
            .unwrap_or_default()
    );
    let options = BenchOptions {
        tracker,
        encoders,
        commands,
        arm,
        seed: args.seed,
        start_time_ns,
        duration_s: args.duration,
        out: args.out.clone(),
        overwrite: args.force,
        twin: (*args.twin).clone(),
        source_text,
        tap,
        compensation: compensation_for(&args, &robot, arm)?,
        allow_slew: args.allow_slew,
    };
    let summary = bench::record_bench(&robot, &options, &STOP, |t, total| show(&bar, t, total))
        .with_context(|| format!("recording {}", args.out.display()))?;
    finish(bar, summary.slewed);
    let total: u64 = summary.messages.values().sum();
    eprintln!(
        "{} {:.1} s, {total} messages ({} tracker frames, {} without a tip), to {}",
        if summary.interrupted {
            "stopped after"
        } else {
            "recorded"
        },
        summary.recorded_s,
        summary.tracker_frames,
        summary.frames_without_tip,
        args.out.display()
    );
    match summary.losses() {
        Some(lost) => Err(DataSkipped(format!(
            "{} is complete and readable, but data was lost: {lost}",
            args.out.display()
        ))
        .into()),
        None => Ok(()),
    }
}

/// The progress bar at `t_s` of `total_s` (a spinner when the length is open).
fn show(bar: &Option<indicatif::ProgressBar>, t_s: f64, total_s: Option<f64>) {
    if let Some(bar) = bar {
        match total_s {
            Some(total) => {
                bar.set_position(((t_s / total.max(1e-9)) * 1000.0) as u64);
                bar.set_message(format!("{t_s:.0} / {total:.0} s"));
            }
            None => {
                bar.tick();
                bar.set_message(format!("{t_s:.0} s"));
            }
        }
    }
}

/// The bar cleared, and the slews said.
fn finish(bar: Option<indicatif::ProgressBar>, slewed: u64) {
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    note_slews(slewed);
}

/// Says on stderr that commands were slewed, when they were.
fn note_slews(slewed: u64) {
    if slewed > 0 {
        eprintln!(
            "note: {slewed} commands were faster than their joints may move and were slewed to the robot file's maximum speeds (see /cannula/events)"
        );
    }
}

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(i64::MAX as u128) as i64)
}

/// Unix seconds (`1767225600` or `1767225600.5`) or `YYYY-MM-DDTHH:MM:SS[.f]Z`.
fn parse_start_time(s: &str) -> anyhow::Result<i64> {
    if let Ok(secs) = s.parse::<f64>() {
        anyhow::ensure!(
            secs.is_finite() && (0.0..9.2e9).contains(&secs),
            "must be between 1970 and 2261"
        );
        return Ok((secs * 1e9).round() as i64);
    }
    let rest = s
        .strip_suffix('Z')
        .context("expected Unix seconds or UTC time ending in Z")?;
    let (date, clock) = rest.split_once('T').context("expected YYYY-MM-DDTHH:MM:SSZ")?;
    let d: Vec<&str> = date.split('-').collect();
    let c: Vec<&str> = clock.split(':').collect();
    anyhow::ensure!(d.len() == 3 && c.len() == 3, "expected YYYY-MM-DDTHH:MM:SSZ");
    let (y, m, day): (i64, i64, i64) = (d[0].parse()?, d[1].parse()?, d[2].parse()?);
    let (hh, mm, ss): (i64, i64, f64) = (c[0].parse()?, c[1].parse()?, c[2].parse()?);
    anyhow::ensure!(
        (1..=12).contains(&m) && (1..=31).contains(&day) && hh < 24 && mm < 60 && (0.0..61.0).contains(&ss),
        "out of range"
    );
    // Days from the civil date (Howard Hinnant's algorithm).
    let y2 = if m <= 2 { y - 1 } else { y };
    let era = y2.div_euclid(400);
    let yoe = y2 - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    anyhow::ensure!(days >= 0, "must be after 1970");
    Ok(((days * 86_400 + hh * 3600 + mm * 60) as f64 * 1e9 + ss * 1e9).round() as i64)
}

/// The calibrated model of `arm` that `--calibration` names, if it does.
fn compensation_for(
    args: &Args,
    robot: &cannula_model::Robot,
    arm: usize,
) -> anyhow::Result<Option<cannula_model::calibration::CalibratedArm>> {
    Ok(
        match cannula_analyzer::session::LoadedCalibration::load_if(args.calibration.as_deref())? {
            Some(cal) => Some(cal.for_arm(robot, arm)?),
            None => None,
        },
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn start_times_parse() {
        assert_eq!(super::parse_start_time("0").unwrap(), 0);
        // 2026-01-01T00:00:00Z is 1767225600 s after the epoch.
        assert_eq!(
            super::parse_start_time("2026-01-01T00:00:00Z").unwrap(),
            1_767_225_600_000_000_000
        );
        assert_eq!(
            super::parse_start_time("2000-03-01T12:30:15.5Z").unwrap(),
            951_913_815_500_000_000
        );
        assert!(super::parse_start_time("yesterday").is_err());
    }
}
