//! `cannula record --live [URL]`: the replay overlays while recording, sent to
//! a running Rerun viewer over gRPC through the same `log_replay` that writes
//! `.rrd` files. A viewer that is not there, or goes away, costs a warning,
//! never the recording: the recorder only ever `try_send`s samples here.

use std::net::{TcpStream, ToSocketAddrs};
use std::path::Path;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cannula_analyzer::rrd::{self, Window};
use cannula_analyzer::{Align, JointSource, LogData, analyze};
use cannula_model::Robot;
use cannula_recorder::LiveSample;

/// The default viewer address, as `rerun` serves it.
pub const DEFAULT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// How often the view is brought up to date.
const PERIOD: Duration = Duration::from_millis(500);

/// The host:port inside a `rerun+http://HOST:PORT/...` URL.
fn host_port(url: &str) -> Option<String> {
    let rest = url.split_once("://")?.1;
    let hp = rest.split('/').next()?;
    (!hp.is_empty()).then(|| hp.to_owned())
}

fn reachable(hp: &str) -> bool {
    hp.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .is_some_and(|a| TcpStream::connect_timeout(&a, Duration::from_millis(500)).is_ok())
}

/// A running live view; `finish` sends what is left and waits briefly.
pub struct Live {
    handle: JoinHandle<()>,
}

impl std::fmt::Debug for Live {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Live").finish()
    }
}

impl Live {
    /// Starts the live view, or warns and returns `None` when no viewer answers at `url`.
    pub fn start(
        url: &str,
        robot: &Robot,
        arm: usize,
        start_ns: i64,
    ) -> anyhow::Result<Option<(SyncSender<LiveSample>, Live)>> {
        let hp =
            host_port(url).ok_or_else(|| anyhow::anyhow!("--live {url}: expected rerun+http://HOST:PORT/proxy"))?;
        robot.arm(arm)?;
        if !reachable(&hp) {
            eprintln!(
                "warning: no Rerun viewer at {url} (start one with `rerun` or `rerun --serve-grpc`); recording without the live view"
            );
            return Ok(None);
        }
        let rec = match rrd::connect_live(url, robot) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("warning: live view: {e}; recording without it");
                return Ok(None);
            }
        };
        // A few seconds of samples at full rate; beyond that the view drops samples, not the recorder.
        let (tx, rx) = mpsc::sync_channel(4096);
        let robot = robot.clone();
        let url = url.to_owned();
        let handle = std::thread::Builder::new()
            .name("live-view".into())
            .spawn(move || run(rx, rec, robot, arm, start_ns, &url, &hp))?;
        Ok(Some((tx, Live { handle })))
    }

    /// Waits for the view to send what it has (the recorder has dropped its sender).
    pub fn finish(self) {
        let _ = self.handle.join();
    }
}

fn empty_data(robot: Robot, arm: usize, start_ns: i64) -> LogData {
    let mut data = LogData::empty(Path::new("live"), robot, arm, JointSource::Measured, None);
    data.start_ns = start_ns;
    data
}

fn run(
    rx: Receiver<LiveSample>,
    rec: rrd::RecordingStream,
    robot: Robot,
    arm: usize,
    start_ns: i64,
    url: &str,
    hp: &str,
) {
    // Every arm's joints in a row.
    let total: usize = robot.arms.iter().map(|a| a.joints.len()).sum();
    let mut data = empty_data(robot, arm, start_ns);
    // Where the next pass starts: joint rows, and tracked tips (see `Window`).
    let mut sent_from = (i64::MIN, i64::MIN);
    let mut statics = true;
    let mut next = Instant::now() + PERIOD;
    let mut next_probe = Instant::now() + Duration::from_secs(2);
    let label = Path::new(url);
    let push = |data: &mut LogData, s: LiveSample| match s {
        LiveSample::Joints {
            log_ns,
            stamp_ns,
            measured,
        } => {
            // Every arm's joints one after another, zeros where the board sent fewer.
            let mut all = measured;
            all.resize(total, 0.0);
            data.joint_t_ns.push(stamp_ns);
            data.joint_log_t_ns.push(log_ns);
            data.joint_q.push(&all[data.arm_columns(arm - 1)]);
            data.all_arms_q.push(&all);
        }
        LiveSample::Tip {
            log_ns,
            stamp_ns,
            reference_from_tip,
        } => {
            data.tip_t_ns.push(stamp_ns);
            data.tip_log_t_ns.push(log_ns);
            data.reference_from_tip.push(reference_from_tip);
        }
    };
    let send = |data: &LogData, sent_from: &mut (i64, i64), statics: &mut bool| {
        let Ok(analysis) = analyze(data, Align::Home) else {
            return; // Not enough yet (no overlap, or no rest to register on).
        };
        let window = Window {
            from_log_ns: sent_from.0,
            tips_from_log_ns: sent_from.1,
            statics: *statics,
            paths: false,
            // The registration may still change: sent every time.
            registration: true,
        };
        match rrd::log_replay(&rec, data, &analysis, None, &window, label) {
            Ok(()) => {
                *statics = false;
                let last = data.joint_log_t_ns.last().copied().unwrap_or(i64::MIN);
                // Only the tips this pass associated were drawn; a later tip
                // (stamped past the last joint sample) waits for the next pass.
                let last_tip = analysis
                    .association
                    .tip_index
                    .last()
                    .map_or(sent_from.1, |&i| data.tip_log_t_ns[i]);
                *sent_from = (last.saturating_add(1), last_tip.saturating_add(1));
            }
            Err(e) => eprintln!("warning: live view: {e}"),
        }
    };
    loop {
        match rx.recv_timeout(PERIOD) {
            Ok(s) => push(&mut data, s),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                send(&data, &mut sent_from, &mut statics);
                let _ = rec.flush_with_timeout(Duration::from_secs(3));
                return;
            }
        }
        let now = Instant::now();
        if now >= next_probe {
            next_probe = now + Duration::from_secs(2);
            if !reachable(hp) {
                eprintln!("warning: the Rerun viewer at {url} went away; live view stopped, recording goes on");
                rec.disconnect();
                // Keep draining so the recorder's try_send never fills a dead channel for long.
                while rx.recv().is_ok() {}
                return;
            }
        }
        if now >= next {
            next = now + PERIOD;
            send(&data, &mut sent_from, &mut statics);
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn urls_give_host_and_port() {
        assert_eq!(super::host_port(super::DEFAULT_URL).as_deref(), Some("127.0.0.1:9876"));
        assert_eq!(super::host_port("nonsense"), None);
    }
}
