//! The actuation chain of each joint, both ways:
//! encoder counts ↔ motor output angle ↔ tendon stroke or screw travel ↔ joint value.
//!
//! - counts → motor output angle: `θ_m = 2π·counts / (counts_per_rev · gear)`.
//! - lead screw (insertion): `θ_m = π·x / p`, so `x = p·θ_m / π`.
//! - notch joint (Swaney/York): stroke `s = r_spool·θ_m`, bend `θ = s / (r_i + ȳ)`,
//!   with `ȳ` the neutral-axis offset of the notched cross-section.
//! - sleeve (rotation): `θ_r = s_eff / r_sleeve`, where `s_eff` follows `s`
//!   through a play (backlash) band of width `δ`.

use std::f64::consts::PI;

/// Geometry of a notched tube section (asymmetric notches, one side cut).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NotchGeometry {
    /// Tube outer radius r_o, m.
    pub outer_radius_m: f64,
    /// Tube inner radius r_i, m.
    pub inner_radius_m: f64,
    /// Depth of cut g from the outer surface, m.
    pub depth_of_cut_m: f64,
    /// Number of notches.
    pub count: u32,
    /// Notch height h (the gap that closes when bending), m.
    pub height_m: f64,
}

impl NotchGeometry {
    /// r_i, m.
    pub fn inner_radius_m(&self) -> f64 {
        self.inner_radius_m
    }

    /// Bend at which every notch is closed: `θ_max = n·h / (r_o + ȳ)`, rad.
    pub fn hard_stop_rad(&self) -> f64 {
        f64::from(self.count) * self.height_m / (self.outer_radius_m + neutral_axis_offset_m(self))
    }
}

/// Neutral-axis offset ȳ of the notched cross-section from the tube axis, m.
///
/// The remaining cross-section is the outer circular segment minus the inner one
/// that the cut leaves (York et al., Swaney et al.):
/// `d = g − r_o`, `φ_x = 2·acos(d/r_x)`,
/// `ȳ_x = 4·r_x·sin³(φ_x/2) / (3(φ_x − sin φ_x))`, `A_x = r_x²(φ_x − sin φ_x)/2`,
/// `ȳ = (ȳ_o A_o − ȳ_i A_i) / (A_o − A_i)`.
pub fn neutral_axis_offset_m(n: &NotchGeometry) -> f64 {
    let d = n.depth_of_cut_m - n.outer_radius_m;
    let segment = |r: f64| {
        let phi = 2.0 * (d / r).clamp(-1.0, 1.0).acos();
        let area = r * r * (phi - phi.sin()) / 2.0;
        let centroid = 4.0 * r * (phi / 2.0).sin().powi(3) / (3.0 * (phi - phi.sin()));
        (centroid, area)
    };
    let (y_o, a_o) = segment(n.outer_radius_m);
    let (y_i, a_i) = segment(n.inner_radius_m);
    (y_o * a_o - y_i * a_i) / (a_o - a_i)
}

/// How motor output angle becomes the joint's drive (travel or tendon stroke)
/// and the drive becomes the joint value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transmission {
    /// Lead screw: `x = p·θ_m / π` (the paper's Eq. for a dual-start screw of pitch p).
    LeadScrew { pitch_m: f64 },
    /// Tendon on a spool pulling a notched section: `θ = r_spool·θ_m / lever`,
    /// `lever = r_i + ȳ`.
    TendonNotch { spool_radius_m: f64, lever_m: f64 },
    /// Tendon on a spool turning a grooved sleeve: `θ_r = s_eff / r_sleeve`.
    TendonSleeve { spool_radius_m: f64, sleeve_radius_m: f64 },
}

/// Errors of the actuation chain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ActuationError {
    #[error("joint value {value} is not finite")]
    NotFinite { value: f64 },
    #[error("joint value {value} needs more encoder counts than fit in 64 bits")]
    CountOverflow { value: f64 },
}

