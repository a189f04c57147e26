//! The arms in a replay: each arm's backbone in the 3D view and its joints'
//! plots, of every arm the log's joint messages name.

use super::rerun;
use cannula_model::{Arm, Joint};

use super::send::{LIST_ROWS_PER_CHUNK, send_series, send_series_style, send_strips};
use super::{Part, RrdError, SAMPLES_PER_BEND, backbone_samples, distal_part, err, shown_from_z_m};

/// `world/arm{j}/backbone` (25 Hz) and `plots/joints/arm{j}/*` (every joint
/// sample), of every arm the log's joint messages name.
pub(super) fn log_arms(part: &Part<'_>) -> Result<(), RrdError> {
    let data = part.data;
    let jl = &data.joint_log_t_ns;
    let drawn = backbone_samples(&jl[..jl.len().min(data.all_arms_q.len())]);
    for arm in &data.robot.arms {
        if data.arms_in_log.get(arm.index - 1) == Some(&false) {
            continue; // the log does not say where it is
        }
        // The plots first: they cost little to build, and the file writer,
        // the replay's slowest thread, starts on them while the backbones'
        // kinematics run.
        log_joint_plots(part, arm)?;
        log_backbone(part, arm, &drawn)?;
    }
    Ok(())
}

/// `world/arm{j}/backbone` at the joint samples `drawn`, sent in chunks as
/// they are computed.
fn log_backbone(part: &Part<'_>, arm: &Arm, drawn: &[usize]) -> Result<(), RrdError> {
    let Part {
        rec,
        data,
        window,
        path,
        ..
    } = *part;
    let a = arm.index - 1;
    let entity = format!("world/arm{}/backbone", arm.index);
    if window.statics {
        let [r, g, b] = ARM_COLORS[a % ARM_COLORS.len()];
        rec.log_static(
            entity.as_str(),
            &rerun::LineStrips3D::update_fields()
                .with_radii([0.965f32])
                .with_colors([rerun::Color::from_rgb(r, g, b)]),
        )
        .map_err(|x| err(path)(x.to_string()))?;
    }
    let (jl, jd) = (&data.joint_log_t_ns, &data.joint_t_ns);
    let kin = arm.kinematics();
    // An arm at rest has the same backbone at every drawn sample, and the 3D
    // view shows the latest one: a backbone is sent when its joints change
    // (and at a window's first drawn sample).
    let (mut last, mut strips, mut strip_l, mut strip_d) = (None, Vec::new(), Vec::new(), Vec::new());
    for &i in drawn.iter().filter(|&&i| jl[i] >= window.from_log_ns) {
        let q = data.arm_joints_at(i, a);
        if last == Some(q) {
            continue;
        }
        last = Some(q);
        strips.push(distal_part(
            &kin.backbone(q, SAMPLES_PER_BEND),
            shown_from_z_m(&data.robot),
        ));
        strip_l.push(jl[i]);
        strip_d.push(jd[i]);
        if strips.len() == LIST_ROWS_PER_CHUNK {
            send_strips(rec, &entity, &strip_l, &strip_d, &strips, path, i64::MIN)?;
            (strips, strip_l, strip_d) = (Vec::new(), Vec::new(), Vec::new());
        }
    }
    send_strips(rec, &entity, &strip_l, &strip_d, &strips, path, i64::MIN)
}

/// `plots/joints/arm{j}/{mm,deg}`: one plotted entity per display unit, its
/// joints' series in one row of every joint sample.
fn log_joint_plots(part: &Part<'_>, arm: &Arm) -> Result<(), RrdError> {
    let Part {
        rec,
        data,
        window,
        path,
        ..
    } = *part;
    let (jl, jd) = (&data.joint_log_t_ns, &data.joint_t_ns);
    // This arm's joints in a row of every arm's.
    let first_joint = data.arm_columns(arm.index - 1).start;
    for unit in ["mm", "deg"] {
        let joints: Vec<(usize, &Joint)> = arm
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| j.kind.display_unit() == unit)
            .collect();
        if joints.is_empty() {
            continue;
        }
        let entity = joints_entity(arm.index, unit);
        if window.statics {
            let names: Vec<String> = joints.iter().map(|(_, j)| format!("{}_{unit}", j.name)).collect();
            let colors: Vec<[u8; 3]> = joints
                .iter()
                .map(|&(k, _)| JOINT_COLORS[k % JOINT_COLORS.len()])
                .collect();
            send_series_style(rec, &entity, &names, &colors, path)?;
        }
        let values: Vec<Vec<f64>> = joints
            .iter()
            .map(|&(k, joint)| {
                let at = first_joint + k;
                data.all_arms_q
                    .iter()
                    .map(|all| joint.kind.to_display(all[at]))
                    .collect()
            })
            .collect();
        let values: Vec<&[f64]> = values.iter().map(Vec::as_slice).collect();
        send_series(rec, &entity, jl, jd, &values, path, window.from_log_ns)?;
    }
    Ok(())
}

/// The plotted entity of arm `arm`'s joints shown in `unit` (`mm`, `deg`).
pub(super) fn joints_entity(arm: usize, unit: &str) -> String {
    format!("plots/joints/arm{arm}/{unit}")
}

const ARM_COLORS: [[u8; 3]; 3] = [[240, 180, 60], [90, 170, 240], [150, 220, 120]];
/// The joints' lines, by the joint's place in its arm.
const JOINT_COLORS: [[u8; 3]; 4] = [[240, 180, 60], [90, 170, 240], [150, 220, 120], [220, 120, 220]];
