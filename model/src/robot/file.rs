//! Reading a robot file: the TOML as written (keys in mm and degrees), its
//! checks, each naming the key and its line, and the robot built from it in SI.

use std::ops::Range;

use serde::Deserialize;
use toml::Spanned;

use super::segment::SegmentFile;
use super::*;
use crate::actuation::NotchGeometry;
use crate::kinematics::ArmKinematics;

/// Parses and validates a robot file's text (see [`Robot::from_toml_str`]).
pub(super) fn parse(text: &str, source_name: &str) -> Result<Robot, RobotFileError> {
    let ctx = Ctx { text, source_name };
    let raw: RawRobot = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        ctx.error_at(
            span.clone(),
            &toml_error_key(text, span.start, e.message()),
            e.message(),
        )
    })?;
    build(&ctx, raw)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: Option<String>,
    tool: Spanned<RawTool>,
    #[serde(default)]
    arm: Vec<Spanned<RawArm>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTool {
    arm_count: Spanned<i64>,
    phi0_deg: Spanned<f64>,
    w0_mm: Spanned<f64>,
    l_s_mm: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArm {
    segments: Spanned<Vec<Spanned<RawSegment>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSegment {
    pub(super) kind: Spanned<String>,
    pub(super) joint: Option<Spanned<String>>,
    pub(super) length_mm: Option<Spanned<f64>>,
    pub(super) min_mm: Option<Spanned<f64>>,
    pub(super) max_mm: Option<Spanned<f64>>,
    pub(super) min_deg: Option<Spanned<f64>>,
    pub(super) max_deg: Option<Spanned<f64>>,
    pub(super) bend_toward_deg: Option<Spanned<f64>>,
    pub(super) max_speed_mm_s: Option<Spanned<f64>>,
    pub(super) max_speed_m_s: Option<Spanned<f64>>,
    pub(super) max_speed_deg_s: Option<Spanned<f64>>,
    pub(super) max_speed_rad_s: Option<Spanned<f64>>,
    pub(super) notch: Option<Spanned<RawNotch>>,
    pub(super) actuation: Option<Spanned<RawActuation>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawNotch {
    outer_diameter_mm: Spanned<f64>,
    inner_diameter_mm: Spanned<f64>,
    depth_of_cut_mm: Spanned<f64>,
    count: Spanned<i64>,
    height_mm: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawActuation {
    pub(super) gear_ratio: Option<Spanned<f64>>,
    pub(super) counts_per_motor_rev: Option<Spanned<i64>>,
    pub(super) lead_screw_pitch_mm: Option<Spanned<f64>>,
    pub(super) spool_radius_mm: Option<Spanned<f64>>,
    pub(super) sleeve_radius_mm: Option<Spanned<f64>>,
    pub(super) backlash_mm: Option<Spanned<f64>>,
}

pub(super) struct Ctx<'a> {
    text: &'a str,
    source_name: &'a str,
}

impl Ctx<'_> {
    pub(super) fn error_at(&self, span: Range<usize>, key: &str, message: impl fmt::Display) -> RobotFileError {
        let (line, column) = line_column(self.text, span.start);
        RobotFileError {
            source_name: self.source_name.to_owned(),
            line,
            column,
            key: key.to_owned(),
            message: message.to_string(),
        }
    }

    pub(super) fn positive(&self, v: &Spanned<f64>, key: &str) -> Result<f64, RobotFileError> {
        let x = *v.get_ref();
        if !(x.is_finite() && x > 0.0) {
            return Err(self.error_at(v.span(), key, format!("must be a positive length, got {x}")));
        }
        Ok(x)
    }

    pub(super) fn finite(&self, v: &Spanned<f64>, key: &str) -> Result<f64, RobotFileError> {
        let x = *v.get_ref();
        if !x.is_finite() {
            return Err(self.error_at(v.span(), key, format!("must be a finite number, got {x}")));
        }
        Ok(x)
    }

    pub(super) fn required<'v, T>(
        &self,
        v: &'v Option<Spanned<T>>,
        segment_span: Range<usize>,
        key: &str,
        kind: &str,
    ) -> Result<&'v Spanned<T>, RobotFileError> {
        v.as_ref()
            .ok_or_else(|| self.error_at(segment_span, key, format!("a `{kind}` segment needs `{key}`")))
    }
}

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text.as_bytes()[..offset];
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let line_start = before.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    (line, offset - line_start + 1)
}

