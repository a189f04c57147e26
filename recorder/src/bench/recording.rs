//! The bench recording loop: one tick per joint sample on the host's clock.
//! Each tick takes the commands (through the gate), writes what was
//! commanded, takes the encoder board's samples (or steps the twin's
//! motors), and takes the Aurora's frames (or the twin's at its rate).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use cannula_devices::aurora::FrameClock;
use cannula_devices::board::BoardClock;
use cannula_model::Robot;
use cannula_schema::joint_name;

use super::devices::{self, BoardMsg, TrackerMsg, host_ns};
use super::gate::Gate;
use super::sources::{UdpCommands, UdpMsg};
use cannula_schema::event_kind;

/// After this long without a valid datagram, a UDP stream says once that it
/// holds the last setpoints.
const UDP_HOLD_NS: i64 = 500_000_000;
use super::{BenchOptions, CommandSource, EncoderSource, TrackerSource};
use crate::RecordError;
use crate::output::{self, Out};
use crate::twin::{self, JointCodec, Plant};

/// A tracker frame to write: log time, stamp, frame number, the two sensors,
/// and the tip in the reference when both are valid.
type FrameOut = (
    i64,
    i64,
    u32,
    [cannula_schema::SensorPose; 2],
    Option<nalgebra::Isometry3<f64>>,
);

/// An encoder sample to write: log time, stamp, counts (empty: the twin's motors now).
type Sample = (i64, i64, Vec<i64>);

/// Setpoints the board refused (`NAK`): each spell of them on
/// `/cannula/events`, at most once a second with the count, never capped as
/// warnings are, so that a board that refuses again an hour later still says so.
#[derive(Debug, Default)]
struct Naks {
    pending: u64,
    last: Option<String>,
    last_event_ns: Option<i64>,
}

impl Naks {
    fn add(&mut self, out: &mut Out<'_>, now_ns: i64, text: String) -> Result<(), RecordError> {
        self.pending += 1;
        self.last = Some(text);
        self.flush(out, now_ns)
    }

    /// Writes the refusals since the last event, if a second has passed.
    fn flush(&mut self, out: &mut Out<'_>, now_ns: i64) -> Result<(), RecordError> {
        if self.pending == 0 || self.last_event_ns.is_some_and(|t| now_ns - t < 1_000_000_000) {
            return Ok(());
        }
        let text = format!(
            "the board refused {} setpoints (NAK); the last: {}",
            self.pending,
            self.last.as_deref().unwrap_or("")
        );
        out.event(now_ns, "encoders", event_kind::WARNING, &text)?;
        self.pending = 0;
        self.last_event_ns = Some(now_ns);
        Ok(())
    }
}

/// Everything the loop carries from tick to tick.
struct Bench<'o> {
    options: &'o BenchOptions,
    codec: JointCodec,
    gate: Gate,
    plant: Plant,
    tracker: Option<mpsc::Receiver<TrackerMsg>>,
    board: Option<(mpsc::Sender<Vec<i64>>, mpsc::Receiver<BoardMsg>)>,
    udp: Option<UdpCommands>,
    /// When the last valid datagram came, and whether the hold since was said.
    udp_last_ns: Option<i64>,
    udp_held: bool,
    /// Datagrams dropped.
    dropped: u64,
    /// Setpoints the board refused.
    naks: Naks,
    frame_clock: FrameClock,
    board_clock: BoardClock,
    /// When the clock started (every device had answered).
    t0: Instant,
    start: i64,
    sim_dt: f64,
    /// The nominal tick, s.
    tick_s: f64,
    sim_steps: u64,
    ticks: u64,
    tracker_every: u64,
    compensator: Option<Compensator<'o>>,
}

/// A protocol's desired joints turned into pre-compensated commands, and
/// every joint's desired value this tick, in the gate's order.
struct Compensator<'o> {
    commands: crate::compensate::Compensator<'o>,
    desired: Vec<f64>,
}

