//! Time association, registration and the errors of one log.

use cannula_model::{Arm, JointKind, SegmentKind};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::frames::LogData;
use crate::parts::collect_with_rows;
use crate::rows::Rows;
use crate::{AnalyzeError, Unregistered};

/// How the tracker's reference frame is registered to the robot base.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Align {
    /// The paper's way: displacements from the unactuated tip. The mean tracked
    /// pose before the joints first move is registered onto the model's home tip
    /// frame (position and orientation).
    #[default]
    Home,
    /// Least-squares SE(3) fit of the tracked positions onto the model's (Kabsch/Umeyama).
    Rigid,
    /// The log's `/tf_static` base ↔ reference transform.
    Tf,
    /// None: the reference frame is taken as the base frame.
    None,
}

impl Align {
    /// As written in tables.
    pub fn as_str(self) -> &'static str {
        match self {
            Align::Home => "home",
            Align::Rigid => "rigid",
            Align::Tf => "tf",
            Align::None => "none",
        }
    }
}

/// Tracked and modelled tip at every tracker stamp inside the joint stream's span.
#[derive(Debug, Clone, Default)]
pub struct Association {
    /// Tracker stamps kept, ns.
    pub t_ns: Vec<i64>,
    /// Index into the log's tip samples.
    pub tip_index: Vec<usize>,
    /// The arm's joints interpolated at each stamp, SI.
    pub q: Rows,
    /// Model tip frame in the base frame.
    pub base_from_tip_model: Vec<Isometry3<f64>>,
    /// Tracked samples outside the joint stream's time span, dropped.
    pub dropped: usize,
}

/// The log's joint stream interpolated at each of `stamps_ns` (sorted), or
/// `None` if one lies outside its span.
pub fn joints_at(data: &LogData, stamps_ns: &[i64]) -> Option<Rows> {
    let mut rows = Rows::with_capacity(data.joint_q.width(), stamps_ns.len());
    let (mut hint, mut q) = (0, Vec::with_capacity(data.joint_q.width()));
    for &t in stamps_ns {
        if !interpolate(&data.joint_t_ns, &data.joint_q, t, &mut hint, &mut q) {
            return None;
        }
        rows.push(&q);
    }
    Some(rows)
}

/// Linear interpolation of the joint stream at `t`, into `out`; false (and
/// `out` untouched) outside the stream's span.
fn interpolate(t_ns: &[i64], q: &Rows, t: i64, hint: &mut usize, out: &mut Vec<f64>) -> bool {
    if t_ns.is_empty() || t_ns.len() > q.len() || t < t_ns[0] || t > t_ns[t_ns.len() - 1] {
        return false;
    }
    out.clear();
    // Tracker stamps arrive sorted: walk forward from the last position.
    while *hint + 1 < t_ns.len() && t_ns[*hint + 1] <= t {
        *hint += 1;
    }
    while *hint > 0 && t_ns[*hint] > t {
        *hint -= 1;
    }
    let i = *hint;
    if i + 1 >= t_ns.len() || t_ns[i + 1] == t_ns[i] {
        out.extend_from_slice(q.row(i));
        return true;
    }
    let w = (t - t_ns[i]) as f64 / (t_ns[i + 1] - t_ns[i]) as f64;
    out.extend(q.row(i).iter().zip(q.row(i + 1)).map(|(a, b)| a + (b - a) * w));
    true
}

/// The tracked samples whose stamps lie within the joint stream's time
/// span (the ones a model can be evaluated at), by index.
pub fn tips_within_joint_span(data: &LogData) -> Vec<usize> {
    let (Some(&first), Some(&last)) = (data.joint_t_ns.first(), data.joint_t_ns.last()) else {
        return Vec::new();
    };
    (0..data.tip_t_ns.len())
        .filter(|&i| (first..=last).contains(&data.tip_t_ns[i]))
        .collect()
}

