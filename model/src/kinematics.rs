//! Product-of-exponentials forward kinematics (paper Section III), generated
//! from an arm's chain of segments.
//!
//! For the three-arm tool this is the paper's
//! `g_j(q) = e^{ξ1 L_t} e^{ξ2 θ_r} e^{ξ3 θ_p/2} e^{ξ4 (c_p−l_p)} e^{ξ5 θ_p/2}
//!           e^{ξ6 θ_d/2} e^{ξ7 (c_d−l_d)} e^{ξ8 θ_d/2} · g0`
//! with the corrected ξ8 (see the tests): each bending section is an RPR chain,
//! revolute θ/2, prismatic (chord − length), revolute θ/2, whose product is the
//! constant-curvature arc.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::robot::{Segment, SegmentKind};
use crate::trig::{sin_cos, sin_cos_sinc};

/// A twist ξ = (v, ω) in the base frame at home. `ω = 0` for a prismatic joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Twist {
    /// Linear part v, m (per unit joint value).
    pub v: Vector3<f64>,
    /// Angular part ω, unit or zero.
    pub w: Vector3<f64>,
}

impl Twist {
    /// A revolute twist about unit axis `w` through point `q`: `v = −ω × q`.
    pub fn revolute(w: Vector3<f64>, q: Vector3<f64>) -> Twist {
        Twist { v: -w.cross(&q), w }
    }

    /// A prismatic twist along unit direction `v`.
    pub fn prismatic(v: Vector3<f64>) -> Twist {
        Twist { v, w: Vector3::zeros() }
    }

    /// The 6-vector (v, ω), as the paper prints twists.
    pub fn as_array(&self) -> [f64; 6] {
        [self.v.x, self.v.y, self.v.z, self.w.x, self.w.y, self.w.z]
    }

    /// `e^{ξ̂ θ}` in closed form (Murray, Li, Sastry Eq. 2.36):
    /// `R = e^{ω̂θ}`, `p = (I − R)(ω × v) + ω ωᵀ v θ`; for ω = 0, `p = v θ`.
    pub fn exp(&self, theta: f64) -> Isometry3<f64> {
        if self.w == Vector3::zeros() {
            return Isometry3::from_parts(Translation3::from(self.v * theta), UnitQuaternion::identity());
        }
        let rotation = UnitQuaternion::from_axis_angle(&Unit::new_unchecked(self.w), theta);
        let wxv = self.w.cross(&self.v);
        let p = wxv - rotation * wxv + self.w * self.w.dot(&self.v) * theta;
        Isometry3::from_parts(Translation3::from(p), rotation)
    }
}

/// `c − l` for a constant-curvature section of length `l` bent by `θ`, with
/// chord `c = 2(l/θ)·sin(θ/2)`; a series near θ = 0 avoids 0/0.
pub fn chord_minus_length(length: f64, theta: f64) -> f64 {
    let t2 = theta * theta;
    if t2 < 1e-6 {
        // c/l = 1 − θ²/24 + θ⁴/1920 − θ⁶/322560 + …
        length * (-t2 / 24.0 + t2 * t2 / 1920.0 - t2 * t2 * t2 / 322_560.0)
    } else {
        2.0 * (length / theta) * (theta / 2.0).sin() - length
    }
}

/// d(c − l)/dθ of [`chord_minus_length`]: `l·(cos(θ/2)/θ − 2 sin(θ/2)/θ²)`,
/// by its series near θ = 0.
pub fn chord_minus_length_rate(length: f64, theta: f64) -> f64 {
    let t2 = theta * theta;
    if t2 < 1e-4 {
        // d/dθ (1 − θ²/24 + θ⁴/1920 − θ⁶/322560) = −θ/12 + θ³/480 − θ⁵/53760
        length * theta * (-1.0 / 12.0 + t2 / 480.0 - t2 * t2 / 53_760.0)
    } else {
        let (s, c) = (theta / 2.0).sin_cos();
        length * (c / theta - 2.0 * s / t2)
    }
}