/// A play (backlash) operator of width `width_m` on the drive: the output
/// stays in `[input − width, input]` and only moves when pushed by an edge.
/// `y_k = min(s_k, max(s_k − δ, y_{k−1}))`.
///
/// **Initial state.** [`Play::new`] starts at rest at zero with the output
/// equal to the input, at the top of its band: the slack is taken up as after
/// a last move in the negative direction (toward home from above). A first
/// positive move then waits the whole width δ (0.9 mm of the rotation's
/// tendon), a first negative move none. The nominal model's compensation
/// (commands add δ when the joint moves up, [`Play::input_for`]) is exact
/// for a plant in that state; a real tool's state after homing is not known,
/// so the twin's plant starts centred (`cannula_recorder::twin`,
/// docs/twin.md) and the first move of either sign is then off by δ/2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Play {
    /// δ, m.
    pub width_m: f64,
    /// The last input s, m.
    pub input_m: f64,
    /// The last output y, m.
    pub output_m: f64,
}

impl Play {
    /// A play of width δ at rest at zero.
    pub fn new(width_m: f64) -> Play {
        Play {
            width_m,
            input_m: 0.0,
            output_m: 0.0,
        }
    }

    /// Moves the input to `input_m` and returns the output.
    pub fn update(&mut self, input_m: f64) -> f64 {
        self.input_m = input_m;
        self.output_m = input_m.min((input_m - self.width_m).max(self.output_m));
        self.output_m
    }

    /// The input that brings the output to `output_m`, given the direction of
    /// travel from the current output (does not change the state).
    pub fn input_for(&self, output_m: f64) -> f64 {
        if output_m > self.output_m {
            output_m + self.width_m
        } else if output_m < self.output_m {
            output_m
        } else {
            self.input_m
        }
    }
}

/// Encoder counts ↔ joint value for one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuationChain {
    /// Gearbox ratio (motor turns per output turn).
    pub gear_ratio: f64,
    /// Encoder counts per motor revolution (12 for Pololu HPCB magnetic encoders).
    pub counts_per_motor_rev: f64,
    pub transmission: Transmission,
    /// Width of the play between drive and joint, m of drive (0 for none).
    pub backlash_m: f64,
}

impl ActuationChain {
    /// Motor output angle for `counts`, rad.
    pub fn motor_angle_from_counts(&self, counts: i64) -> f64 {
        std::f64::consts::TAU * counts as f64 / (self.counts_per_motor_rev * self.gear_ratio)
    }

    /// Encoder counts (nearest) for a motor output angle.
    pub fn counts_from_motor_angle(&self, angle_rad: f64) -> Result<i64, ActuationError> {
        let c = (angle_rad * self.counts_per_motor_rev * self.gear_ratio / std::f64::consts::TAU).round();
        if !c.is_finite() {
            return Err(ActuationError::NotFinite { value: angle_rad });
        }
        if c.abs() >= 9.0e18 {
            return Err(ActuationError::CountOverflow { value: angle_rad });
        }
        Ok(c as i64)
    }

    /// Drive (screw travel or tendon stroke, m) for a motor output angle.
    pub fn drive_from_motor_angle(&self, angle_rad: f64) -> f64 {
        match self.transmission {
            Transmission::LeadScrew { pitch_m } => pitch_m * angle_rad / PI,
            Transmission::TendonNotch { spool_radius_m, .. } | Transmission::TendonSleeve { spool_radius_m, .. } => {
                spool_radius_m * angle_rad
            }
        }
    }

    /// Motor output angle for a drive, rad.
    pub fn motor_angle_from_drive(&self, drive_m: f64) -> f64 {
        match self.transmission {
            Transmission::LeadScrew { pitch_m } => PI * drive_m / pitch_m,
            Transmission::TendonNotch { spool_radius_m, .. } | Transmission::TendonSleeve { spool_radius_m, .. } => {
                drive_m / spool_radius_m
            }
        }
    }

    /// Joint value (m or rad) for the drive that reaches the joint (after play).
    pub fn joint_from_drive(&self, drive_m: f64) -> f64 {
        match self.transmission {
            Transmission::LeadScrew { .. } => drive_m,
            Transmission::TendonNotch { lever_m, .. } => drive_m / lever_m,
            Transmission::TendonSleeve { sleeve_radius_m, .. } => drive_m / sleeve_radius_m,
        }
    }

