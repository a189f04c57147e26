//! The device threads of a bench recording: one per device, each connecting,
//! reading and reconnecting on its own and sending what it got (or lost) to
//! the recording loop; and the wait for every device's first sample.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use cannula_devices::aurora::{Aurora, AuroraConfig};
use cannula_devices::board::{BoardAddress, BoardEvent, BoardMessage, EncoderBoard};

use super::{BenchOptions, EncoderSource, TrackerSource};
use crate::RecordError;

/// What the tracker thread reports.
pub(super) enum TrackerMsg {
    Frame {
        at: Instant,
        frame: cannula_devices::aurora::Frame,
    },
    Lost {
        at: Instant,
        reason: String,
    },
    Back {
        at: Instant,
    },
    Bad,
}

/// What the board thread reports.
pub(super) enum BoardMsg {
    Counts { at: Instant, t_us: u64, counts: Vec<i64> },
    Lost { at: Instant, reason: String },
    Back { at: Instant },
    Bad(String),
    Nak(String),
}

/// Host time of `at` on the log's clock: `start` plus the time since `t0`
/// (moments before `t0` read as `start`).
pub(super) fn host_ns(at: Instant, t0: Instant, start: i64) -> i64 {
    start + at.saturating_duration_since(t0).as_nanos().min(i64::MAX as u128 / 2) as i64
}

/// Runs the Aurora: connects (again after a loss) and reads frames until `stop` or `done`.
pub(super) fn spawn_tracker(
    config: AuroraConfig,
    stop: &'static AtomicBool,
    done: std::sync::Arc<AtomicBool>,
) -> mpsc::Receiver<TrackerMsg> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut aurora: Option<Aurora> = None;
        let mut lost = false;
        while !stop.load(Ordering::Relaxed) && !done.load(Ordering::Relaxed) {
            let Some(a) = aurora.as_mut() else {
                match Aurora::connect(&config) {
                    Ok(a) => {
                        let (r, t) = a.handles();
                        let describe = |h: u8| {
                            a.tools
                                .iter()
                                .find(|(x, _)| *x == h)
                                .map_or(format!("handle {h:02X}"), |(_, i)| {
                                    format!("handle {h:02X}, port {}, serial {}", i.port, i.serial_number)
                                })
                        };
                        eprintln!(
                            "aurora {}: tracking; reference {}; tip {}",
                            config.path,
                            describe(r),
                            describe(t)
                        );
                        if lost {
                            let _ = tx.send(TrackerMsg::Back { at: Instant::now() });
                            lost = false;
                        }
                        aurora = Some(a);
                    }
                    Err(e) => {
                        if !lost {
                            let _ = tx.send(TrackerMsg::Lost {
                                at: Instant::now(),
                                reason: e.to_string(),
                            });
                            lost = true;
                        }
                        std::thread::sleep(Duration::from_millis(300));
                    }
                }
                continue;
            };
            match a.next_frame() {
                Ok(frame) => {
                    let _ = tx.send(TrackerMsg::Frame {
                        at: Instant::now(),
                        frame,
                    });
                }
                Err(e) if !e.is_lost() => {
                    let _ = tx.send(TrackerMsg::Bad);
                }
                Err(e) => {
                    let _ = tx.send(TrackerMsg::Lost {
                        at: Instant::now(),
                        reason: e.to_string(),
                    });
                    lost = true;
                    aurora = None;
                }
            }
        }
        if let Some(a) = aurora {
            a.stop();
        }
    });
    rx
}

/// Runs the encoder board: sends the latest setpoints, reads counts, and
/// reconnects a board that went quiet or away.
pub(super) fn spawn_board(
    address: BoardAddress,
    motors: usize,
    rate_hz: u32,
    stop: &'static AtomicBool,
    done: std::sync::Arc<AtomicBool>,
) -> (mpsc::Sender<Vec<i64>>, mpsc::Receiver<BoardMsg>) {
    let (set_tx, set_rx) = mpsc::channel::<Vec<i64>>();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut board: Option<EncoderBoard> = None;
        let mut lost = false;
        let mut last_enc = Instant::now();
        while !stop.load(Ordering::Relaxed) && !done.load(Ordering::Relaxed) {
            let Some(b) = board.as_mut() else {
                match EncoderBoard::connect(&address, motors, rate_hz) {
                    Ok(b) => {
                        if lost {
                            let _ = tx.send(BoardMsg::Back { at: Instant::now() });
                            lost = false;
                        }
                        last_enc = Instant::now();
                        board = Some(b);
                    }
                    Err(e) => {
                        if !lost {
                            let _ = tx.send(BoardMsg::Lost {
                                at: Instant::now(),
                                reason: e.to_string(),
                            });
                            lost = true;
                        }
                        std::thread::sleep(Duration::from_millis(300));
                    }
                }
                continue;
            };
            // The latest setpoints only; older ones are stale.
            let mut latest = None;
            while let Ok(sp) = set_rx.try_recv() {
                latest = Some(sp);
            }
            let mut failure = None;
            if let Some(sp) = latest
                && let Err(e) = b.set(&sp)
            {
                failure = Some(e.to_string());
            }
            while failure.is_none() {
                match b.events.recv_timeout(Duration::from_millis(2)) {
                    Ok(BoardEvent::Message(BoardMessage::Enc { t_us, counts })) => {
                        last_enc = Instant::now();
                        if lost {
                            let _ = tx.send(BoardMsg::Back { at: Instant::now() });
                            lost = false;
                        }
                        let _ = tx.send(BoardMsg::Counts {
                            at: Instant::now(),
                            t_us,
                            counts,
                        });
                    }
                    Ok(BoardEvent::Message(BoardMessage::Nak { seq, reason })) => {
                        let _ = tx.send(BoardMsg::Nak(format!("setpoint {seq}: {reason}")));
                    }
                    Ok(BoardEvent::Message(BoardMessage::Err(text))) => {
                        let _ = tx.send(BoardMsg::Bad(format!("the board said: {text}")));
                    }
                    Ok(BoardEvent::Message(_)) => {}
                    Ok(BoardEvent::BadLine(l)) => {
                        let _ = tx.send(BoardMsg::Bad(l));
                    }
                    Ok(BoardEvent::Closed(reason)) => failure = Some(reason),
                    Err(mpsc::RecvTimeoutError::Timeout) => break,
                    Err(mpsc::RecvTimeoutError::Disconnected) => failure = Some("the link ended".into()),
                }
            }
            // A board that goes quiet is a gap; one quiet for long is dropped and reconnected
            // (it may have restarted and need START again).
            if failure.is_none() && !lost && last_enc.elapsed() > Duration::from_millis(500) {
                let _ = tx.send(BoardMsg::Lost {
                    // The gap began after the last sample, not when it was noticed.
                    at: last_enc,
                    reason: "no counts for 0.5 s (the board stopped streaming)".into(),
                });
                lost = true;
            }
            if failure.is_none() && last_enc.elapsed() > Duration::from_secs(3) {
                failure = Some("no counts for 3 s; reconnecting".into());
            }
            if let Some(reason) = failure {
                if !lost {
                    let _ = tx.send(BoardMsg::Lost {
                        at: Instant::now(),
                        reason,
                    });
                }
                lost = true;
                if let Some(b) = board.take() {
                    b.stop();
                }
            }
        }
        if let Some(b) = board {
            b.stop();
        }
    });
    (set_tx, rx)
}