/// Offsets (along the tilt direction, along the start tangent) of the end of
/// a constant-curvature arc of length `length` bent by `theta`.
fn arc_offsets(length: f64, theta: f64) -> (f64, f64) {
    // With h = θ/2 and σ = sin h / h: (1 − cos θ)/θ = sin h · σ and
    // sin θ / θ = cos h · σ, both exact at θ = 0 (σ = 1).
    let (s, c, sinc) = sin_cos_sinc(theta / 2.0);
    (length * s * sinc, length * c * sinc)
}

/// How a joint value enters a factor of the product.
#[derive(Debug, Clone, Copy)]
enum Factor {
    Full,
    Half,
    ChordMinusLength(f64),
}

/// Precomputed revolute twist for a fast exponential.
#[derive(Debug, Clone, Copy)]
struct Revolute {
    axis: Unit<Vector3<f64>>,
    /// ω × (ω × v) and ω × (ω × (ω × v)). ω × v is the foot of the axis'
    /// point on the plane through the origin normal to ω, and the
    /// translation is `p = (I − R)(ω × v)`; by Rodrigues,
    /// `R a = a + sin θ (ω × a) + (1 − cos θ) ω × (ω × a)`, so
    /// `p = −sin θ · ω×(ω×v) − (1 − cos θ) · ω×(ω×(ω×v))`.
    w_wxv: Vector3<f64>,
    w_w_wxv: Vector3<f64>,
}

impl Revolute {
    fn new(t: &Twist) -> Revolute {
        let axis = Unit::new_normalize(t.w);
        let wxv = axis.cross(&t.v);
        let w_wxv = axis.cross(&wxv);
        Revolute {
            axis,
            w_wxv,
            w_w_wxv: axis.cross(&w_wxv),
        }
    }

    #[inline]
    fn exp(&self, theta: f64) -> Isometry3<f64> {
        // ω·v = 0 for the zero-pitch twists we generate, so no ωωᵀvθ term.
        let (s, c) = sin_cos(theta / 2.0);
        let w = self.axis;
        let r = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(c, w.x * s, w.y * s, w.z * s));
        // sin θ = 2 s c, 1 − cos θ = 2 s².
        let p = self.w_wxv * (-2.0 * s * c) - self.w_w_wxv * (2.0 * s * s);
        Isometry3::from_parts(Translation3::from(p), r)
    }
}

// The steps sit in one Vec walked on every FK call: keeping them inline (no Box)
// is worth the size difference.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Step {
    Insertion { joint: usize, direction: Vector3<f64> },
    Rotation { joint: usize, twist: Twist, fast: Revolute },
    Bend(BendStep),
    Straight { end_z_m: f64 },
}

#[derive(Debug, Clone)]
struct BendStep {
    joint: usize,
    start_z_m: f64,
    length_m: f64,
    /// Unit bending axis ω (base frame, at home).
    axis: Vector3<f64>,
    twists: [Twist; 3],
    /// Unit tilt direction d = ω × z at home.
    tilt: Vector3<f64>,
    /// With e the section's end at home: ω × e and ω × (ω × e), for
    /// `R e = e + sin θ (ω × e) + (1 − cos θ) ω × (ω × e)` (Rodrigues).
    w_end: Vector3<f64>,
    w_w_end: Vector3<f64>,
}

impl BendStep {
    /// The product `e^{ξ_a θ/2} e^{ξ_p (c−l)} e^{ξ_b θ/2}` in closed form: a
    /// rotation by θ about ω that carries the section's end (at home) to the
    /// end of the arc. One `sin_cos`, against three exponentials.
    #[inline]
    fn motion(&self, theta: f64) -> Isometry3<f64> {
        let (s, c, sinc) = sin_cos_sinc(theta / 2.0);
        let w = self.axis;
        let rotation = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(c, w.x * s, w.y * s, w.z * s));
        let l = self.length_m;
        // 1 − cos θ = 2 sin²(θ/2), sin θ = 2 sin(θ/2) cos(θ/2); with
        // σ = sin(θ/2)/(θ/2), (1 − cos θ)/θ = s σ and sin θ / θ = c σ.
        let (sin, one_minus_cos) = (2.0 * s * c, 2.0 * s * s);
        let (u, along) = (l * s * sinc, l * c * sinc);
        // start + u·d + along·z − R e, where e = start + l·z.
        let mut t = self.tilt * u - self.w_end * sin - self.w_w_end * one_minus_cos;
        t.z += along - l;
        Isometry3::from_parts(Translation3::from(t), rotation)
    }
}