/// The key a TOML parse error is about: named in the message ("unknown field
/// `foo`"), else the key on the line where the error is, else `file`.
pub fn toml_error_key(text: &str, span_start: usize, message: &str) -> String {
    for marker in [
        "unknown field `",
        "missing field `",
        "duplicate key `",
        "duplicate field `",
    ] {
        if let Some(rest) = message.split(marker).nth(1)
            && let Some(key) = rest.split('`').next()
        {
            return key.to_owned();
        }
    }
    let offset = span_start.min(text.len());
    let line_start = text.as_bytes()[..offset]
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    match line.split_once('=') {
        Some((key, _)) if !key.trim().is_empty() && !key.contains(['{', '[']) => key.trim().to_owned(),
        _ => "file".to_owned(),
    }
}

fn build(ctx: &Ctx<'_>, raw: RawRobot) -> Result<Robot, RobotFileError> {
    let t = raw.tool.into_inner();
    let arm_count = *t.arm_count.get_ref();
    if arm_count < 1 {
        return Err(ctx.error_at(t.arm_count.span(), "tool.arm_count", "must be at least 1"));
    }
    if arm_count as usize != raw.arm.len() {
        return Err(ctx.error_at(
            t.arm_count.span(),
            "tool.arm_count",
            format!(
                "says {arm_count} arms, but the file describes {} `[[arm]]` tables",
                raw.arm.len()
            ),
        ));
    }
    let tool = Tool {
        arm_count: arm_count as usize,
        phi0_rad: ctx.finite(&t.phi0_deg, "tool.phi0_deg")?.to_radians(),
        w0_m: {
            let w = *t.w0_mm.get_ref();
            if !(w.is_finite() && w >= 0.0) {
                return Err(ctx.error_at(t.w0_mm.span(), "tool.w0_mm", format!("must be ≥ 0, got {w}")));
            }
            w * MM
        },
        l_s_m: ctx.positive(&t.l_s_mm, "tool.l_s_mm")? * MM,
    };

    let mut arms = Vec::with_capacity(raw.arm.len());
    for (i, raw_arm) in raw.arm.iter().enumerate() {
        arms.push(build_arm(ctx, &tool, i + 1, raw_arm)?);
    }
    Ok(Robot {
        name: raw.name.unwrap_or_else(|| ctx.source_name.to_owned()),
        tool,
        arms,
        source_toml: ctx.text.to_owned(),
    })
}

fn build_arm(ctx: &Ctx<'_>, tool: &Tool, index: usize, raw: &Spanned<RawArm>) -> Result<Arm, RobotFileError> {
    let phi = tool.phi0_rad + (index as f64 - 1.0) * std::f64::consts::TAU / tool.arm_count as f64;
    let base = [tool.w0_m * phi.cos(), tool.w0_m * phi.sin(), 0.0];
    let mut segments = Vec::new();
    let mut joints: Vec<Joint> = Vec::new();
    let mut z = tool.l_s_m;
    let raw_segments = raw.get_ref().segments.get_ref();
    if raw_segments.is_empty() {
        return Err(ctx.error_at(
            raw.get_ref().segments.span(),
            &format!("arm[{index}].segments"),
            "is empty",
        ));
    }
    for (k, rs) in raw_segments.iter().enumerate() {
        let kind = SegmentFile::new(ctx, index, (k, raw_segments.len()), rs)?.build(&mut joints)?;
        let segment = Segment { kind, start_z_m: z };
        z += segment.length_m();
        segments.push(segment);
    }
    let kinematics = ArmKinematics::new(base, phi, &segments, joints.len());
    Ok(Arm {
        index,
        base_angle_rad: phi,
        base_position_m: base,
        segments,
        joints,
        kinematics,
    })
}

