//! The twin's parameters: what the nominal model does not know, and the
//! tracker's placement and noise, with their defaults and a TOML file of
//! overrides.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Parameters of the twin. The defaults reproduce the paper's Table I within 25 %
/// (docs/twin.md gives each one's cause, evidence and the rows it moves).
///
/// A TOML file of overrides (`record --twin-config`, `demo --twin-config`)
/// names fields as here, in SI units; fields it leaves out keep their defaults.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinConfig {
    /// Simulation step rate, Hz.
    pub sim_rate_hz: u32,
    /// Commanded, measured and encoder topics' rate, Hz (divides `sim_rate_hz`).
    pub joint_rate_hz: u32,
    /// Tracker frame rate, Hz (divides `sim_rate_hz`).
    pub tracker_rate_hz: u32,
    /// Gearmotor free-running speed at the motor shaft, rev/min (Pololu HPCB 6 V ≈ 31 000).
    pub motor_free_speed_rpm: f64,
    /// Proportional gain of the motor position controllers, 1/s.
    pub controller_gain_per_s: f64,
    /// Relative error of the lead screw travel.
    pub insertion_gain_error: f64,
    /// Backlash of the insertion drive, m.
    pub insertion_backlash_m: f64,
    /// Tendon load pulls the tube back through the insertion drive's
    /// compliance: m of insertion lost per rad of bend in the arm.
    pub axial_pullback_m_per_rad: f64,
    /// Tendon backlash of the proximal bends (every bend but the last), m of stroke.
    pub proximal_backlash_m: f64,
    /// Relative error of the proximal notch lever arm r_i + ȳ.
    pub proximal_lever_error: f64,
    /// Fraction of proximal bend lost to compliance under load.
    pub proximal_compliance: f64,
    /// Tendon backlash of the distal bend (the arm's last), m of stroke.
    pub distal_backlash_m: f64,
    /// Relative error of the distal notch lever arm r_i + ȳ.
    pub distal_lever_error: f64,
    /// Fraction of distal bend lost to compliance under load.
    pub distal_compliance: f64,
    /// Tendon coupling: the tendons of the bends beyond a bend run through it,
    /// and their tension straightens it by this many rad per rad of those bends.
    pub coupling_rad_per_rad: f64,
    /// Friction of that coupling, rad of the coupled loss: the straightening
    /// follows the tension up at once but lags it down by this much, so a
    /// bend springs back only partly when the tendons beyond it are released
    /// (it depends on direction: a play operator on the loss).
    pub coupling_friction_rad: f64,
    /// The distal tendon runs off the tube's axis: its tension twists the tube
    /// about its axis, rad of twist per rad of distal bend, but only as far as
    /// the rotation's slack lets it (the tendons take up the rest).
    pub distal_twist_rad_per_rad: f64,
    /// True rotation tendon slack, m (the nominal model says 0.9 mm).
    pub rotation_slack_m: f64,
    /// The plant's plays start in the middle of their band (the slack taken
    /// up in neither direction, as after a homing nobody knows the last
    /// direction of); `false` starts them as the nominal model's do, at the
    /// top of the band.
    pub plays_start_centred: bool,
    /// Extra rotation dead band per radian of bend in the arm, m of stroke: the
    /// bent tube's friction winds the rotation tendon up before the tip turns.
    pub rotation_windup_m_per_rad: f64,
    /// Relative error of the rotation sleeve radius.
    pub sleeve_radius_error: f64,
    /// Offset of l_s, m.
    pub l_s_offset_m: f64,
    /// Offset of w0, m.
    pub w0_offset_m: f64,
    /// Offset of φ0, rad.
    pub phi0_offset_rad: f64,
    /// Scale of the bending sections' lengths.
    pub bend_length_scale: f64,
    /// Offset of the tip length, m.
    pub tip_length_offset_m: f64,
    /// Where the tip sensor's coil sits in the tip frame, m: glued beside the
    /// tube, its centre a little distal of the model's tip frame (the tip
    /// segment with the coil's cap is longer than drawn). The nominal model
    /// does not know it.
    #[serde(deserialize_with = "vector3", serialize_with = "vector3_out")]
    pub tip_sensor_offset_m: Vector3<f64>,
    /// How the tip sensor's frame is turned in the tip frame (a rotation
    /// vector, rad): a coil glued by hand is rolled and tilted a little.
    #[serde(deserialize_with = "vector3", serialize_with = "vector3_out")]
    pub tip_sensor_rotation_rad: Vector3<f64>,
    /// Tracker white jitter per axis (1σ), m.
    pub jitter_m: f64,
    /// Tracker orientation jitter per axis (1σ), rad.
    pub orientation_jitter_rad: f64,
    /// Amplitude of the smooth field distortion per axis, m.
    pub distortion_m: f64,
    /// Amplitude of the orientation distortion per axis, rad.
    pub orientation_distortion_rad: f64,
    /// Fraction of frames missing in mid-volume (more near the edge).
    pub missing_fraction: f64,
    /// Transport latency from device to recorder, s.
    pub latency_s: f64,
    /// Tracker (field generator) frame ← robot base frame (not in config files).
    #[serde(skip)]
    pub tracker_from_base: Isometry3<f64>,
    /// Robot base frame ← reference sensor (not in config files).
    #[serde(skip)]
    pub base_from_reference: Isometry3<f64>,
}

