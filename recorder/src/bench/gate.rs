//! The limits gate: every command a source wishes passes here before it
//! becomes a setpoint. A joint that does not exist, or a value outside the
//! robot file's limits (or not finite), is refused, never sent, and logged on
//! `/cannula/events`.

use cannula_schema::event_kind;

use crate::RecordError;
use crate::output::Out;
use crate::twin::JointCodec;

/// Refused commands shown on stderr; more are only logged and counted.
const SHOWN: usize = 5;

/// The joints a bench may command and their limits, with what was last sent.
pub(super) struct Gate {
    /// `arm{j}/{joint}` of every motor, in robot order.
    pub names: Vec<String>,
    /// Each joint's (min, max), SI.
    limits: Vec<(f64, f64)>,
    /// What each joint was last commanded (SI).
    pub commanded: Vec<f64>,
    /// The setpoint counts last sent for each motor.
    pub setpoints: Vec<i64>,
    pub refused: u64,
    shown: usize,
}

impl Gate {
    pub fn new(names: Vec<String>, limits: Vec<(f64, f64)>) -> Gate {
        let n = names.len();
        Gate {
            names,
            limits,
            commanded: vec![0.0; n],
            setpoints: vec![0; n],
            refused: 0,
            shown: 0,
        }
    }

    /// Logs a command refused before it reached the gate (bad JSON, say).
    pub fn refuse(&mut self, out: &mut Out<'_>, now_ns: i64, why: &str) -> Result<(), RecordError> {
        out.event(now_ns, "commands", event_kind::REFUSED_COMMAND, why)?;
        self.refused += 1;
        Ok(())
    }

    /// Lets the wishes within the limits through to the setpoints; `first`
    /// sends every wish even when it equals what was last commanded.
    pub fn admit(
        &mut self,
        out: &mut Out<'_>,
        now_ns: i64,
        wishes: Vec<(String, f64)>,
        codec: &mut JointCodec,
        first: bool,
    ) -> Result<(), RecordError> {
        for (name, q) in wishes {
            let Some(i) = self.names.iter().position(|n| *n == name) else {
                self.refuse(out, now_ns, &format!("no joint `{name}`"))?;
                continue;
            };
            let (lo, hi) = self.limits[i];
            if !(q.is_finite() && q >= lo - 1e-12 && q <= hi + 1e-12) {
                let text = format!("{name} = {q} outside [{lo}, {hi}] (SI); not sent");
                if self.shown < SHOWN {
                    eprintln!("warning: refused command: {text}");
                    self.shown += 1;
                }
                self.refuse(out, now_ns, &text)?;
                continue;
            }
            if q != self.commanded[i] || first {
                self.setpoints[i] = codec.counts_from_joint(i, q)?;
                self.commanded[i] = q;
            }
        }
        Ok(())
    }
}