pub(super) fn build_notch(ctx: &Ctx<'_>, n: &Spanned<RawNotch>, prefix: &str) -> Result<NotchGeometry, RobotFileError> {
    let r = n.get_ref();
    let key = |k: &str| format!("{prefix}.{k}");
    let od = ctx.positive(&r.outer_diameter_mm, &key("outer_diameter_mm"))? * MM;
    let id = ctx.positive(&r.inner_diameter_mm, &key("inner_diameter_mm"))? * MM;
    let depth = ctx.positive(&r.depth_of_cut_mm, &key("depth_of_cut_mm"))? * MM;
    let height = ctx.positive(&r.height_mm, &key("height_mm"))? * MM;
    let count = *r.count.get_ref();
    if count < 1 {
        return Err(ctx.error_at(r.count.span(), &key("count"), "must be at least 1"));
    }
    if id >= od {
        return Err(ctx.error_at(
            r.inner_diameter_mm.span(),
            &key("inner_diameter_mm"),
            "must be smaller than outer_diameter_mm",
        ));
    }
    // The cut must pass the inner wall (so both circular segments exist) and leave a spine.
    let (ro, ri) = (od / 2.0, id / 2.0);
    if depth <= ro - ri || depth >= ro + ri {
        return Err(ctx.error_at(
            r.depth_of_cut_mm.span(),
            &key("depth_of_cut_mm"),
            format!(
                "must cut through the inner wall and leave a spine: between {:.3} and {:.3} mm",
                (ro - ri) / MM,
                (ro + ri) / MM
            ),
        ));
    }
    Ok(NotchGeometry {
        outer_radius_m: ro,
        inner_radius_m: ri,
        depth_of_cut_m: depth,
        count: count as u32,
        height_m: height,
    })
}

impl RawSegment {
    pub(super) fn present_keys(&self) -> [(&'static str, Option<Range<usize>>); 13] {
        [
            ("joint", self.joint.as_ref().map(|v| v.span())),
            ("length_mm", self.length_mm.as_ref().map(|v| v.span())),
            ("min_mm", self.min_mm.as_ref().map(|v| v.span())),
            ("max_mm", self.max_mm.as_ref().map(|v| v.span())),
            ("min_deg", self.min_deg.as_ref().map(|v| v.span())),
            ("max_deg", self.max_deg.as_ref().map(|v| v.span())),
            ("bend_toward_deg", self.bend_toward_deg.as_ref().map(|v| v.span())),
            ("max_speed_mm_s", self.max_speed_mm_s.as_ref().map(|v| v.span())),
            ("max_speed_m_s", self.max_speed_m_s.as_ref().map(|v| v.span())),
            ("max_speed_deg_s", self.max_speed_deg_s.as_ref().map(|v| v.span())),
            ("max_speed_rad_s", self.max_speed_rad_s.as_ref().map(|v| v.span())),
            ("notch", self.notch.as_ref().map(|v| v.span())),
            ("actuation", self.actuation.as_ref().map(|v| v.span())),
        ]
    }
}

impl RawActuation {
    pub(super) fn present_keys(&self) -> [(&'static str, Option<Range<usize>>); 6] {
        [
            ("gear_ratio", self.gear_ratio.as_ref().map(|v| v.span())),
            (
                "counts_per_motor_rev",
                self.counts_per_motor_rev.as_ref().map(|v| v.span()),
            ),
            (
                "lead_screw_pitch_mm",
                self.lead_screw_pitch_mm.as_ref().map(|v| v.span()),
            ),
            ("spool_radius_mm", self.spool_radius_mm.as_ref().map(|v| v.span())),
            ("sleeve_radius_mm", self.sleeve_radius_mm.as_ref().map(|v| v.span())),
            ("backlash_mm", self.backlash_mm.as_ref().map(|v| v.span())),
        ]
    }
}