/// Evaluates the model at every tracker stamp from joints interpolated in time.
/// The stamps are taken in parts, one per core ([`collect_with_rows`]); each part
/// starts its walk along the joint stream where a walk from the first stamp
/// would be, so the result is the same as one pass.
pub fn associate(data: &LogData) -> Association {
    let arm = &data.robot.arms[data.arm - 1];
    let kin = arm.kinematics();
    let width = data.joint_q.width();
    let tip_index = tips_within_joint_span(data);
    let n = tip_index.len();
    let dropped = data.tip_t_ns.len() - n;
    // Joint stamps without their joints (a hand-made LogData) give no sample.
    if data.joint_t_ns.len() > data.joint_q.len() {
        return Association {
            q: Rows::with_capacity(width, 0),
            dropped,
            ..Association::default()
        };
    }
    // Every stamp inside the span has an interpolated value. The rows start
    // as zeros the kernel has not yet made (calloc): each part faults in its own.
    let mut q_flat = vec![0.0; n * width];
    let base_from_tip_model = if width == 0 {
        vec![kin.tip_pose(&[]); n]
    } else {
        // Each part walks the joint stream from the last joint sample at or
        // before its first stamp.
        let start = |i: usize| {
            let t = data.tip_t_ns[i];
            data.joint_t_ns.partition_point(|&s| s <= t).saturating_sub(1)
        };
        let walk = || (None::<usize>, Vec::with_capacity(width));
        collect_with_rows(&mut q_flat, width, walk, |(hint, q), k, row| {
            let i = tip_index[k];
            let hint = hint.get_or_insert_with(|| start(i));
            let inside = interpolate(&data.joint_t_ns, &data.joint_q, data.tip_t_ns[i], hint, q);
            debug_assert!(inside, "tip {i} inside the joints' span");
            row.copy_from_slice(q);
            kin.tip_pose(q)
        })
    };
    Association {
        t_ns: tip_index.iter().map(|&i| data.tip_t_ns[i]).collect(),
        q: Rows::from_flat(width, q_flat),
        base_from_tip_model,
        dropped,
        tip_index,
    }
}

/// Running mean of unit quaternions (sign-aligned normalized sum), good for
/// a tight cluster.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct RotationSum {
    first: Option<nalgebra::Vector4<f64>>,
    sum: nalgebra::Vector4<f64>,
}

impl RotationSum {
    pub(crate) fn add(&mut self, r: &UnitQuaternion<f64>) {
        let v = r.coords;
        let f = *self.first.get_or_insert(v);
        self.sum += if f.dot(&v) < 0.0 { -v } else { v };
    }

    pub(crate) fn mean(&self) -> Option<UnitQuaternion<f64>> {
        (self.sum.norm() > 0.0).then(|| UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(self.sum)))
    }
}

/// Running mean of the tracked poses at rest: what `--align home`
/// registers onto the model's home.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct HomeSums {
    n: u64,
    p: Vector3<f64>,
    r: RotationSum,
}

impl HomeSums {
    pub(crate) fn add(&mut self, pose: &Isometry3<f64>) {
        self.n += 1;
        self.p += pose.translation.vector;
        self.r.add(&pose.rotation);
    }

    /// The mean pose, or `None` without samples.
    pub(crate) fn mean(&self) -> Option<Isometry3<f64>> {
        (self.n > 0).then(|| {
            Isometry3::from_parts(
                Translation3::from(self.p / self.n as f64),
                self.r.mean().unwrap_or_default(),
            )
        })
    }
}

/// What a registration is made from, gathered by either pass (in memory,
/// [`register`]; streamed, `stream::register`): one finaliser,
/// [`Registering::finish`], makes it.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Registering {
    /// Tracked positions against the model's, for `--align rigid`.
    pub rigid: RigidSums,
    /// The tracked poses before the joints first move, for `--align home`.
    pub home: HomeSums,
}