/// The compiled kinematics of one arm: its twists, in chain order, and home pose.
#[derive(Debug, Clone)]
pub struct ArmKinematics {
    base_m: Vector3<f64>,
    steps: Vec<Step>,
    home: Isometry3<f64>,
    joint_count: usize,
}

impl ArmKinematics {
    /// Generates the twists from the chain. `base_m` is the arm axis' point at
    /// z = 0; `phi` the arm's base angle (its `x_j` points along `phi`).
    pub(crate) fn new(base_m: [f64; 3], phi: f64, segments: &[Segment], joint_count: usize) -> ArmKinematics {
        let base = Vector3::from(base_m);
        let z_axis = Vector3::z();
        let mut steps = Vec::with_capacity(segments.len());
        let mut end_z = 0.0;
        for seg in segments {
            end_z = seg.start_z_m + seg.length_m();
            match &seg.kind {
                SegmentKind::Insertion { joint } => steps.push(Step::Insertion {
                    joint: *joint,
                    direction: z_axis,
                }),
                SegmentKind::Rotation { joint } => {
                    let twist = Twist::revolute(z_axis, base);
                    steps.push(Step::Rotation {
                        joint: *joint,
                        twist,
                        fast: Revolute::new(&twist),
                    })
                }
                SegmentKind::Bend(b) => {
                    let toward = phi + b.bend_toward_rad;
                    // The tip tilts toward d = (cos, sin, 0): the axis is ω = z × d.
                    let axis = Vector3::new(-toward.sin(), toward.cos(), 0.0);
                    let z0 = seg.start_z_m;
                    let first = Twist::revolute(axis, base + z_axis * z0);
                    let chord = Twist::prismatic(z_axis);
                    let second = Twist::revolute(axis, base + z_axis * (z0 + b.length_m));
                    let w_end = axis.cross(&(base + z_axis * (z0 + b.length_m)));
                    steps.push(Step::Bend(BendStep {
                        joint: b.joint,
                        start_z_m: z0,
                        length_m: b.length_m,
                        axis,
                        twists: [first, chord, second],
                        tilt: axis.cross(&z_axis),
                        w_end,
                        w_w_end: axis.cross(&w_end),
                    }));
                }
                SegmentKind::Straight { .. } | SegmentKind::Tip { .. } => steps.push(Step::Straight { end_z_m: end_z }),
            }
        }
        let home = Isometry3::from_parts(Translation3::new(base.x, base.y, end_z), UnitQuaternion::identity());
        ArmKinematics {
            base_m: base,
            steps,
            home,
            joint_count,
        }
    }

    /// The home pose g0 (all joints zero): tip frame in the base frame.
    pub fn home(&self) -> Isometry3<f64> {
        self.home
    }

    /// All twists in product order, as (joint index, twist). For the three-arm
    /// tool these are the paper's ξ1..ξ8 (with ξ8 corrected).
    pub fn twists(&self) -> Vec<(usize, Twist)> {
        self.twists_with_steps()
            .into_iter()
            .map(|((joint, _), twist)| (joint, twist))
            .collect()
    }

