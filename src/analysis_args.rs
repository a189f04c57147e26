//! Flags shared by `errors` and `replay`: how to read a log and register it.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use cannula_analyzer::{Align, JointSource, ReadOptions};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum AlignArg {
    /// Displacements from the unactuated tip (the paper's way).
    Home,
    /// Least-squares SE(3) fit of tracked onto model.
    Rigid,
    /// The log's /tf_static base ↔ reference transform.
    Tf,
    /// No registration.
    None,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum JointsArg {
    Commanded,
    Measured,
    /// The desired joints of a compensated recording (`record --calibration`).
    Desired,
}

#[derive(Debug, clap::Args)]
pub struct AnalysisArgs {
    /// Registration of the tracker's reference frame to the robot base.
    #[arg(long, value_enum, default_value = "home")]
    align: AlignArg,
    /// Joint stream that drives the model.
    #[arg(long, value_enum, default_value = "commanded")]
    joints: JointsArg,
    /// JointState topic, for logs not written by cannula.
    #[arg(long)]
    joints_topic: Option<String>,
    /// PoseStamped topic of the tracked tip, for logs not written by cannula.
    #[arg(long)]
    tip_topic: Option<String>,
    /// The arm (default: the log's, else 1).
    #[arg(long)]
    arm: Option<usize>,
    /// JOINT=NAME: the message's name for a robot joint (insertion, rotation,
    /// proximal, distal). Repeatable.
    #[arg(long = "joint-name", value_name = "JOINT=NAME")]
    joint_names: Vec<String>,
    /// Robot description file (default: the log's attached robot file, else the built-in tool).
    #[arg(long)]
    robot: Option<PathBuf>,
}

impl AnalysisArgs {
    pub fn align(&self) -> Align {
        match self.align {
            AlignArg::Home => Align::Home,
            AlignArg::Rigid => Align::Rigid,
            AlignArg::Tf => Align::Tf,
            AlignArg::None => Align::None,
        }
    }

    pub fn read_options(&self) -> anyhow::Result<ReadOptions> {
        let mut joint_names = BTreeMap::new();
        for spec in &self.joint_names {
            let (joint, name) = spec
                .split_once('=')
                .with_context(|| format!("--joint-name {spec}: expected JOINT=NAME"))?;
            joint_names.insert(joint.trim().to_owned(), name.trim().to_owned());
        }
        let robot = match &self.robot {
            Some(p) => Some(crate::commands::load_robot(Some(p))?),
            None => None,
        };
        Ok(ReadOptions {
            joints: match self.joints {
                JointsArg::Commanded => JointSource::Commanded,
                JointsArg::Measured => JointSource::Measured,
                JointsArg::Desired => JointSource::Desired,
            },
            joints_topic: self.joints_topic.clone(),
            tip_topic: self.tip_topic.clone(),
            arm: self.arm,
            joint_names,
            robot,
            keep_all_arms: false,
            skip_log_times: false,
        })
    }
}