fn vector3_out<S: serde::Serializer>(v: &Vector3<f64>, s: S) -> Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&[v.x, v.y, v.z], s)
}

fn vector3<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vector3<f64>, D::Error> {
    let [x, y, z] = <[f64; 3] as serde::Deserialize>::deserialize(d)?;
    Ok(Vector3::new(x, y, z))
}

/// A twin configuration file that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}{at}: {message}")]
pub struct TwinConfigError {
    pub source_name: String,
    /// `:line:column`, when the problem has a place.
    pub at: String,
    pub message: String,
}

impl TwinConfig {
    /// This twin's mechanics with an ideal tracker: the coil at the tip
    /// frame, untilted, read without noise, distortion or missing frames, so
    /// its tracked pose is the true tip (`fixtures/twin/ideal-tracker.toml`).
    /// The mechanics draw nothing from the tracker's noise: the same seed and
    /// commands move it as they move `self`.
    pub fn with_ideal_tracker(&self) -> TwinConfig {
        TwinConfig {
            tip_sensor_offset_m: Vector3::zeros(),
            tip_sensor_rotation_rad: Vector3::zeros(),
            jitter_m: 0.0,
            orientation_jitter_rad: 0.0,
            distortion_m: 0.0,
            orientation_distortion_rad: 0.0,
            missing_fraction: 0.0,
            ..self.clone()
        }
    }

    /// The twin with nothing to hide: every plant deviation and all tracker
    /// noise off, the rotation slack as the nominal model says (0.9 mm). Its
    /// tracked tip is the model's up to controller lag and encoder quantization.
    pub fn ideal() -> TwinConfig {
        TwinConfig {
            insertion_gain_error: 0.0,
            insertion_backlash_m: 0.0,
            axial_pullback_m_per_rad: 0.0,
            proximal_backlash_m: 0.0,
            proximal_lever_error: 0.0,
            proximal_compliance: 0.0,
            distal_backlash_m: 0.0,
            distal_lever_error: 0.0,
            distal_compliance: 0.0,
            coupling_rad_per_rad: 0.0,
            coupling_friction_rad: 0.0,
            distal_twist_rad_per_rad: 0.0,
            rotation_slack_m: 0.9e-3,
            plays_start_centred: false,
            rotation_windup_m_per_rad: 0.0,
            sleeve_radius_error: 0.0,
            l_s_offset_m: 0.0,
            w0_offset_m: 0.0,
            phi0_offset_rad: 0.0,
            bend_length_scale: 1.0,
            tip_length_offset_m: 0.0,
            tip_sensor_offset_m: Vector3::zeros(),
            tip_sensor_rotation_rad: Vector3::zeros(),
            jitter_m: 0.0,
            orientation_jitter_rad: 0.0,
            distortion_m: 0.0,
            orientation_distortion_rad: 0.0,
            ..TwinConfig::default()
        }
    }