    /// Forward kinematics: the tip frame in the base frame for joints `q` (SI, in
    /// the arm's joint order). The caller checks limits and length
    /// ([`crate::Arm::check_limits`]); missing joints read as zero.
    ///
    /// Each bending section's three exponentials are evaluated as their closed-form
    /// product; [`ArmKinematics::tip_pose_poe`] multiplies the eight exponentials one
    /// by one, and the tests hold the two equal.
    #[inline]
    pub fn tip_pose(&self, q: &[f64]) -> Isometry3<f64> {
        let get = |i: usize| q.get(i).copied().unwrap_or(0.0);
        // Eight factors at a time (a chain of the paper's arms is one
        // batch): first every factor's motion, which depends on its joint
        // only (so the processor overlaps their sines and cosines), then
        // their product.
        const BATCH: usize = 8;
        let mut g = Isometry3::identity();
        // Until the first rotation, g is a translation: a factor then only
        // adds its translation (the arm's insertion, then its rotation).
        let mut rotated = false;
        for steps in self.steps.chunks(BATCH) {
            let mut motions = [Isometry3::identity(); BATCH];
            for (m, step) in motions.iter_mut().zip(steps) {
                match step {
                    Step::Insertion { joint, direction } => m.translation.vector = direction * get(*joint),
                    Step::Rotation { joint, fast, .. } => *m = fast.exp(get(*joint)),
                    Step::Bend(b) => *m = b.motion(get(b.joint)),
                    Step::Straight { .. } => {}
                }
            }
            for (m, step) in motions.iter().zip(steps) {
                match step {
                    Step::Straight { .. } => {}
                    Step::Insertion { .. } if rotated => g.translation.vector += g.rotation * m.translation.vector,
                    Step::Insertion { .. } => g.translation.vector += m.translation.vector,
                    _ if rotated => g *= m,
                    _ => {
                        g = Isometry3::from_parts(
                            Translation3::from(g.translation.vector + m.translation.vector),
                            m.rotation,
                        );
                        rotated = true;
                    }
                }
            }
        }
        // g0 is a translation.
        let tip = g.translation.vector + g.rotation * self.home.translation.vector;
        Isometry3::from_parts(Translation3::from(tip), g.rotation)
    }

    /// The paper's product of exponentials, literally:
    /// `e^{ξ1 L_t} e^{ξ2 θ_r} e^{ξ3 θ_p/2} e^{ξ4 (c_p−l_p)} e^{ξ5 θ_p/2} … · g0`.
    pub fn tip_pose_poe(&self, q: &[f64]) -> Isometry3<f64> {
        let get = |i: usize| q.get(i).copied().unwrap_or(0.0);
        let mut g = Isometry3::identity();
        for (joint, twist) in self.twists_with_steps() {
            let theta = get(joint.0);
            let value = match joint.1 {
                Factor::Full => theta,
                Factor::Half => theta / 2.0,
                Factor::ChordMinusLength(l) => chord_minus_length(l, theta),
            };
            g *= twist.exp(value);
        }
        g * self.home
    }

    /// The tip position (base frame, m) and its Jacobian, one column per
    /// joint (m per m or rad), from the POE twists: each factor's twist moved
    /// to the base frame by the product before it, `ξ' = Ad(g) ξ`, gives the
    /// tip point the velocity `v' + ω' × p` per unit factor value, times the
    /// factor's derivative in the joint (1, ½, or d(c − l)/dθ).
    /// `columns` has one entry per joint; missing joints read as zero.
    pub fn tip_position_jacobian(&self, q: &[f64], columns: &mut [Vector3<f64>]) -> Vector3<f64> {
        let get = |i: usize| q.get(i).copied().unwrap_or(0.0);
        // Σ f'·v' and Σ f'·ω' per joint: the column is then a + b × p.
        let mut b = [Vector3::zeros(); 16];
        for c in columns.iter_mut() {
            *c = Vector3::zeros();
        }
        let mut g = Isometry3::identity();
        let mut add = |g: &Isometry3<f64>, joint: usize, twist: &Twist, rate: f64, columns: &mut [Vector3<f64>]| {
            if joint >= columns.len() || joint >= b.len() {
                return;
            }
            let w = g.rotation * twist.w;
            let v = g.rotation * twist.v + g.translation.vector.cross(&w);
            columns[joint] += v * rate;
            b[joint] += w * rate;
        };
        for step in &self.steps {
            match step {
                Step::Insertion { joint, direction } => {
                    add(&g, *joint, &Twist::prismatic(*direction), 1.0, columns);
                    g.translation.vector += g.rotation * (direction * get(*joint));
                }
                Step::Rotation { joint, twist, fast } => {
                    add(&g, *joint, twist, 1.0, columns);
                    g *= fast.exp(get(*joint));
                }
                Step::Bend(s) => {
                    let theta = get(s.joint);
                    add(&g, s.joint, &s.twists[0], 0.5, columns);
                    g *= s.twists[0].exp(theta / 2.0);
                    add(
                        &g,
                        s.joint,
                        &s.twists[1],
                        chord_minus_length_rate(s.length_m, theta),
                        columns,
                    );
                    g *= s.twists[1].exp(chord_minus_length(s.length_m, theta));
                    add(&g, s.joint, &s.twists[2], 0.5, columns);
                    g *= s.twists[2].exp(theta / 2.0);
                }
                Step::Straight { .. } => {}
            }
        }
        let p = (g * self.home).translation.vector;
        for (c, b) in columns.iter_mut().zip(&b) {
            *c += b.cross(&p);
        }
        p
    }