/// How long a device may take to connect and send its first sample.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(15);

/// How often the wait says what it is waiting for.
pub const WAIT_REPORT_EVERY: Duration = Duration::from_secs(3);

/// Waits for the first tracker frame and the first encoder sample, saying on
/// stderr every [`WAIT_REPORT_EVERY`] what it waits for and what each device
/// last said. A device that does not come up in [`CONNECT_TIMEOUT`], or a
/// stop (Ctrl-C) during the wait, is [`RecordError::NothingRecorded`] with
/// the same account: the caller then leaves no log behind.
pub(super) fn wait_for_devices(
    tracker: Option<&mpsc::Receiver<TrackerMsg>>,
    board: Option<&(mpsc::Sender<Vec<i64>>, mpsc::Receiver<BoardMsg>)>,
    options: &BenchOptions,
    stop: &AtomicBool,
) -> Result<(), RecordError> {
    let started = Instant::now();
    let deadline = started + CONNECT_TIMEOUT;
    let mut next_report = started + WAIT_REPORT_EVERY;
    let (mut tracker_ok, mut board_ok) = (tracker.is_none(), board.is_none());
    let (mut tracker_said, mut board_said) = (String::from("nothing yet"), String::from("nothing yet"));
    let waiting_for = |tracker_ok: bool, board_ok: bool, tracker_said: &str, board_said: &str| {
        let mut parts = Vec::new();
        if !tracker_ok && let TrackerSource::Aurora(c) = &options.tracker {
            parts.push(format!(
                "the Aurora at {} to start tracking (last: {tracker_said})",
                c.path
            ));
        }
        if !board_ok && let EncoderSource::Board(a) = &options.encoders {
            parts.push(format!("the encoder board at {a} to send counts (last: {board_said})"));
        }
        parts.join("; ")
    };
    while !(tracker_ok && board_ok) {
        let now = Instant::now();
        let waited = now.duration_since(started).as_secs_f64();
        if stop.load(Ordering::Relaxed) {
            return Err(RecordError::NothingRecorded(format!(
                "stopped after {waited:.1} s while waiting for {}; nothing was recorded",
                waiting_for(tracker_ok, board_ok, &tracker_said, &board_said)
            )));
        }
        if now > deadline {
            return Err(RecordError::NothingRecorded(format!(
                "gave up after {} s waiting for {}; nothing was recorded",
                CONNECT_TIMEOUT.as_secs(),
                waiting_for(tracker_ok, board_ok, &tracker_said, &board_said)
            )));
        }
        if now >= next_report {
            eprintln!(
                "waiting {waited:.0} s (of {}) for {}",
                CONNECT_TIMEOUT.as_secs(),
                waiting_for(tracker_ok, board_ok, &tracker_said, &board_said)
            );
            next_report += WAIT_REPORT_EVERY;
        }
        if let Some(rx) = tracker {
            while let Ok(m) = rx.try_recv() {
                match m {
                    TrackerMsg::Frame { .. } => tracker_ok = true,
                    TrackerMsg::Lost { reason, .. } => tracker_said = reason,
                    TrackerMsg::Bad => tracker_said = "a reply with a bad CRC or bytes".into(),
                    TrackerMsg::Back { .. } => {}
                }
            }
        }
        if let Some((_, rx)) = board {
            while let Ok(m) = rx.try_recv() {
                match m {
                    BoardMsg::Counts { .. } => board_ok = true,
                    BoardMsg::Lost { reason, .. } => board_said = reason,
                    BoardMsg::Bad(text) | BoardMsg::Nak(text) => board_said = text,
                    BoardMsg::Back { .. } => {}
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}