    /// Drive that gives a joint value (before play).
    pub fn drive_from_joint(&self, joint: f64) -> f64 {
        match self.transmission {
            Transmission::LeadScrew { .. } => joint,
            Transmission::TendonNotch { lever_m, .. } => joint * lever_m,
            Transmission::TendonSleeve { sleeve_radius_m, .. } => joint * sleeve_radius_m,
        }
    }

    /// A play state for this joint, at rest at zero.
    pub fn new_play(&self) -> Play {
        Play::new(self.backlash_m)
    }

    /// Joint value for encoder counts, moving the play state along.
    pub fn joint_from_counts(&self, counts: i64, play: &mut Play) -> f64 {
        let drive = self.drive_from_motor_angle(self.motor_angle_from_counts(counts));
        self.joint_from_drive(play.update(drive))
    }

    /// Encoder counts that bring the joint to `joint`, moving the play state
    /// along as the motor would.
    pub fn counts_from_joint(&self, joint: f64, play: &mut Play) -> Result<i64, ActuationError> {
        if !joint.is_finite() {
            return Err(ActuationError::NotFinite { value: joint });
        }
        let drive = play.input_for(self.drive_from_joint(joint));
        let counts = self.counts_from_motor_angle(self.motor_angle_from_drive(drive))?;
        play.update(self.drive_from_motor_angle(self.motor_angle_from_counts(counts)));
        Ok(counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn notch(depth_mm: f64) -> NotchGeometry {
        NotchGeometry {
            outer_radius_m: 0.965e-3,
            inner_radius_m: 0.745e-3,
            depth_of_cut_m: depth_mm * 1e-3,
            count: 8,
            height_m: 0.5e-3,
        }
    }

    /// ȳ from a numerical integration of the remaining cross-section (a grid
    /// over the annulus), independent of the closed-form segment formulas.
    fn neutral_axis_numeric(n: &NotchGeometry) -> f64 {
        let (ro, ri) = (n.outer_radius_m, n.inner_radius_m);
        // A cut of depth g from the surface at y = −r_o leaves the part of the
        // annulus with y > d, d = g − r_o (the spine).
        let d = n.depth_of_cut_m - ro;
        let steps = 2000;
        let h = 2.0 * ro / steps as f64;
        let (mut area, mut moment) = (0.0, 0.0);
        for i in 0..steps {
            let x = -ro + (i as f64 + 0.5) * h;
            for k in 0..steps {
                let y = -ro + (k as f64 + 0.5) * h;
                let r2 = x * x + y * y;
                if r2 <= ro * ro && r2 >= ri * ri && y > d {
                    area += h * h;
                    moment += y * h * h;
                }
            }
        }
        moment / area
    }

    #[test]
    fn neutral_axis_matches_numeric_integration() {
        for depth in [1.60, 1.68, 1.2] {
            let n = notch(depth);
            let closed = neutral_axis_offset_m(&n);
            let numeric = neutral_axis_numeric(&n);
            assert!((closed - numeric).abs() < 2e-6, "depth {depth}: {closed} vs {numeric}");
        }
    }

    #[test]
    fn play_has_a_dead_band_on_reversal() {
        let mut play = Play::new(0.9e-3);
        // Push forward 5 mm: output lags by δ.
        let mut y = 0.0;
        for i in 0..=50 {
            y = play.update(i as f64 * 0.1e-3);
        }
        assert!((y - 4.1e-3).abs() < 1e-12);
        // Reverse: the output stays until the input has come back δ.
        let mut moved_at = None;
        for i in 1..=30 {
            let s = 5.0e-3 - i as f64 * 0.05e-3;
            let out = play.update(s);
            if moved_at.is_none() && (out - 4.1e-3).abs() > 1e-12 {
                moved_at = Some(5.0e-3 - s);
            }
        }
        let dead = moved_at.unwrap_or(f64::NAN);
        assert!((dead - 0.9e-3).abs() <= 0.05e-3 + 1e-12, "dead band {dead}");
    }
}
