//! The limits gate: every command a source wishes passes here before it
//! becomes a setpoint. A joint that does not exist, or a value outside the
//! robot file's limits (or not finite), is refused, never sent, and logged on
//! `/cannula/events`. What passes becomes the joint's target, which the speed
//! limiter ([`crate::limit::Limiter`]) moves the setpoint toward, each tick,
//! no faster than the joint may move and never outside its limits.

use cannula_schema::event_kind;

use crate::RecordError;
use crate::limit::Limiter;
use crate::output::Out;
use crate::twin::JointCodec;

/// Refused commands shown on stderr; more are only logged and counted.
const SHOWN: usize = 5;

/// The joints a bench may command (their limits are the limiter's), with
/// what was last sent.
pub(super) struct Gate {
    /// `arm{j}/{joint}` of every motor, in robot order.
    pub names: Vec<String>,
    /// What each joint was last wished to go to (SI), within its limits.
    targets: Vec<f64>,
    /// The setpoints: what each joint was last commanded ([`Gate::commanded`]).
    limiter: Limiter,
    /// The setpoint counts last sent for each motor.
    pub setpoints: Vec<i64>,
    pub refused: u64,
    /// Slews noted on `/cannula/events`.
    pub slewed: u64,
    shown: usize,
    /// Host time of the last tick, ns.
    last_ns: Option<i64>,
}

impl Gate {
    pub fn new(robot: &cannula_model::Robot, names: Vec<String>) -> Gate {
        let n = names.len();
        let limiter = Limiter::new(robot);
        Gate {
            names,
            targets: limiter.setpoints().to_vec(),
            limiter,
            setpoints: vec![0; n],
            refused: 0,
            slewed: 0,
            shown: 0,
            last_ns: None,
        }
    }

    /// What each joint was last commanded (SI, robot order): the speed
    /// limiter's setpoints as of the last [`Gate::send`].
    pub fn commanded(&self) -> &[f64] {
        self.limiter.setpoints()
    }

    /// Logs a command refused before it reached the gate (bad JSON, say).
    pub fn refuse(&mut self, out: &mut Out<'_>, now_ns: i64, why: &str) -> Result<(), RecordError> {
        out.event(now_ns, "commands", event_kind::REFUSED_COMMAND, why)?;
        self.refused += 1;
        Ok(())
    }

    /// Lets the wishes within the limits through to the targets.
    pub fn admit(&mut self, out: &mut Out<'_>, now_ns: i64, wishes: Vec<(String, f64)>) -> Result<(), RecordError> {
        for (name, q) in wishes {
            let Some(i) = self.names.iter().position(|n| *n == name) else {
                self.refuse(out, now_ns, &format!("no joint `{name}`"))?;
                continue;
            };
            let (lo, hi) = self.limiter.limits(i);
            if !(q.is_finite() && q >= lo - 1e-12 && q <= hi + 1e-12) {
                let text = format!("{name} = {q} outside [{lo}, {hi}] (SI); not sent");
                if self.shown < SHOWN {
                    eprintln!("warning: refused command: {text}");
                    self.shown += 1;
                }
                self.refuse(out, now_ns, &text)?;
                continue;
            }
            self.targets[i] = q;
        }
        Ok(())
    }

    /// One tick at host time `now_ns` (`tick_s` the nominal tick, for the
    /// first): moves the setpoints toward the targets through the speed
    /// limiter and turns the ones that moved into counts; `first` turns every
    /// joint into counts.
    pub fn send(
        &mut self,
        out: &mut Out<'_>,
        now_ns: i64,
        tick_s: f64,
        codec: &mut JointCodec,
        first: bool,
    ) -> Result<(), RecordError> {
        let dt = self.last_ns.map_or(tick_s, |t| (now_ns - t) as f64 * 1e-9);
        self.last_ns = Some(now_ns);
        let before = self.limiter.setpoints().to_vec();
        for text in self.limiter.tick(now_ns, dt, &self.targets) {
            self.slewed += 1;
            out.event(now_ns, "commands", event_kind::SLEWED, &text)?;
        }
        // Only the joints the tick moved go through the codec, which keeps
        // state (its direction of travel) between calls.
        for (i, (&q, &was)) in self.limiter.setpoints().iter().zip(&before).enumerate() {
            if q != was || first {
                self.setpoints[i] = codec.counts_from_joint(i, q)?;
            }
        }
        Ok(())
    }
}