impl Registering {
    /// base_from_reference for `align`: `tf` is the log's `/tf_static`
    /// transform, `model_home` the model's tip at the first joint sample
    /// (`None` without joint samples).
    pub(crate) fn finish(
        &self,
        path: &std::path::Path,
        align: Align,
        tf: Option<Isometry3<f64>>,
        model_home: Option<Isometry3<f64>>,
    ) -> Result<Isometry3<f64>, AnalyzeError> {
        let error = |reason: Unregistered| AnalyzeError::Registration {
            path: path.to_owned(),
            reason,
        };
        match align {
            Align::None => Ok(Isometry3::identity()),
            Align::Tf => tf.ok_or_else(|| error(Unregistered::NoStaticTransform)),
            Align::Rigid => self
                .rigid
                .fit()
                .ok_or_else(|| error(Unregistered::TooFewForRigid(self.rigid.n))),
            Align::Home => {
                let model_home = model_home.ok_or_else(|| error(Unregistered::NoJointSamples))?;
                let tracked_home = self.home.mean().ok_or_else(|| error(Unregistered::NoHome))?;
                Ok(model_home * tracked_home.inverse())
            }
        }
    }
}

/// Least-squares rotation and translation taking `from` onto `to` (Kabsch/Umeyama
/// without scale), with the reflection case handled.
pub fn rigid_fit(from: &[Point3<f64>], to: &[Point3<f64>]) -> Option<Isometry3<f64>> {
    if from.len() < 3 || from.len() != to.len() {
        return None;
    }
    // The same running sums as the streamed analysis, so that both give the
    // same fit to the last digit even when the fit is ill-conditioned (a tip
    // that only rotates about its axis barely moves).
    let mut sums = RigidSums::default();
    for (a, b) in from.iter().zip(to) {
        sums.add(&a.coords, &b.coords);
    }
    sums.fit()
}

/// Running sums for [`rigid_fit`] in flat memory. Points are summed as offsets
/// from the first pair, which keeps Σ a bᵀ − n ā b̄ᵀ from cancelling digits.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RigidSums {
    pub n: u64,
    origin: Option<(Vector3<f64>, Vector3<f64>)>,
    sum_a: Vector3<f64>,
    sum_b: Vector3<f64>,
    sum_ab: Matrix3<f64>,
}

impl RigidSums {
    pub fn add(&mut self, a: &Vector3<f64>, b: &Vector3<f64>) {
        let (oa, ob) = *self.origin.get_or_insert((*a, *b));
        let (da, db) = (a - oa, b - ob);
        self.n += 1;
        self.sum_a += da;
        self.sum_b += db;
        self.sum_ab += da * db.transpose();
    }

    /// The fit taking the `a` points onto the `b` points, as [`rigid_fit`].
    pub fn fit(&self) -> Option<Isometry3<f64>> {
        let (oa, ob) = self.origin?;
        if self.n < 3 {
            return None;
        }
        let nf = self.n as f64;
        let (ma, mb) = (self.sum_a / nf, self.sum_b / nf);
        // Σ (a − ā)(b − b̄)ᵀ = Σ a bᵀ − n ā b̄ᵀ, on the offsets.
        let h = self.sum_ab - ma * mb.transpose() * nf;
        fit_from_covariance(&h, &(oa + ma), &(ob + mb))
    }
}

fn fit_from_covariance(h: &Matrix3<f64>, ca: &Vector3<f64>, cb: &Vector3<f64>) -> Option<Isometry3<f64>> {
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, if d == 0.0 { 1.0 } else { d })) * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rotation * ca;
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}

/// The registration base_from_reference for `align`.
pub fn register(data: &LogData, assoc: &Association, align: Align) -> Result<Isometry3<f64>, AnalyzeError> {
    let mut sums = Registering::default();
    match align {
        Align::Rigid => {
            for (&i, model) in assoc.tip_index.iter().zip(&assoc.base_from_tip_model) {
                sums.rigid.add(
                    &data.reference_from_tip[i].translation.vector,
                    &model.translation.vector,
                );
            }
        }
        Align::Home => {
            for i in home_samples(data) {
                sums.home.add(&data.reference_from_tip[i]);
            }
        }
        Align::None | Align::Tf => {}
    }
    let model_home = data
        .joint_q
        .first()
        .map(|q0| data.robot.arms[data.arm - 1].kinematics().tip_pose(q0));
    sums.finish(&data.path, align, data.base_from_reference_tf, model_home)
}