/// Records the bench into `out` until the protocol's end, the duration, or a
/// stop. The device threads end when this returns.
pub(super) fn bench_into<'o>(
    out: &mut Out<'_>,
    robot: &'o Robot,
    options: &'o BenchOptions,
    udp: Option<UdpCommands>,
    stop: &'static AtomicBool,
    progress: &mut impl FnMut(f64, Option<f64>),
) -> Result<BenchEnd, RecordError> {
    let codec = JointCodec::new(robot);
    let names: Vec<String> = codec.joints.iter().map(|(a, j)| joint_name(*a, j)).collect();
    out.set_joint_names(&names)?;
    let joint_rate = options.twin.joint_rate_hz.max(1);
    let done = std::sync::Arc::new(AtomicBool::new(false));
    let tracker = match &options.tracker {
        TrackerSource::Aurora(c) => Some(devices::spawn_tracker(c.clone(), stop, done.clone())),
        TrackerSource::Twin => None,
    };
    let board = match &options.encoders {
        EncoderSource::Board(a) => Some(devices::spawn_board(
            a.clone(),
            codec.len(),
            joint_rate,
            stop,
            done.clone(),
        )),
        EncoderSource::Twin => None,
    };
    let result = (|| {
        // The clock starts when every device has answered, so the protocol
        // does not run while the Aurora is still initializing.
        devices::wait_for_devices(tracker.as_ref(), board.as_ref(), options, stop)?;
        let mut bench = Bench {
            options,
            gate: Gate::new(robot, names),
            plant: Plant::new(robot, &options.twin, options.seed, options.arm),
            codec,
            tracker,
            board,
            udp,
            udp_last_ns: None,
            udp_held: false,
            dropped: 0,
            naks: Naks::default(),
            frame_clock: FrameClock::new(1.0 / options.twin.tracker_rate_hz.max(1) as f64),
            board_clock: BoardClock::default(),
            t0: Instant::now(),
            start: options.start_time_ns,
            sim_dt: 1.0 / options.twin.sim_rate_hz.max(1) as f64,
            tick_s: 1.0 / joint_rate as f64,
            sim_steps: 0,
            ticks: 0,
            tracker_every: (joint_rate / options.twin.tracker_rate_hz.max(1)).max(1) as u64,
            compensator: options.compensation.as_ref().map(|cal| Compensator {
                commands: crate::compensate::Compensator::new(robot, options.arm, cal),
                desired: Vec::new(),
            }),
        };
        bench.run(out, stop, progress, Duration::from_secs_f64(1.0 / joint_rate as f64))
    })();
    done.store(true, Ordering::Relaxed);
    result
}

/// How a recording that started ended.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct BenchEnd {
    pub recorded_s: f64,
    pub interrupted: bool,
    pub refused_commands: u64,
    pub slewed: u64,
    pub dropped_datagrams: u64,
    pub bad_replies: u64,
}

