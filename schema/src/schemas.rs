//! `ros2msg` schema texts: each message's `.msg` definition followed by its
//! dependencies, each after a line of 80 `=` and `MSG: pkg/Type`, as `ros2 bag`
//! writes them.

const TIME: &str = "int32 sec\nuint32 nanosec\n";
const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const POINT: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const VECTOR3: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const POSE: &str = "Point position\nQuaternion orientation\n";
const TRANSFORM: &str = "Vector3 translation\nQuaternion rotation\n";
const TRANSFORM_STAMPED: &str = "std_msgs/Header header\nstring child_frame_id\nTransform transform\n";

const JOINT_STATE: &str =
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n";
const POSE_STAMPED: &str = "std_msgs/Header header\nPose pose\n";
const TF_MESSAGE: &str = "geometry_msgs/TransformStamped[] transforms\n";

const TRACKER_FRAME: &str = include_str!("msg/TrackerFrame.msg");
const SENSOR_POSE: &str = include_str!("msg/SensorPose.msg");
const ENCODER_COUNTS: &str = include_str!("msg/EncoderCounts.msg");
const EVENT: &str = include_str!("msg/Event.msg");

fn with_dependencies(main: &str, deps: &[(&str, &str)]) -> String {
    let mut out = main.to_owned();
    for (name, text) in deps {
        out.push_str(&"=".repeat(80));
        out.push_str("\nMSG: ");
        out.push_str(name);
        out.push('\n');
        out.push_str(text);
    }
    out
}

const DEP_HEADER: (&str, &str) = ("std_msgs/Header", HEADER);
const DEP_TIME: (&str, &str) = ("builtin_interfaces/Time", TIME);
const DEP_POSE: (&str, &str) = ("geometry_msgs/Pose", POSE);
const DEP_POINT: (&str, &str) = ("geometry_msgs/Point", POINT);
const DEP_QUATERNION: (&str, &str) = ("geometry_msgs/Quaternion", QUATERNION);

/// `sensor_msgs/msg/JointState`.
pub fn joint_state() -> String {
    with_dependencies(JOINT_STATE, &[DEP_HEADER, DEP_TIME])
}

/// `geometry_msgs/msg/PoseStamped`.
pub fn pose_stamped() -> String {
    with_dependencies(
        POSE_STAMPED,
        &[DEP_HEADER, DEP_TIME, DEP_POSE, DEP_POINT, DEP_QUATERNION],
    )
}

/// `tf2_msgs/msg/TFMessage`.
pub fn tf_message() -> String {
    with_dependencies(
        TF_MESSAGE,
        &[
            ("geometry_msgs/TransformStamped", TRANSFORM_STAMPED),
            DEP_HEADER,
            DEP_TIME,
            ("geometry_msgs/Transform", TRANSFORM),
            ("geometry_msgs/Vector3", VECTOR3),
            DEP_QUATERNION,
        ],
    )
}

/// `cannula_msgs/msg/EncoderCounts`.
pub fn encoder_counts() -> String {
    with_dependencies(ENCODER_COUNTS, &[DEP_HEADER, DEP_TIME])
}

/// `cannula_msgs/msg/TrackerFrame`.
pub fn tracker_frame() -> String {
    with_dependencies(
        TRACKER_FRAME,
        &[
            DEP_HEADER,
            DEP_TIME,
            ("cannula_msgs/SensorPose", SENSOR_POSE),
            DEP_POSE,
            DEP_POINT,
            DEP_QUATERNION,
        ],
    )
}

/// `cannula_msgs/msg/Event`.
pub fn event() -> String {
    with_dependencies(EVENT, &[DEP_HEADER, DEP_TIME])
}