/// The tracked samples before the joint stream first changes (at the first
/// sample that differs from the first), by index: the arm at rest.
fn home_samples(data: &LogData) -> Vec<usize> {
    let Some(q0) = data.joint_q.first() else {
        return Vec::new();
    };
    let moved = data
        .joint_q
        .iter()
        .position(|q| q.iter().zip(q0).any(|(a, b)| (a - b).abs() > 1e-7))
        .map_or(i64::MAX, |k| data.joint_t_ns[k]);
    (0..data.tip_t_ns.len()).filter(|&i| data.tip_t_ns[i] < moved).collect()
}

/// The mean tracked pose (reference_from_tip) at rest, before the joint
/// stream first changes: what `--align home` registers onto the model's home.
pub fn home_reference_from_tip(data: &LogData) -> Result<Isometry3<f64>, AnalyzeError> {
    let error = |reason: Unregistered| AnalyzeError::Registration {
        path: data.path.clone(),
        reason,
    };
    if data.joint_q.is_empty() {
        return Err(error(Unregistered::NoJointSamples));
    }
    let mut home = HomeSums::default();
    for i in home_samples(data) {
        home.add(&data.reference_from_tip[i]);
    }
    home.mean().ok_or_else(|| error(Unregistered::NoHome))
}

/// A tracked orientation that turns less than this (deg) from its first
/// sample, while the model's turns by more than [`TURNS_DEG`], carries no
/// information: a position-only tracker logged as a pose.
pub const STILL_DEG: f64 = 1.0;
/// See [`STILL_DEG`].
pub const TURNS_DEG: f64 = 10.0;

/// How far the tracked and the modelled tip turn from their first sample,
/// deg: a tracked orientation that stays within [`STILL_DEG`] while the
/// model's turns by more than [`TURNS_DEG`] carries no information (a
/// position-only tracker logged as a pose). A fixed sensor rotation S
/// cannot hide a turn: the tracked turn `R_t(0)⁻¹ R_t(k)` is
/// `S⁻¹ R_m(0)⁻¹ R_m(k) S`, of the model's angle. The tables
/// (`metrics::Tables`) and the fit (`calibrate::orientation`) both ask it.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Turns {
    first: Option<(UnitQuaternion<f64>, UnitQuaternion<f64>)>,
    /// Of the tracked and of the model's orientations so far, the one
    /// farthest from the first. The angle between unit quaternions a and b
    /// is `2 atan2(|imag|, |w|)` of `a⁻¹b`, whose w is the dot product of a
    /// and b: the farthest is the one of least `|a·b|`, found without a
    /// trigonometric call per sample; its angle is taken when asked.
    tracked_far: Farthest,
    model_far: Farthest,
}

/// The orientation of least `|first·q|` so far, and that value.
#[derive(Debug, Clone, Copy)]
struct Farthest {
    abs_dot: f64,
    q: UnitQuaternion<f64>,
}

impl Default for Farthest {
    fn default() -> Farthest {
        Farthest {
            abs_dot: f64::INFINITY,
            q: UnitQuaternion::identity(),
        }
    }
}

impl Farthest {
    fn add(&mut self, first: &UnitQuaternion<f64>, q: &UnitQuaternion<f64>) {
        let abs_dot = first.coords.dot(&q.coords).abs();
        if abs_dot < self.abs_dot {
            *self = Farthest { abs_dot, q: *q };
        }
    }
}

impl Turns {
    pub(crate) fn add(&mut self, tracked: &UnitQuaternion<f64>, model: &UnitQuaternion<f64>) {
        let (t0, m0) = *self.first.get_or_insert((*tracked, *model));
        self.tracked_far.add(&t0, tracked);
        self.model_far.add(&m0, model);
    }

