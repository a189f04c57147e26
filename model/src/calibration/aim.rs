//! Where a compensated command aims the arm's tip (`record --calibration`),
//! and where the analysis of a compensated run looks for it (`errors
//! --joints desired --calibration`): one definition, so that the two agree.
//!
//! The desired joints say where the *nominal* model puts the tip. Both
//! models are registered at home, as `--align home` does, so the aim is the
//! nominal tip's displacement from home added to the calibrated tip at home:
//! the nominal tip plus the calibrated tip's offset from it at home.
//!
//! It is the tip that is aimed, not the tracker's coil: a coil glued beside
//! the tube (the calibration's `sensor.offset_*_m`) turns about the tube with
//! its rotation, and aiming the coil would put the tip off by that offset.

use nalgebra::{Isometry3, Translation3, Vector3};

use super::CalibratedArm;
use crate::Arm;

/// The compensation's aim for one arm: the nominal model's tip, moved by
/// the calibrated tip's offset from it at home.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aim {
    /// Calibrated tip minus nominal tip at home, base frame, m.
    pub home_offset_m: Vector3<f64>,
}

impl Aim {
    /// The aim of `cal` for its nominal arm `nominal`. Home is every joint at
    /// zero, clamped into the calibrated arm's limits.
    pub fn new(nominal: &Arm, cal: &CalibratedArm) -> Aim {
        let home = cal.home();
        let tip = |arm: &Arm| arm.kinematics().tip_pose(&home).translation.vector;
        Aim {
            home_offset_m: tip(&cal.arm) - tip(nominal),
        }
    }

    /// Where the calibrated tip is aimed for the nominal tip position
    /// `nominal_tip_m` (base frame, m).
    pub fn tip_m(&self, nominal_tip_m: &Vector3<f64>) -> Vector3<f64> {
        nominal_tip_m + self.home_offset_m
    }

    /// The nominal tip frame `nominal` moved to the aim (its rotation kept).
    pub fn pose(&self, nominal: &Isometry3<f64>) -> Isometry3<f64> {
        Translation3::from(self.home_offset_m) * nominal
    }
}

#[cfg(test)]
mod tests {
    use super::super::{HysteresisModel, parameters};
    use super::*;
    use crate::Robot;

    /// At home the aim is the calibrated tip itself; elsewhere it is the
    /// nominal tip's displacement from home added to it (a closed form: two
    /// straight arms whose tips differ by 2 mm in length differ by 2 mm
    /// along their axis).
    #[test]
    fn the_aim_is_the_nominal_displacement_from_the_calibrated_home() {
        let robot = Robot::three_arm_tool();
        let nominal = robot.arm(1).unwrap();
        let specs = parameters(&robot, nominal, HysteresisModel::None);
        let values: Vec<f64> = specs
            .iter()
            .map(|s| {
                if s.name == "tip.length_m" {
                    s.nominal + 0.002
                } else {
                    s.nominal
                }
            })
            .collect();
        let cal = CalibratedArm::new(&robot, 1, HysteresisModel::None, &specs, &values);
        let aim = Aim::new(nominal, &cal);
        let home = cal.home();
        let cal_home = cal.arm.kinematics().tip_pose(&home).translation.vector;
        let nom_home = nominal.kinematics().tip_pose(&home).translation.vector;
        assert!((aim.tip_m(&nom_home) - cal_home).norm() < 1e-12);
        let off = aim.home_offset_m;
        assert!((off.z - 0.002).abs() < 1e-12 && off.xy().norm() < 1e-12, "{off}");
        let q = [0.01, 0.3, 0.4, 0.5];
        let nom_q = nominal.kinematics().tip_pose(&q).translation.vector;
        assert!((aim.tip_m(&nom_q) - nom_q - (cal_home - nom_home)).norm() < 1e-15);
        let pose = aim.pose(&nominal.kinematics().tip_pose(&q));
        assert!((pose.translation.vector - aim.tip_m(&nom_q)).norm() < 1e-15);
    }
}