impl Bench<'_> {
    fn run(
        &mut self,
        out: &mut Out<'_>,
        stop: &AtomicBool,
        progress: &mut impl FnMut(f64, Option<f64>),
        tick: Duration,
    ) -> Result<BenchEnd, RecordError> {
        let duration_s = match &self.options.commands {
            CommandSource::Protocol(p) => self.options.duration_s.or(Some(p.duration_s)),
            CommandSource::Udp(_) => self.options.duration_s,
        };
        let mut end = BenchEnd::default();
        let mut last_progress = -1.0;
        loop {
            if stop.load(Ordering::Relaxed) {
                end.interrupted = true;
                break;
            }
            let due = self.t0 + tick * self.ticks as u32;
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let now_ns = host_ns(Instant::now(), self.t0, self.start);
            let t_s = (now_ns - self.start) as f64 * 1e-9;
            if duration_s.is_some_and(|d| t_s > d + 1e-9) {
                break;
            }
            end.recorded_s = t_s;
            if t_s - last_progress >= 0.1 {
                progress(t_s, duration_s);
                last_progress = t_s;
            }
            self.ticks += 1;
            self.commands(out, now_ns, t_s)?;
            out.commanded(now_ns, self.gate.commanded())?;
            if let Some(c) = &self.compensator {
                out.desired(now_ns, &c.desired)?;
            }
            let samples = self.encoder_samples(out, now_ns, &mut end)?;
            self.write_samples(out, samples)?;
            for (log_ns, stamp, frame_number, sensors, rel) in self.frames(out, now_ns, &mut end)? {
                out.tracker_frame(log_ns, stamp, frame_number, sensors, rel)?;
            }
        }
        end.refused_commands = self.gate.refused;
        end.slewed = self.gate.slewed;
        end.dropped_datagrams = self.dropped;
        Ok(end)
    }

    /// The command source's wishes for this tick, through the gate and the
    /// speed limiter.
    fn commands(&mut self, out: &mut Out<'_>, now_ns: i64, t_s: f64) -> Result<(), RecordError> {
        let mut wishes: Vec<(String, f64)> = Vec::new();
        let mut planned = None;
        match (&self.options.commands, &self.udp) {
            (CommandSource::Protocol(p), _) => {
                // Pre-compensated: the commands whose effective joints are the
                // desired ones a lag later (see twin::run_compensated).
                planned = self.compensator.as_mut().map(|c| {
                    c.desired = self.gate.commanded().to_vec();
                    c.commands.commands(p, t_s)
                });
                for (i, (arm, name)) in self.codec.joints.iter().enumerate() {
                    if *arm == p.arm && p.waypoints.contains_key(name) {
                        let wanted = p.value(name, t_s);
                        let q = match (&planned, self.compensator.as_mut()) {
                            (Some(planned), Some(c)) => {
                                c.desired[i] = wanted;
                                c.commands.index(name).map_or(wanted, |k| planned[k])
                            }
                            _ => wanted,
                        };
                        wishes.push((self.gate.names[i].clone(), q));
                    }
                }
            }
            (CommandSource::Udp(_), Some(rx)) => {
                while let Ok(msg) = rx.try_recv() {
                    match msg {
                        UdpMsg::Command(c) => {
                            self.udp_last_ns = Some(now_ns);
                            self.udp_held = false;
                            match c {
                                Ok(w) => wishes.extend(w),
                                Err(e) => self.gate.refuse(out, now_ns, &e)?,
                            }
                        }
                        UdpMsg::Dropped { count, text } => {
                            self.dropped += count;
                            out.event(now_ns, "commands", event_kind::DROPPED_DATAGRAMS, &text)?;
                        }
                        UdpMsg::Alive => {}
                    }
                }
                if let Some(last) = self.udp_last_ns
                    && !self.udp_held
                    && now_ns - last > UDP_HOLD_NS
                {
                    self.udp_held = true;
                    out.event(
                        now_ns,
                        "commands",
                        event_kind::COMMANDS_HELD,
                        &format!(
                            "no valid datagram for {} ms: the last setpoints are held",
                            UDP_HOLD_NS / 1_000_000
                        ),
                    )?;
                }
            }
            (CommandSource::Udp(_), None) => {}
        }
        self.gate.admit(out, now_ns, wishes)?;
        self.gate
            .send(out, now_ns, self.tick_s, &mut self.codec, self.ticks == 1)?;
        // The calibrated model's state follows what was sent, slewed or not.
        if let (Some(c), Some(planned), CommandSource::Protocol(p)) =
            (self.compensator.as_mut(), planned, &self.options.commands)
        {
            let sent: Vec<f64> = (0..planned.len())
                .map(|k| {
                    self.codec
                        .joints
                        .iter()
                        .position(|(a, n)| *a == p.arm && c.commands.index(n) == Some(k))
                        .map_or(planned[k], |i| self.gate.commanded()[i])
                })
                .collect();
            c.commands.sent(&sent, &planned);
        }
        Ok(())
    }

    /// The encoder board's samples since the last tick (with its gaps and
    /// warnings written), or the twin's motors now; the plant is stepped to now.
    fn encoder_samples(
        &mut self,
        out: &mut Out<'_>,
        now_ns: i64,
        end: &mut BenchEnd,
    ) -> Result<Vec<Sample>, RecordError> {
        let (t0, start) = (self.t0, self.start);
        let mut samples = Vec::new();
        match &self.board {
            Some((set_tx, rx)) => {
                let _ = set_tx.send(self.gate.setpoints.clone());
                while let Ok(m) = rx.try_recv() {
                    match m {
                        BoardMsg::Counts { at, t_us, counts } => {
                            if counts.len() == self.codec.len() {
                                let host = host_ns(at, t0, start);
                                let stamp = self.board_clock.stamp(t_us, host);
                                samples.push((host, stamp, counts));
                            } else {
                                end.bad_replies += 1;
                            }
                        }
                        BoardMsg::Lost { at, reason } => {
                            self.board_clock.reset();
                            out.gap_start(host_ns(at, t0, start), "encoders", reason)?;
                        }
                        BoardMsg::Back { at } => out.gap_end(host_ns(at, t0, start), "encoders")?,
                        BoardMsg::Bad(text) => {
                            end.bad_replies += 1;
                            out.warning(now_ns, "encoders", &text)?;
                        }
                        BoardMsg::Nak(text) => self.naks.add(out, now_ns, text)?,
                    }
                }
            }
            None => {
                for (i, &c) in self.gate.setpoints.iter().enumerate() {
                    self.plant.set_target_counts(i, c);
                }
                samples.push((now_ns, now_ns, Vec::new()));
            }
        }
        self.naks.flush(out, now_ns)?;
        // The twin's plant runs on the host clock: to now.
        let due_steps = ((now_ns - start) as f64 / 1e9 / self.sim_dt) as u64;
        while self.sim_steps < due_steps {
            self.plant.step(self.sim_dt);
            self.sim_steps += 1;
        }
        Ok(samples)
    }

    /// Writes encoder samples with the joints measured from them.
    fn write_samples(&mut self, out: &mut Out<'_>, samples: Vec<Sample>) -> Result<(), RecordError> {
        for (log_ns, stamp, counts) in samples {
            let counts = if counts.is_empty() { self.plant.counts() } else { counts };
            if self.board.is_some() {
                self.plant.follow_counts(&counts);
            }
            let measured: Vec<f64> = counts
                .iter()
                .enumerate()
                .map(|(i, &c)| self.codec.joint_from_counts(i, c))
                .collect();
            out.measured(log_ns, stamp, counts, measured)?;
        }
        Ok(())
    }

    /// The Aurora's frames since the last tick (with its gaps written), or
    /// the twin's frame when one is due.
    fn frames(&mut self, out: &mut Out<'_>, now_ns: i64, end: &mut BenchEnd) -> Result<Vec<FrameOut>, RecordError> {
        let (t0, start) = (self.t0, self.start);
        let mut frames = Vec::new();
        match &self.tracker {
            Some(rx) => {
                while let Ok(m) = rx.try_recv() {
                    match m {
                        TrackerMsg::Frame { at, frame } => {
                            let host = host_ns(at, t0, start);
                            let stamp = self.frame_clock.stamp(frame.frame_number, host);
                            frames.push((
                                host,
                                stamp,
                                frame.frame_number,
                                [
                                    output::from_device("reference", &frame.reference),
                                    output::from_device("tip", &frame.tip),
                                ],
                                frame.reference_from_tip(),
                            ));
                        }
                        TrackerMsg::Lost { at, reason } => {
                            self.frame_clock.reset();
                            out.gap_start(host_ns(at, t0, start), "tracker", reason)?;
                        }
                        TrackerMsg::Back { at } => out.gap_end(host_ns(at, t0, start), "tracker")?,
                        TrackerMsg::Bad => end.bad_replies += 1,
                    }
                }
            }
            None => {
                if (self.ticks - 1).is_multiple_of(self.tracker_every) {
                    let f = self.plant.tracker_frame();
                    let lat = self.plant.latency_ns();
                    frames.push((
                        now_ns + lat,
                        now_ns,
                        f.frame_number,
                        [
                            output::from_twin("reference", 0x0A, &f.reference),
                            output::from_twin("tip", 0x0B, &f.tip),
                        ],
                        twin::reference_from_tip(&f.reference, &f.tip),
                    ));
                }
            }
        }
        Ok(frames)
    }
}