    /// The defaults overridden by a TOML text (fields in SI, as in this struct).
    /// Refuses unknown keys, values that are not finite, and values out of
    /// their physical range, naming the key and its line.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<TwinConfig, TwinConfigError> {
        let err = |at: String, message: String| TwinConfigError {
            source_name: source_name.to_owned(),
            at,
            message,
        };
        let config: TwinConfig = toml::from_str(text).map_err(|e| {
            let at = e.span().map_or(String::new(), |sp| {
                let before = &text[..sp.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = sp.start - before.rfind('\n').map_or(0, |p| p + 1) + 1;
                format!(":{line}:{column}")
            });
            err(at, e.message().to_owned())
        })?;
        let line_of = |key: &str| {
            text.lines()
                .position(|l| l.trim_start().starts_with(key))
                .map_or(String::new(), |i| format!(":{}:1", i + 1))
        };
        config
            .check()
            .map_err(|(key, why)| err(line_of(&key), format!("{key}: {why}")))?;
        Ok(config)
    }

    /// Reads [`TwinConfig::from_toml_str`] from a file.
    pub fn from_file(path: &std::path::Path) -> Result<TwinConfig, TwinConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| TwinConfigError {
            source_name: path.display().to_string(),
            at: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        TwinConfig::from_toml_str(&text, &path.display().to_string())
    }

    /// The configuration as a TOML text that [`TwinConfig::from_toml_str`] reads back.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Every real-valued field by name (a vector field once per component).
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let Ok(toml::Value::Table(t)) = toml::Value::try_from(self) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for (k, v) in t {
            match v {
                toml::Value::Float(x) => out.push((k, x)),
                toml::Value::Array(a) => out.extend(a.iter().filter_map(|x| x.as_float()).map(|x| (k.clone(), x))),
                _ => {}
            }
        }
        out
    }

    /// The first field out of its range, with why.
    fn check(&self) -> Result<(), (String, String)> {
        let scalars = self.scalars();
        for (key, v) in &scalars {
            if !v.is_finite() {
                return Err((key.clone(), format!("must be finite, got {v}")));
            }
        }
        for (key, v) in [
            ("sim_rate_hz", self.sim_rate_hz),
            ("joint_rate_hz", self.joint_rate_hz),
            ("tracker_rate_hz", self.tracker_rate_hz),
        ] {
            if v == 0 || v > self.sim_rate_hz {
                return Err((
                    key.into(),
                    format!("must be in 1..=sim_rate_hz ({}), got {v}", self.sim_rate_hz),
                ));
            }
        }
        if self.missing_fraction < 0.0 || self.missing_fraction > 1.0 {
            return Err((
                "missing_fraction".into(),
                format!("must be in [0, 1], got {}", self.missing_fraction),
            ));
        }
        for (key, &v) in scalars.iter().map(|(k, v)| (k.as_str(), v)) {
            let nonnegative = key.ends_with("backlash_m")
                || key.ends_with("slack_m")
                || key.contains("jitter")
                || key.contains("distortion")
                || key.starts_with("latency")
                || key.contains("speed")
                || key.contains("gain_per_s")
                || key.contains("hysteresis")
                || key.contains("windup");
            if nonnegative && v < 0.0 {
                return Err((key.into(), format!("must be ≥ 0, got {v}")));
            }
        }
        if self.motor_free_speed_rpm <= 0.0 || self.controller_gain_per_s <= 0.0 {
            return Err((
                "motor_free_speed_rpm".into(),
                "and controller_gain_per_s must be > 0".to_owned(),
            ));
        }
        if self.bend_length_scale <= 0.0 {
            return Err((
                "bend_length_scale".into(),
                format!("must be > 0, got {}", self.bend_length_scale),
            ));
        }
        Ok(())
    }
}

