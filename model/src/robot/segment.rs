//! One segment of an arm in a robot file: the keys its kind takes, its joint
//! with its limits and actuation, and the segment it makes. Every error names
//! the segment's key (`arm[2].segments[3].max_deg`) and its line.

use std::ops::Range;

use toml::Spanned;

use super::file::{Ctx, RawActuation, RawSegment, build_notch};
use super::*;
use crate::actuation::{ActuationChain, Transmission, neutral_axis_offset_m};

/// A segment as written, with what its checks need.
pub(super) struct SegmentFile<'a> {
    ctx: &'a Ctx<'a>,
    /// The arm (1-based), for errors.
    arm: usize,
    /// `arm[i].segments[k]`.
    prefix: String,
    span: Range<usize>,
    s: &'a RawSegment,
    kind_name: &'a str,
    act: Option<&'a RawActuation>,
}

/// A check's value, or the error naming the key and its line.
type Checked<T> = Result<T, RobotFileError>;

impl<'a> SegmentFile<'a> {
    /// Segment `k` of `n` of arm `arm`, its keys checked against its kind
    /// and its place (only the last is a `tip`).
    pub(super) fn new(
        ctx: &'a Ctx<'a>,
        arm: usize,
        (k, n): (usize, usize),
        raw: &'a Spanned<RawSegment>,
    ) -> Checked<SegmentFile<'a>> {
        let s = raw.get_ref();
        let seg = SegmentFile {
            ctx,
            arm,
            prefix: format!("arm[{arm}].segments[{k}]"),
            span: raw.span(),
            s,
            kind_name: s.kind.get_ref().as_str(),
            act: s.actuation.as_ref().map(|a| a.get_ref()),
        };
        seg.check_keys()?;
        let kind_span = s.kind.span();
        if seg.kind_name == "tip" && k + 1 != n {
            return Err(ctx.error_at(kind_span, &seg.key("kind"), "the `tip` segment must be the last one"));
        }
        if seg.kind_name != "tip" && k + 1 == n {
            return Err(ctx.error_at(kind_span, &seg.key("kind"), "an arm's last segment must be a `tip`"));
        }
        Ok(seg)
    }

    fn key(&self, name: &str) -> String {
        format!("{}.{name}", self.prefix)
    }

    fn act_key(&self, name: &str) -> String {
        self.key(&format!("actuation.{name}"))
    }

    /// Which keys each kind takes; anything else is refused with its key.
    fn check_keys(&self) -> Checked<()> {
        let allowed: &[&str] = match self.kind_name {
            "insertion" => &[
                "joint",
                "min_mm",
                "max_mm",
                "max_speed_mm_s",
                "max_speed_m_s",
                "actuation",
            ],
            "rotation" => &[
                "joint",
                "min_deg",
                "max_deg",
                "max_speed_deg_s",
                "max_speed_rad_s",
                "actuation",
            ],
            "bend" => &[
                "joint",
                "length_mm",
                "min_deg",
                "max_deg",
                "bend_toward_deg",
                "max_speed_deg_s",
                "max_speed_rad_s",
                "notch",
                "actuation",
            ],
            "straight" | "tip" => &["length_mm"],
            other => {
                return Err(self.ctx.error_at(
                    self.s.kind.span(),
                    &self.key("kind"),
                    format!("unknown segment kind `{other}` (expected insertion, rotation, bend, straight or tip)"),
                ));
            }
        };
        for (name, present) in self.s.present_keys() {
            if let Some(present_span) = present
                && !allowed.contains(&name)
            {
                return Err(self.ctx.error_at(
                    present_span,
                    &self.key(name),
                    format!(
                        "is not a key of a `{}` segment (it takes: kind, {})",
                        self.kind_name,
                        allowed.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The segment it makes, its joint (if it has one) added to `joints`.
    pub(super) fn build(&self, joints: &mut Vec<Joint>) -> Checked<SegmentKind> {
        let counts_per_rev = self.counts_per_rev()?;
        let backlash_m = self.backlash_m()?;
        match self.kind_name {
            "insertion" => self.insertion(joints, counts_per_rev, backlash_m),
            "rotation" => self.rotation(joints, counts_per_rev, backlash_m),
            "bend" => self.bend(joints, counts_per_rev, backlash_m),
            // `check_keys` knows no other kind.
            _ => {
                let length_m = self.length_m()?;
                Ok(if self.kind_name == "tip" {
                    SegmentKind::Tip { length_m }
                } else {
                    SegmentKind::Straight { length_m }
                })
            }
        }
    }

    fn insertion(&self, joints: &mut Vec<Joint>, counts_per_rev: f64, backlash_m: f64) -> Checked<SegmentKind> {
        let name = self.new_joint(Some("insertion"), joints)?;
        let (lo, hi) = self.limits(&self.s.min_mm, &self.s.max_mm, "mm")?;
        self.act_only(&[
            "gear_ratio",
            "counts_per_motor_rev",
            "lead_screw_pitch_mm",
            "backlash_mm",
        ])?;
        let chain = ActuationChain {
            gear_ratio: self.act_positive(|a| &a.gear_ratio, "gear_ratio", 100.37)?,
            counts_per_motor_rev: counts_per_rev,
            transmission: Transmission::LeadScrew {
                pitch_m: self.act_positive(|a| &a.lead_screw_pitch_mm, "lead_screw_pitch_mm", 0.5)? * MM,
            },
            backlash_m,
        };
        joints.push(Joint {
            name,
            kind: JointKind::Insertion,
            min: lo * MM,
            max: hi * MM,
            max_speed: self.max_speed(("max_speed_mm_s", MM), ("max_speed_m_s", 1.0))?,
            actuation: chain,
        });
        Ok(SegmentKind::Insertion {
            joint: joints.len() - 1,
        })
    }

    fn rotation(&self, joints: &mut Vec<Joint>, counts_per_rev: f64, backlash_m: f64) -> Checked<SegmentKind> {
        let name = self.new_joint(Some("rotation"), joints)?;
        let (lo, hi) = self.limits(&self.s.min_deg, &self.s.max_deg, "deg")?;
        self.act_only(&[
            "gear_ratio",
            "counts_per_motor_rev",
            "spool_radius_mm",
            "sleeve_radius_mm",
            "backlash_mm",
        ])?;
        let chain = ActuationChain {
            gear_ratio: self.act_positive(|a| &a.gear_ratio, "gear_ratio", 379.17)?,
            counts_per_motor_rev: counts_per_rev,
            transmission: Transmission::TendonSleeve {
                spool_radius_m: self.act_positive(|a| &a.spool_radius_mm, "spool_radius_mm", 2.0)? * MM,
                sleeve_radius_m: self.act_positive(|a| &a.sleeve_radius_mm, "sleeve_radius_mm", 2.5)? * MM,
            },
            backlash_m,
        };
        joints.push(Joint {
            name,
            kind: JointKind::Rotation,
            min: lo.to_radians(),
            max: hi.to_radians(),
            max_speed: self.max_speed(("max_speed_deg_s", DEG), ("max_speed_rad_s", 1.0))?,
            actuation: chain,
        });
        Ok(SegmentKind::Rotation {
            joint: joints.len() - 1,
        })
    }

    fn bend(&self, joints: &mut Vec<Joint>, counts_per_rev: f64, backlash_m: f64) -> Checked<SegmentKind> {
        let (ctx, s) = (self.ctx, self.s);
        let name = self.new_joint(None, joints)?;
        let length_m = self.length_m()?;
        let (lo, hi) = self.limits(&s.min_deg, &s.max_deg, "deg")?;
        let toward = ctx
            .required(&s.bend_toward_deg, self.span.clone(), "bend_toward_deg", self.kind_name)
            .map_err(|mut e| {
                e.key = self.key("bend_toward_deg");
                e
            })?;
        let bend_toward_rad = ctx.finite(toward, &self.key("bend_toward_deg"))?.to_radians();
        let notch = match &s.notch {
            Some(n) => Some(build_notch(ctx, n, &self.key("notch"))?),
            None => None,
        };
        self.act_only(&["gear_ratio", "counts_per_motor_rev", "spool_radius_mm", "backlash_mm"])?;
        let spool_radius_m = self.act_positive(|a| &a.spool_radius_mm, "spool_radius_mm", 2.0)? * MM;
        // The static model needs the notch's lever arm: refuse rather than guess one.
        let Some(notch) = notch else {
            return Err(ctx.error_at(
                self.span.clone(),
                &self.key("notch"),
                "a `bend` segment needs `notch` geometry for its static model",
            ));
        };
        let hard_stop = notch.hard_stop_rad();
        let (lo_r, hi_r) = (lo.to_radians(), hi.to_radians());
        if hi_r.abs().max(lo_r.abs()) > hard_stop + 1e-9 {
            let sp = if hi_r.abs() >= lo_r.abs() {
                s.max_deg.as_ref()
            } else {
                s.min_deg.as_ref()
            };
            return Err(ctx.error_at(
                sp.map_or(self.span.clone(), |v| v.span()),
                &self.key(if hi_r.abs() >= lo_r.abs() { "max_deg" } else { "min_deg" }),
                format!(
                    "exceeds the notch hard stop of {:.2}° (count × height / (r_o + ȳ))",
                    hard_stop.to_degrees()
                ),
            ));
        }
        // The bends of one arm use different gearmotors (the paper's
        // proximal 986.41:1, distal 379.17:1): a default would be wrong for
        // one of them, so the ratio must be said.
        let gear = match self.act.and_then(|a| a.gear_ratio.as_ref()) {
            Some(v) => ctx.positive(v, &self.act_key("gear_ratio"))?,
            None => {
                return Err(ctx.error_at(
                    s.actuation.as_ref().map_or(self.span.clone(), |a| a.span()),
                    &self.act_key("gear_ratio"),
                    "a `bend` segment needs `actuation.gear_ratio` (its gearmotor's ratio; \
                     there is no default, the proximal and distal gearmotors differ)",
                ));
            }
        };
        let chain = ActuationChain {
            gear_ratio: gear,
            counts_per_motor_rev: counts_per_rev,
            transmission: Transmission::TendonNotch {
                spool_radius_m,
                lever_m: notch.inner_radius_m() + neutral_axis_offset_m(&notch),
            },
            backlash_m,
        };
        joints.push(Joint {
            name,
            kind: JointKind::Bend,
            min: lo_r,
            max: hi_r,
            max_speed: self.max_speed(("max_speed_deg_s", DEG), ("max_speed_rad_s", 1.0))?,
            actuation: chain,
        });
        Ok(SegmentKind::Bend(BendSection {
            joint: joints.len() - 1,
            length_m,
            bend_toward_rad,
            notch: Some(notch),
        }))
    }

    /// The segment's joint name (`default` if it may go without one), not
    /// already a joint of the arm.
    fn new_joint(&self, default: Option<&str>, joints: &[Joint]) -> Checked<String> {
        let (name, span) = match (&self.s.joint, default) {
            (Some(j), _) => {
                let name = j.get_ref().trim().to_owned();
                if name.is_empty() || name.contains('/') || name.contains('=') {
                    return Err(self.ctx.error_at(
                        j.span(),
                        &self.key("joint"),
                        "must be a non-empty name without `/` or `=`",
                    ));
                }
                (name, j.span())
            }
            (None, Some(d)) => (d.to_owned(), self.span.clone()),
            (None, None) => {
                return Err(self.ctx.error_at(
                    self.span.clone(),
                    &self.key("joint"),
                    format!("a `{}` segment needs `joint`", self.kind_name),
                ));
            }
        };
        if joints.iter().any(|j| j.name == name) {
            return Err(self.ctx.error_at(
                span,
                &self.key("joint"),
                format!("joint `{name}` appears twice in arm {}", self.arm),
            ));
        }
        Ok(name)
    }

    /// `length_mm`, required and positive, in m.
    fn length_m(&self) -> Checked<f64> {
        let length = self
            .ctx
            .required(&self.s.length_mm, self.span.clone(), "length_mm", self.kind_name)
            .map_err(|mut e| {
                e.key = self.key("length_mm");
                e
            })?;
        Ok(self.ctx.positive(length, &self.key("length_mm"))? * MM)
    }

    /// The joint's limits as written (`unit`: mm or deg), both required, finite and ordered.
    fn limits(&self, min: &Option<Spanned<f64>>, max: &Option<Spanned<f64>>, unit: &str) -> Checked<(f64, f64)> {
        let ctx = self.ctx;
        let (min_key, max_key) = (self.key(&format!("min_{unit}")), self.key(&format!("max_{unit}")));
        let lo = ctx
            .required(min, self.span.clone(), &format!("min_{unit}"), self.kind_name)
            .map_err(|mut e| {
                e.key = min_key.clone();
                e
            })?;
        let hi = ctx
            .required(max, self.span.clone(), &format!("max_{unit}"), self.kind_name)
            .map_err(|mut e| {
                e.key = max_key.clone();
                e
            })?;
        let (lo_v, hi_v) = (ctx.finite(lo, &min_key)?, ctx.finite(hi, &max_key)?);
        if lo_v > hi_v {
            return Err(ctx.error_at(
                lo.span(),
                &min_key,
                format!("minimum {lo_v} {unit} exceeds maximum {hi_v} {unit}"),
            ));
        }
        Ok((lo_v, hi_v))
    }

    /// The joint's maximum speed, SI per second, from either of its two keys
    /// (display unit, SI), each with its factor to SI; `None` when neither is given.
    fn max_speed(&self, display: (&str, f64), si: (&str, f64)) -> Checked<Option<f64>> {
        let get = |name: &str| match name {
            "max_speed_mm_s" => self.s.max_speed_mm_s.as_ref(),
            "max_speed_m_s" => self.s.max_speed_m_s.as_ref(),
            "max_speed_deg_s" => self.s.max_speed_deg_s.as_ref(),
            _ => self.s.max_speed_rad_s.as_ref(),
        };
        match (get(display.0), get(si.0)) {
            (Some(_), Some(b)) => Err(self.ctx.error_at(
                b.span(),
                &self.key(si.0),
                format!("give the maximum speed once: `{}` or `{}`, not both", display.0, si.0),
            )),
            (Some(v), None) => self.speed_of(v, display),
            (None, Some(v)) => self.speed_of(v, si),
            (None, None) => Ok(None),
        }
    }

    fn speed_of(&self, v: &Spanned<f64>, (name, factor): (&str, f64)) -> Checked<Option<f64>> {
        let x = *v.get_ref();
        if !(x.is_finite() && x > 0.0) {
            return Err(self
                .ctx
                .error_at(v.span(), &self.key(name), format!("must be a positive speed, got {x}")));
        }
        Ok(Some(x * factor))
    }

    /// An actuation value that must be positive, `default` if not given.
    fn act_positive(&self, get: fn(&RawActuation) -> &Option<Spanned<f64>>, name: &str, default: f64) -> Checked<f64> {
        match self.act.and_then(|a| get(a).as_ref()) {
            Some(v) => self.ctx.positive(v, &self.act_key(name)),
            None => Ok(default),
        }
    }

    /// The actuation keys given are among `allowed` (those of this kind's drive).
    fn act_only(&self, allowed: &[&str]) -> Checked<()> {
        if let Some(a) = self.act {
            for (name, present) in a.present_keys() {
                if let Some(sp) = present
                    && !allowed.contains(&name)
                {
                    return Err(self.ctx.error_at(
                        sp,
                        &self.act_key(name),
                        format!("does not apply to a `{}` joint", self.kind_name),
                    ));
                }
            }
        }
        Ok(())
    }

    fn counts_per_rev(&self) -> Checked<f64> {
        Ok(match self.act.and_then(|a| a.counts_per_motor_rev.as_ref()) {
            Some(c) if *c.get_ref() > 0 => *c.get_ref() as f64,
            Some(c) => {
                return Err(self.ctx.error_at(
                    c.span(),
                    &self.act_key("counts_per_motor_rev"),
                    "must be a positive count",
                ));
            }
            None => 12.0,
        })
    }

    fn backlash_m(&self) -> Checked<f64> {
        Ok(match self.act.and_then(|a| a.backlash_mm.as_ref()) {
            Some(b) if b.get_ref().is_finite() && *b.get_ref() >= 0.0 => *b.get_ref() * MM,
            Some(b) => {
                return Err(self.ctx.error_at(
                    b.span(),
                    &self.act_key("backlash_mm"),
                    format!("must be ≥ 0, got {}", b.get_ref()),
                ));
            }
            None if self.kind_name == "rotation" => 0.9 * MM,
            None => 0.0,
        })
    }
}
