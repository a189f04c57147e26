//! The `cannula` log format: topic names, ROS 2 message types with their
//! `ros2msg` schemas and CDR encoding, and MCAP writer and reader helpers.
//!
//! Logs are MCAP, profile `ros2`, message encoding `cdr`, schema encoding
//! `ros2msg`, zstd chunks with indexes and a summary. SI units (REP 103).

pub mod messages;
pub mod reader;
pub mod recover;
pub mod schemas;
pub mod writer;

pub use messages::*;
pub use reader::{
    ChannelIdHasher, ChannelMap, DamagedChunk, LogHeader, LogInfo, LogReader, ReadError, ReadReport, TopicInfo,
};
pub use recover::{RecoverError, RecoverReport, recover};
pub use writer::{LogMetadata, LogWriter, Segment as ProtocolSegment, WriteError};

/// Log format version, `MAJOR.MINOR`. Readers refuse another major version.
/// 1.1: each topic in chunks of its own (1.0 logs, one chunk stream, still read).
pub const FORMAT_VERSION: &str = "1.1";
/// The major part of [`FORMAT_VERSION`].
pub const FORMAT_MAJOR: u32 = 1;

/// Name of the metadata record that carries [`LogMetadata`].
pub const METADATA_NAME: &str = "cannula";
/// Name of the attachment that carries the robot file.
pub const ROBOT_ATTACHMENT: &str = "robot.toml";

/// Topic names.
pub mod topics {
    /// `sensor_msgs/msg/JointState`, names `arm{j}/{joint}`: commanded joints.
    pub const JOINTS_COMMANDED: &str = "/cannula/joints/commanded";
    /// `sensor_msgs/msg/JointState`: the joints wanted, when the commands sent
    /// (`JOINTS_COMMANDED`) pre-compensate a calibrated model (`record --calibration`).
    pub const JOINTS_DESIRED: &str = "/cannula/joints/desired";
    /// `sensor_msgs/msg/JointState`: joints from encoders through the static models.
    pub const JOINTS_MEASURED: &str = "/cannula/joints/measured";
    /// `cannula_msgs/msg/EncoderCounts`: raw counts per motor.
    pub const ENCODERS: &str = "/cannula/motors/encoders";
    /// `cannula_msgs/msg/TrackerFrame`: every sensor's raw pose in the tracker frame.
    pub const TRACKER_FRAMES: &str = "/tracker/frames";
    /// `geometry_msgs/msg/PoseStamped`: tip relative to the reference sensor, valid frames only.
    pub const TIP_IN_REFERENCE: &str = "/tracker/tip_in_reference";
    /// `tf2_msgs/msg/TFMessage`: robot base ↔ reference placement, where known.
    pub const TF_STATIC: &str = "/tf_static";
    /// `cannula_msgs/msg/Event`: device gaps and refused commands (bench recordings).
    pub const EVENTS: &str = "/cannula/events";
}

/// Joint-state name of joint `joint` of arm `arm` (1-based): `arm{j}/{joint}`.
pub fn joint_name(arm: usize, joint: &str) -> String {
    format!("arm{arm}/{joint}")
}

/// The library string in the MCAP header: `cannula/<version> mcap-rust/<version>`.
pub fn library_string() -> String {
    format!("cannula/{} mcap-rust/{}", env!("CARGO_PKG_VERSION"), MCAP_VERSION)
}

/// The `mcap` crate version we write with (kept with Cargo.toml's pin).
pub const MCAP_VERSION: &str = "0.26.0";