impl Default for TwinConfig {
    fn default() -> Self {
        TwinConfig {
            sim_rate_hz: 1000,
            joint_rate_hz: 100,
            tracker_rate_hz: 40,
            motor_free_speed_rpm: 31_000.0,
            controller_gain_per_s: 25.0,
            insertion_gain_error: 0.023,
            insertion_backlash_m: 1.8e-3,
            axial_pullback_m_per_rad: 1.5e-3,
            proximal_backlash_m: 0.02e-3,
            proximal_lever_error: 0.027,
            proximal_compliance: 0.037,
            distal_backlash_m: 0.20e-3,
            distal_lever_error: 0.098,
            distal_compliance: 0.13,
            coupling_rad_per_rad: 0.217,
            coupling_friction_rad: 0.028,
            distal_twist_rad_per_rad: -1.5,
            rotation_slack_m: 1.45e-3,
            plays_start_centred: true,
            rotation_windup_m_per_rad: 6.2e-3,
            sleeve_radius_error: 0.10,
            l_s_offset_m: 0.6e-3,
            w0_offset_m: 0.1e-3,
            phi0_offset_rad: 3f64.to_radians(),
            bend_length_scale: 1.15,
            tip_length_offset_m: 0.3e-3,
            tip_sensor_offset_m: Vector3::new(0.63e-3, 0.47e-3, 0.99e-3),
            tip_sensor_rotation_rad: Vector3::new(0.0243, 0.0168, -0.254),
            jitter_m: 0.015e-3,
            orientation_jitter_rad: 0.05f64.to_radians(),
            distortion_m: 0.5e-3,
            orientation_distortion_rad: 0.3f64.to_radians(),
            missing_fraction: 0.02,
            latency_s: 0.003,
            tracker_from_base: Isometry3::from_parts(
                Translation3::new(0.010, -0.020, 0.055),
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 25f64.to_radians()),
            ),
            base_from_reference: Isometry3::from_parts(
                Translation3::new(0.025, 0.010, 0.335),
                UnitQuaternion::from_euler_angles(10f64.to_radians(), 0.0, std::f64::consts::FRAC_PI_2),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every deviation of the plant and the tracker is off in `ideal()`: a
    /// field added later with a non-zero default must be named there too.
    #[test]
    fn ideal_turns_every_deviation_off() {
        let not_deviations = [
            "motor_free_speed_rpm",
            "controller_gain_per_s",
            "missing_fraction",
            "latency_s",
            "rotation_slack_m",
        ];
        for (name, v) in TwinConfig::ideal().scalars() {
            if not_deviations.contains(&name.as_str()) {
                continue;
            }
            let neutral = if name == "bend_length_scale" { 1.0 } else { 0.0 };
            assert_eq!(v, neutral, "{name} is a deviation that ideal() leaves on");
        }
        assert_eq!(TwinConfig::ideal().rotation_slack_m, 0.9e-3);
    }

    /// The fixture the CLI tests give `--twin-config` is this twin.
    #[test]
    fn the_ideal_tracker_fixture_is_the_default_twin_with_an_ideal_tracker() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/twin/ideal-tracker.toml");
        let file = TwinConfig::from_file(std::path::Path::new(path)).unwrap();
        assert_eq!(file, TwinConfig::default().with_ideal_tracker());
        assert_ne!(file, TwinConfig::default());
    }

    /// A config file is read back as written, and bad ones are refused with
    /// the key and its line.
    #[test]
    fn config_files_round_trip_and_refuse_with_the_line() {
        let c = TwinConfig::default();
        assert_eq!(TwinConfig::from_toml_str(&c.to_toml(), "t.toml").unwrap(), c);
        let e = TwinConfig::from_toml_str("jitter_m = 0.0\nbend_lenght_scale = 1.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:2:"), "{e}");
        assert!(e.to_string().contains("bend_lenght_scale"), "{e}");
        let e = TwinConfig::from_toml_str("\n\ndistal_backlash_m = -1e-4\n", "t.toml").unwrap_err();
        assert_eq!(e.to_string(), "t.toml:3:1: distal_backlash_m: must be ≥ 0, got -0.0001");
        let e = TwinConfig::from_toml_str("missing_fraction = 2.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("missing_fraction"), "{e}");
        let e = TwinConfig::from_toml_str("tip_sensor_offset_m = [1.0, 2.0]\n", "t.toml").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:1:"), "{e}");
    }
}