    /// The largest turn of the tracked orientation so far, deg.
    pub(crate) fn tracked_deg(&self) -> f64 {
        self.first
            .map_or(0.0, |(t0, _)| t0.angle_to(&self.tracked_far.q).to_degrees())
    }

    /// The largest turn of the model's, deg.
    pub(crate) fn model_deg(&self) -> f64 {
        self.first
            .map_or(0.0, |(_, m0)| m0.angle_to(&self.model_far.q).to_degrees())
    }

    /// Whether the tracked orientation says nothing (see [`Turns`]).
    pub(crate) fn says_nothing(&self) -> bool {
        self.model_deg() > TURNS_DEG && self.tracked_deg() < STILL_DEG
    }

    /// Why the tracked orientation says nothing, or `None`.
    pub(crate) fn uninformative(&self) -> Option<String> {
        self.says_nothing().then(|| {
            format!(
                "its tracked orientation stays within {:.2}° while the model's turns by {:.1}° (a position-only tracker logged as a pose?)",
                self.tracked_deg(),
                self.model_deg()
            )
        })
    }
}

/// Joint values recovered from the tracked tip pose (in the base frame): the
/// paper's joint-space check of the static models.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RecoveredJoints {
    /// Per joint of the arm, SI; `None` where this pose does not determine it.
    pub values: [Option<f64>; 8],
}

impl RecoveredJoints {
    /// Joint `j`'s error: recovered − `q[j]` (the model's), SI; `None` where
    /// it was not recovered.
    pub fn error(&self, j: usize, q: &[f64]) -> Option<f64> {
        self.values.get(j).copied().flatten().map(|v| v - q[j])
    }
}

/// The bending plane of an arm whose bends all lie in one plane: `ψ` (angle of
/// the plane's rotation axis frame) and the sign of each bend joint.
fn bend_plane(arm: &Arm) -> Option<(f64, Vec<(usize, f64)>)> {
    let bends: Vec<_> = arm
        .segments
        .iter()
        .filter_map(|s| {
            if let SegmentKind::Bend(b) = &s.kind {
                Some(b)
            } else {
                None
            }
        })
        .collect();
    let first = bends.first()?;
    let mut signs = Vec::new();
    for b in &bends {
        let d = (b.bend_toward_rad - first.bend_toward_rad).rem_euclid(std::f64::consts::TAU);
        let sign = if d.abs() < 1e-9 || (d - std::f64::consts::TAU).abs() < 1e-9 {
            -1.0
        } else if (d - std::f64::consts::PI).abs() < 1e-9 {
            1.0
        } else {
            return None;
        };
        signs.push((b.joint, sign));
    }
    Some((
        arm.base_angle_rad + first.bend_toward_rad - std::f64::consts::FRAC_PI_2,
        signs,
    ))
}

/// The twist of `r` about the z axis in its swing–twist decomposition
/// `r = swing · Rz(τ)`, where the swing turns about an axis normal to z: for
/// the unit quaternion (w, x, y, z), `τ = 2 atan2(z, w)`. For the arm's tip
/// `Rz(ψ+θ_r)·Rx(b)·Rz(−ψ) = [Rz(ψ+θ_r)·Rx(b)·Rz(−ψ−θ_r)]·Rz(θ_r)`, so the
/// twist is the rotation joint `θ_r` at every bend `b`. A sensor tilted by β
/// in the tip changes it by O(β²) only, where the ZXZ angles of a nearly
/// straight tip swap branches.
pub fn twist(r: &UnitQuaternion<f64>) -> f64 {
    2.0 * r.k.atan2(r.w)
}

/// `wrap(twist(b) − twist(a))` with one `atan2`, not two: for the twists'
/// half-angles α = atan2(a.z, a.w) and β = atan2(b.z, b.w), β − α is
/// atan2(a.w b.z − a.z b.w, a.w b.w + a.z b.z) up to a whole turn, which
/// doubling makes two whole turns and the wrap takes away.
fn twist_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let (a, b) = (a.quaternion(), b.quaternion());
    wrap(2.0 * (a.w * b.k - a.k * b.w).atan2(a.w * b.w + a.k * b.k))
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// What joint recovery needs of an arm, worked out once: its insertion and
/// rotation joints and its bending plane.
#[derive(Debug, Clone)]
pub struct JointRecovery {
    insertion: Vec<usize>,
    rotation: Option<usize>,
    plane: Option<(f64, Vec<(usize, f64)>)>,
}