    fn twists_with_steps(&self) -> Vec<((usize, Factor), Twist)> {
        let mut out = Vec::new();
        for step in &self.steps {
            match step {
                Step::Insertion { joint, direction } => {
                    out.push(((*joint, Factor::Full), Twist::prismatic(*direction)))
                }
                Step::Rotation { joint, twist, .. } => out.push(((*joint, Factor::Full), *twist)),
                Step::Bend(b) => {
                    out.push(((b.joint, Factor::Half), b.twists[0]));
                    out.push(((b.joint, Factor::ChordMinusLength(b.length_m)), b.twists[1]));
                    out.push(((b.joint, Factor::Half), b.twists[2]));
                }
                Step::Straight { .. } => {}
            }
        }
        out
    }

    /// Number of joints this arm takes.
    pub fn joint_count(&self) -> usize {
        self.joint_count
    }

    /// Points along the arm's backbone in the base frame, m: the arm's base
    /// (z = 0 at home, moved by the joints), every segment end, and
    /// `samples_per_bend` points inside each bending section (the arcs).
    pub fn backbone(&self, q: &[f64], samples_per_bend: usize) -> Vec<Point3<f64>> {
        let get = |i: usize| q.get(i).copied().unwrap_or(0.0);
        let home_point = |z: f64| Point3::new(self.base_m.x, self.base_m.y, z);
        let mut g = Isometry3::identity();
        let mut points = Vec::with_capacity(4 + self.steps.len() * (samples_per_bend + 1));
        let mut started = false;
        for step in &self.steps {
            let start_z = match step {
                Step::Bend(b) => Some(b.start_z_m),
                Step::Straight { end_z_m } => Some(*end_z_m),
                _ => None,
            };
            if let (Some(z), false) = (start_z, started) {
                points.push(g * home_point(0.0));
                points.push(g * home_point(z));
                started = true;
            }
            match step {
                Step::Insertion { joint, direction } => {
                    g.translation.vector += g.rotation * (direction * get(*joint));
                }
                Step::Rotation { joint, fast, .. } => g *= fast.exp(get(*joint)),
                Step::Bend(b) => {
                    let theta = get(b.joint);
                    // At home the arc lies in the plane of z and the tilt
                    // direction d = ω × z; the joints before it move it by g.
                    let tilt = b.tilt;
                    let start = home_point(b.start_z_m);
                    let n = samples_per_bend.max(1);
                    for k in 1..=n {
                        let s = k as f64 / n as f64;
                        let (u, w) = arc_offsets(b.length_m * s, theta * s);
                        points.push(g * (start + tilt * u + Vector3::z() * w));
                    }
                    g *= b.motion(theta);
                }
                Step::Straight { end_z_m } => points.push(g * home_point(*end_z_m)),
            }
        }
        points.dedup_by(|a, b| (*a - *b).norm() < 1e-15);
        points
    }
}
