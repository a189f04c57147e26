//! The speed limiter: the one place every command passes on its way to the
//! board or the twin, whatever its source (protocol, tip protocol, CSV, UDP,
//! pre-compensated). Each tick, every joint's setpoint moves toward its target
//! by at most the joint's maximum speed (robot file, `max_speed_*`) times the
//! time since the last tick, and never leaves the joint's limits. A target it
//! must slew toward is noted once, on the first tick of the slew (at most once
//! a second per joint; the rest are counted in the next note).

use cannula_model::Robot;
use cannula_schema::joint_name;

/// A tick longer than this (a stalled host) moves no further than this long a
/// tick would: after a stall the setpoints catch up at the maximum speed, not
/// in one step.
pub const MAX_TICK_S: f64 = 0.05;

/// Every motor's setpoint, in robot order, moved toward its target within
/// the speed and position limits.
#[derive(Debug, Clone)]
pub struct Limiter {
    names: Vec<String>,
    limits: Vec<(f64, f64)>,
    /// SI per second; `None`: the robot file gives none (no slewing).
    max_speed: Vec<Option<f64>>,
    setpoints: Vec<f64>,
    slewing: Vec<bool>,
    last_note_ns: Vec<Option<i64>>,
    unnoted: Vec<u64>,
    /// Slews begun (noted or not).
    pub slews: u64,
    /// Targets outside a joint's limits, clamped to them.
    pub clamped: u64,
}

impl Limiter {
    /// Every motor of `robot` at rest at home (zero, within its limits).
    pub fn new(robot: &Robot) -> Limiter {
        let joints: Vec<_> = robot
            .arms
            .iter()
            .flat_map(|a| a.joints.iter().map(move |j| (a.index, j)))
            .collect();
        let n = joints.len();
        Limiter {
            names: joints.iter().map(|(a, j)| joint_name(*a, &j.name)).collect(),
            limits: joints.iter().map(|(_, j)| (j.min, j.max)).collect(),
            max_speed: joints.iter().map(|(_, j)| j.max_speed).collect(),
            setpoints: joints.iter().map(|(_, j)| 0.0_f64.clamp(j.min, j.max)).collect(),
            slewing: vec![false; n],
            last_note_ns: vec![None; n],
            unnoted: vec![0; n],
            slews: 0,
            clamped: 0,
        }
    }

    /// Motor `i`'s (min, max), SI, robot order.
    pub fn limits(&self, i: usize) -> (f64, f64) {
        self.limits[i]
    }

    /// The setpoints after the last tick, SI, robot order.
    pub fn setpoints(&self) -> &[f64] {
        &self.setpoints
    }

    /// Moves every setpoint toward `targets` (SI, robot order; a target that
    /// is not finite holds the joint) for a tick of `dt_s` ending at
    /// `now_ns`. Returns the notes of the slews that begin now.
    pub fn tick(&mut self, now_ns: i64, dt_s: f64, targets: &[f64]) -> Vec<String> {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, MAX_TICK_S)
        } else {
            0.0
        };
        let mut notes = Vec::new();
        for (i, &target) in targets.iter().enumerate().take(self.setpoints.len()) {
            if !target.is_finite() {
                continue;
            }
            let (lo, hi) = self.limits[i];
            let wanted = target.clamp(lo, hi);
            if wanted != target {
                self.clamped += 1;
            }
            let from = self.setpoints[i];
            let step = wanted - from;
            let next = match self.max_speed[i] {
                Some(v) if step.abs() > v * dt * (1.0 + 1e-9) + 1e-15 => {
                    if !self.slewing[i] {
                        self.slews += 1;
                        self.note(i, now_ns, step, dt, v, &mut notes);
                    }
                    self.slewing[i] = true;
                    from + (v * dt).copysign(step)
                }
                _ => {
                    self.slewing[i] = false;
                    wanted
                }
            };
            self.setpoints[i] = next;
        }
        notes
    }

    fn note(&mut self, i: usize, now_ns: i64, step: f64, dt: f64, v: f64, notes: &mut Vec<String>) {
        if self.last_note_ns[i].is_some_and(|t| now_ns - t < 1_000_000_000) {
            self.unnoted[i] += 1;
            return;
        }
        let asked = if dt > 0.0 { step.abs() / dt } else { f64::INFINITY };
        let more = match std::mem::take(&mut self.unnoted[i]) {
            0 => String::new(),
            n => format!(" ({n} more slews of it in the second before)"),
        };
        notes.push(format!(
            "{}: a step of {:.6} (SI) asks for {asked:.4}/s, above its maximum speed {v:.4}/s; slewed{more}",
            self.names[i], step
        ));
        self.last_note_ns[i] = Some(now_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> Robot {
        Robot::three_arm_tool()
    }

    #[test]
    fn a_step_is_slewed_at_the_maximum_speed_and_noted_once() {
        let robot = robot();
        let distal = robot.arms[0].joints.iter().position(|j| j.name == "distal").unwrap();
        let v = robot.arms[0].joints[distal].max_speed.unwrap();
        assert!((v - 90f64.to_radians()).abs() < 1e-12);
        let mut l = Limiter::new(&robot);
        let mut targets = vec![0.0; l.setpoints().len()];
        targets[distal] = 1.0;
        let dt = 0.01;
        let mut notes = 0;
        let mut t = 0.0;
        // Independent: a ramp at v from 0 reaches 1 rad at 1/v seconds.
        while l.setpoints()[distal] < 1.0 {
            let before = l.setpoints()[distal];
            notes += l.tick((t * 1e9) as i64, dt, &targets).len();
            let moved = l.setpoints()[distal] - before;
            assert!(moved <= v * dt * (1.0 + 1e-9), "{moved} in {dt} s");
            t += dt;
            assert!(t < 2.0);
        }
        assert!((t - (1.0 / v / dt).ceil() * dt).abs() < 1e-9, "reached at {t} s");
        assert_eq!(notes, 1, "one note for one slew");
        assert_eq!(l.slews, 1);
    }

    #[test]
    fn targets_outside_the_limits_are_clamped_and_slow_ones_pass_as_they_are() {
        let robot = robot();
        let mut l = Limiter::new(&robot);
        let n = l.setpoints().len();
        // Insertion of arm 1 within speed: 1 mm in 0.5 s (its max is 4 mm/s).
        let mut targets = vec![0.0; n];
        targets[0] = 0.001;
        for k in 0..50 {
            assert!(l.tick(k * 10_000_000, 0.01, &targets).is_empty() || k == 0);
        }
        assert!((l.setpoints()[0] - 0.001).abs() < 1e-15);
        targets[0] = -0.5;
        for k in 0..50 {
            l.tick(k * 10_000_000, 0.01, &targets);
        }
        assert_eq!(l.setpoints()[0], 0.0, "clamped to the insertion's lower limit");
        assert!(l.clamped > 0);
        // Not finite: held.
        targets[0] = f64::NAN;
        l.tick(0, 0.01, &targets);
        assert_eq!(l.setpoints()[0], 0.0);
    }

    #[test]
    fn a_stalled_host_does_not_turn_into_a_step() {
        let robot = robot();
        let mut l = Limiter::new(&robot);
        let mut targets = vec![0.0; l.setpoints().len()];
        targets[1] = 3.0; // arm 1 rotation, max 240°/s
        l.tick(0, 2.0, &targets);
        let v = 240f64.to_radians();
        assert!((l.setpoints()[1] - v * MAX_TICK_S).abs() < 1e-12);
    }
}