impl JointRecovery {
    pub fn new(arm: &Arm) -> JointRecovery {
        JointRecovery {
            insertion: (0..arm.joints.len().min(8))
                .filter(|&k| arm.joints[k].kind == JointKind::Insertion)
                .collect(),
            rotation: arm.joints.iter().position(|j| j.kind == JointKind::Rotation),
            plane: bend_plane(arm),
        }
    }

    /// The joints recovered from `tracked`, near `q` and the model's `model`.
    ///
    /// For an arm with a rotation and bends in one plane the tip rotation is
    /// `Rz(ψ+θ_r)·Rx(b)·Rz(−ψ)` with `b = Σ s_k θ_k`: ZXZ Euler angles give `b`,
    /// and the tip's [`twist`] gives `θ_r`. A single bend is recovered when the other bends are at zero in
    /// the model; insertion from the position along the arm axis.
    pub fn recover(&self, q: &[f64], model: &Isometry3<f64>, tracked: &Isometry3<f64>) -> RecoveredJoints {
        self.recover_where(q, q, model, tracked)
    }

    /// The joints of one associated sample, as the tables count them: with a
    /// calibrated model (`calibrated`: the log's own joints at the stamp, and
    /// the tip frame of its sensor frame) [`JointRecovery::recover_where`] in
    /// the tip's frame, else [`JointRecovery::recover`]. The in-memory and
    /// the streamed measures both call this.
    pub fn recover_sample(
        &self,
        q: &[f64],
        calibrated: Option<(&[f64], &Isometry3<f64>)>,
        model: &Isometry3<f64>,
        tracked: &Isometry3<f64>,
    ) -> RecoveredJoints {
        match calibrated {
            Some((commanded, sensor_from_tip)) => {
                self.recover_where(q, commanded, &(model * sensor_from_tip), &(tracked * sensor_from_tip))
            }
            None => self.recover(q, model, tracked),
        }
    }

