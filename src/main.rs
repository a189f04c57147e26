//! `cannula`: record, replay and analyze experiments on tendon-driven continuum
//! robots. This binary only parses arguments, calls the libraries and maps the
//! result to an exit code: 0 ok, 1 error, 2 usage, 3 done but data was skipped
//! or lost.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod analysis_args;
mod commands;
mod hint;
mod live;
mod progress;

#[derive(Debug, Parser)]
#[command(name = "cannula", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Forward kinematics of one arm: tip pose for the given joint values.
    Fk(commands::fk::Args),
    /// Inverse kinematics of one arm: joints, within the limits, that put its tip at a point.
    Ik(commands::ik::Args),
    /// Reachable workspace of every arm over its joint limits.
    Workspace(commands::workspace::Args),
    /// Record a protocol on the digital twin, or a bench (Aurora, encoder board, commands), into an MCAP log.
    Record(commands::record::Args),
    /// List the built-in protocols.
    Protocols(commands::protocols::Args),
    /// Topics, counts, rates, duration and metadata of a log.
    Info(commands::info::Args),
    /// A log through the kinematic model into a Rerun .rrd.
    Replay(commands::replay::Args),
    /// Error tables (RMSE, MAE, max) of one log or an archive.
    Errors(commands::errors::Args),
    /// One self-contained HTML page: each log's Table I rows and the paper's figures (Figs. 8–10).
    Report(commands::report::Args),
    /// Fit lag, static models, hysteresis, coupling and geometry to logs; write a calibration file.
    Calibrate(commands::calibrate::Args),
    /// The paper's experiments on the twin, replayed, with a Table I.
    Demo(commands::demo::Args),
    /// Keep every complete chunk and message of a broken log, with new indexes and summary.
    Recover(commands::recover::Args),
    /// Emulate the Aurora and the encoder board (byte level, driven by the twin) for tests and demos.
    Emulate(commands::emulate::Args),
    /// Send one signed JSON command to a keyed `record --commands udp:HOST:PORT?key=FILE`.
    Send(commands::send::Args),
}

fn main() -> ExitCode {
    // A reader that stops early (`cannula protocols | head`) closes the pipe;
    // printing then fails. That ends the output, not the program with a panic.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(0);
        }
        default_hook(info);
    }));
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fk(args) => commands::fk::run(args),
        Command::Ik(args) => commands::ik::run(args),
        Command::Workspace(args) => commands::workspace::run(args),
        Command::Record(args) => commands::record::run(args),
        Command::Protocols(args) => commands::protocols::run(args),
        Command::Info(args) => commands::info::run(args),
        Command::Replay(args) => commands::replay::run(args),
        Command::Errors(args) => commands::errors::run(args),
        Command::Report(args) => commands::report::run(args),
        Command::Calibrate(args) => commands::calibrate::run(args),
        Command::Demo(args) => commands::demo::run(args),
        Command::Recover(args) => commands::recover::run(args),
        Command::Emulate(args) => commands::emulate::run(args),
        Command::Send(args) => commands::send::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            if let Some(skipped) = err.downcast_ref::<commands::DataSkipped>() {
                eprintln!("warning: {skipped}");
                return ExitCode::from(3);
            }
            eprintln!("error: {}{}", chain_text(&err), hint::flag_hint(&err));
            ExitCode::from(1)
        }
    }
}

/// The error and its causes joined by ": ", as `{:#}` does, without the
/// causes whose text the message before already ends with (an error whose
/// own text includes its source's, as `mcap`'s I/O errors do, repeated it).
fn chain_text(err: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in err.chain() {
        let part = cause.to_string();
        if text.ends_with(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::chain_text;

    #[derive(Debug, thiserror::Error)]
    #[error("I/O error from writing: {0}")]
    struct Inner(#[source] std::io::Error);

    #[test]
    fn a_cause_the_message_already_ends_with_is_said_once() {
        let io = std::io::Error::other("No space left on device");
        let err = anyhow::Error::new(Inner(io)).context("writing /dev/full");
        assert_eq!(
            chain_text(&err),
            "writing /dev/full: I/O error from writing: No space left on device"
        );
        let plain = anyhow::anyhow!("no log could be analyzed").context("errors");
        assert_eq!(chain_text(&plain), "errors: no log could be analyzed");
    }
}