    /// [`JointRecovery::recover`], with the other bends judged still or not
    /// by `commanded` (the commanded joints at the same stamp) rather than
    /// by `q`: a calibrated model's effective bends are never quite still
    /// (its coupling moves one whenever another does), and its joint rows
    /// must count the same samples as the nominal ones.
    pub fn recover_where(
        &self,
        q: &[f64],
        commanded: &[f64],
        model: &Isometry3<f64>,
        tracked: &Isometry3<f64>,
    ) -> RecoveredJoints {
        let mut out = RecoveredJoints::default();
        let small = 0.5f64.to_radians();
        for &k in &self.insertion {
            out.values[k] = Some(q[k] + (tracked.translation.z - model.translation.z));
        }
        if let Some(i) = self.rotation.filter(|&i| i < 8) {
            // The tube's roll about its own axis, the twist of the tracked
            // frame against the model's: defined at every bend, with no
            // branch to switch (the bend plane `a` is not, near straight).
            out.values[i] = Some(q[i] + twist_between(&model.rotation, &tracked.rotation));
        }
        let Some((psi, signs)) = &self.plane else {
            return out;
        };
        let psi = *psi;
        let r = tracked.rotation.to_rotation_matrix();
        let m = r.matrix();
        let rotation_joint = self.rotation;
        let model_a = psi + rotation_joint.map_or(0.0, |i| q[i]);
        let model_b: f64 = signs.iter().map(|(j, s)| s * q[*j]).sum();
        // ZXZ: R22 = cos b, R02 = sin a sin b, R12 = −cos a sin b.
        let b_abs = m[(2, 2)].clamp(-1.0, 1.0).acos();
        // The bend's sign: of the twin ZXZ solutions (a, b) and (a + π, −b),
        // the one whose bend plane `a` is nearer the model's; nearly
        // straight, where `a` is not defined, the model's sign.
        let b = if b_abs > 3f64.to_radians() {
            let a1 = m[(0, 2)].atan2(-m[(1, 2)]);
            if wrap(a1 - model_a).abs() <= wrap(a1 + std::f64::consts::PI - model_a).abs() {
                b_abs
            } else {
                -b_abs
            }
        } else if model_b >= 0.0 {
            b_abs
        } else {
            -b_abs
        };
        for (j, s) in signs {
            let others_still = signs
                .iter()
                .all(|(o, _)| o == j || commanded.get(*o).is_some_and(|v| v.abs() < small));
            if others_still && *j < 8 {
                out.values[*j] = Some(s * b);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Orientations spread over the sphere and the twist, from a fixed
    /// sequence (no random crate): about every axis, with angles up to and
    /// past half a turn, and the straight and the half-turn cases.
    fn orientations() -> Vec<UnitQuaternion<f64>> {
        let mut out = vec![
            UnitQuaternion::identity(),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -std::f64::consts::PI + 1e-12),
        ];
        for k in 0..400 {
            let t = k as f64;
            out.push(UnitQuaternion::from_euler_angles(
                (t * 0.731).sin() * 3.2,
                (t * 0.377).cos() * 1.6,
                (t * 1.913).sin() * 3.3,
            ));
        }
        out
    }

    #[test]
    fn the_twist_between_two_frames_is_the_difference_of_their_twists() {
        let qs = orientations();
        for a in &qs {
            for b in qs.iter().step_by(7) {
                let two_calls = wrap(twist(b) - twist(a));
                let one_call = twist_between(a, b);
                // The same angle on the circle (±π are one angle).
                let d = wrap(one_call - two_calls).abs();
                assert!(d < 1e-12, "{a:?} {b:?}: {one_call} against {two_calls}");
            }
        }
    }

    #[test]
    fn the_farthest_turn_is_the_largest_angle_from_the_first() {
        let qs = orientations();
        let mut turns = Turns::default();
        let model: Vec<_> = qs.iter().map(|q| q * q).collect();
        for (t, m) in qs.iter().zip(&model) {
            turns.add(t, m);
        }
        let largest =
            |xs: &[UnitQuaternion<f64>]| xs.iter().map(|q| xs[0].angle_to(q).to_degrees()).fold(0.0, f64::max);
        assert!((turns.tracked_deg() - largest(&qs)).abs() < 1e-9);
        assert!((turns.model_deg() - largest(&model)).abs() < 1e-9);
        assert_eq!(Turns::default().tracked_deg(), 0.0);
    }

    fn transform_points(iso: &Isometry3<f64>, pts: &[Point3<f64>]) -> Vec<Point3<f64>> {
        pts.iter().map(|p| iso * p).collect()
    }

    #[test]
    fn rigid_fit_recovers_a_known_transform() {
        let truth = Isometry3::new(Vector3::new(0.01, -0.2, 0.33), Vector3::new(0.3, -1.1, 0.7));
        let pts: Vec<Point3<f64>> = (0..50)
            .map(|i| {
                let t = i as f64;
                Point3::new((t * 0.37).sin() * 0.02, (t * 0.11).cos() * 0.03, t * 1e-3)
            })
            .collect();
        let fit = rigid_fit(&pts, &transform_points(&truth, &pts)).unwrap();
        assert!((fit.translation.vector - truth.translation.vector).norm() < 1e-12);
        assert!(fit.rotation.angle_to(&truth.rotation) < 1e-10);
    }

    #[test]
    fn rigid_fit_of_coplanar_points_is_a_rotation_not_a_reflection() {
        // Points in a plane admit a reflection that fits as well; the fit must
        // still be a proper rotation (det = +1).
        let truth = Isometry3::new(Vector3::new(0.1, 0.0, 0.0), Vector3::new(0.0, 0.0, 2.0));
        let pts: Vec<Point3<f64>> = (0..20)
            .map(|i| Point3::new(i as f64 * 0.01, (i % 3) as f64 * 0.01, 0.0))
            .collect();
        let fit = rigid_fit(&pts, &transform_points(&truth, &pts)).unwrap();
        let r = fit.rotation.to_rotation_matrix();
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        for (a, b) in transform_points(&fit, &pts).iter().zip(transform_points(&truth, &pts)) {
            assert!((a - b).norm() < 1e-12);
        }
        assert!(rigid_fit(&pts[..2], &pts[..2]).is_none());
    }

    /// The tube turned by δ more than the model says is recovered as δ at
    /// every bend, straight included, and a sensor tilted by 1.7° in the tip,
    /// registered at home, moves the recovered rotation of a straight sweep
    /// by O(β²) only (the ZXZ bend-plane angle read its tilt's azimuth, by
    /// tens of degrees near a half turn).
    #[test]
    fn the_rotation_is_the_twist_at_every_bend_and_a_tilted_sensor_does_not_move_it() {
        let robot = cannula_model::Robot::three_arm_tool();
        let arm = &robot.arms[0];
        let kin = arm.kinematics();
        let recovery = JointRecovery::new(arm);
        let r = arm.joints.iter().position(|j| j.kind == JointKind::Rotation).unwrap();
        let delta = 7f64.to_radians();
        for (proximal, distal) in [(0.0, 0.0), (0.5, 1.0), (5.0, 15.0), (20.0, 45.0)] {
            for theta_deg in [-170.0, -90.0, 0.0, 45.0, 135.0, 179.0] {
                let mut q = vec![
                    0.01,
                    f64::to_radians(theta_deg),
                    f64::to_radians(proximal),
                    f64::to_radians(distal),
                ];
                let model = kin.tip_pose(&q);
                q[r] += delta;
                let tracked = kin.tip_pose(&q);
                q[r] -= delta;
                let got = recovery.recover(&q, &model, &tracked).error(r, &q).unwrap();
                assert!(
                    (got - delta).abs() < 1e-9,
                    "bends {proximal}°/{distal}°, rotation {theta_deg}°: recovered {}° off, not 7°",
                    got.to_degrees()
                );
            }
        }
        let sensor = UnitQuaternion::from_scaled_axis(Vector3::new(0.0243, 0.0168, 0.0));
        let tip_from_sensor = Isometry3::from_parts(Translation3::identity(), sensor);
        let q0 = [0.0, 0.0, 0.0, 0.0];
        let base_from_reference = kin.tip_pose(&q0) * (kin.tip_pose(&q0) * tip_from_sensor).inverse();
        let mut worst: f64 = 0.0;
        for k in 0..=72 {
            let q = [0.0, f64::to_radians(k as f64 * 5.0), 0.0, 0.0];
            let model = kin.tip_pose(&q);
            let tracked = base_from_reference * kin.tip_pose(&q) * tip_from_sensor;
            let e = recovery.recover(&q, &model, &tracked).error(r, &q).unwrap();
            worst = worst.max(e.abs());
        }
        let beta = sensor.angle();
        assert!(
            worst <= beta * beta,
            "a {:.2}° tilt moved the rotation by {:.3}°",
            beta.to_degrees(),
            worst.to_degrees()
        );
    }

    #[test]
    fn interpolation_is_linear_and_refuses_outside_the_span() {
        let t = [0, 10, 20];
        let q = Rows::from_rows(2, &[vec![0.0, 1.0], vec![1.0, 1.0], vec![3.0, 0.0]]);
        let mut hint = 0;
        let mut at = |t_ns: i64| {
            let mut out = vec![f64::NAN];
            interpolate(&t, &q, t_ns, &mut hint, &mut out).then_some(out)
        };
        assert_eq!(at(5), Some(vec![0.5, 1.0]));
        assert_eq!(at(15), Some(vec![2.0, 0.5]));
        assert_eq!(at(20), Some(vec![3.0, 0.0]));
        assert_eq!(at(21), None);
        assert_eq!(at(-1), None);
    }
}
