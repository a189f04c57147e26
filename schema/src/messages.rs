//! ROS 2 message types, with fields in `.msg` order so that serde's CDR
//! encoding matches what ROS 2 writes. The custom types are in `msg/*.msg`.

use serde::{Deserialize, Serialize};

/// Trait of every message we write: its ROS 2 type name and schema text.
pub trait RosMessage: Serialize + for<'de> Deserialize<'de> {
    /// `pkg/msg/Type`.
    const TYPE_NAME: &'static str;
    /// The `ros2msg` schema: the `.msg` text and its dependencies, as `ros2 bag` writes it.
    fn schema() -> String;
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch (or any origin); negative times floor.
    pub fn from_nanos(ns: i64) -> Time {
        let sec = ns.div_euclid(1_000_000_000);
        let nanosec = ns.rem_euclid(1_000_000_000) as u32;
        Time {
            sec: sec.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
            nanosec,
        }
    }

    /// Nanoseconds.
    pub fn as_nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`. SI: m for prismatic joints, rad for revolute.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// `geometry_msgs/msg/Point`, m.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` is the parent.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `cannula_msgs/msg/EncoderCounts`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EncoderCounts {
    pub header: Header,
    pub name: Vec<String>,
    pub counts: Vec<i64>,
}

/// `cannula_msgs/msg/Event`: a gap in a device's stream starting or ending, a
/// refused command. `header.stamp` is when it happened.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub header: Header,
    /// `tracker`, `encoders` or `commands`.
    pub source: String,
    /// One of the `event_kind` constants.
    pub kind: String,
    pub text: String,
}

/// Values of [`Event::kind`].
pub mod event_kind {
    pub const GAP_START: &str = "gap_start";
    pub const GAP_END: &str = "gap_end";
    pub const REFUSED_COMMAND: &str = "refused_command";
    pub const WARNING: &str = "warning";
    /// A command faster than its joint's maximum speed began to be slewed.
    pub const SLEWED: &str = "slewed";
    /// Datagrams dropped (bad or missing MAC, `seq` not rising): how many, from whom.
    pub const DROPPED_DATAGRAMS: &str = "dropped_datagrams";
    /// No valid datagram for a while: the last setpoints are held.
    pub const COMMANDS_HELD: &str = "commands_held";
}

/// Status of one sensor in a tracker frame (`cannula_msgs/msg/SensorPose` constants).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorStatus {
    Ok = 1,
    Missing = 2,
    OutOfVolume = 3,
}

impl SensorStatus {
    /// From the wire value; unknown values read as missing.
    pub fn from_u8(v: u8) -> SensorStatus {
        match v {
            1 => SensorStatus::Ok,
            3 => SensorStatus::OutOfVolume,
            _ => SensorStatus::Missing,
        }
    }
}

/// `cannula_msgs/msg/SensorPose`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SensorPose {
    pub name: String,
    pub port_handle: u8,
    /// [`SensorStatus`] as u8.
    pub status: u8,
    /// Tracker frame, m.
    pub pose: Pose,
    pub rms_error_m: f64,
    pub port_status: u32,
}

/// `cannula_msgs/msg/TrackerFrame`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackerFrame {
    pub header: Header,
    pub frame_number: u32,
    pub sensors: Vec<SensorPose>,
}

use crate::schemas;

macro_rules! ros_message {
    ($t:ty, $name:literal, $schema:path) => {
        impl RosMessage for $t {
            const TYPE_NAME: &'static str = $name;
            fn schema() -> String {
                $schema()
            }
        }
    };
}

ros_message!(JointState, "sensor_msgs/msg/JointState", schemas::joint_state);
ros_message!(PoseStamped, "geometry_msgs/msg/PoseStamped", schemas::pose_stamped);
ros_message!(TfMessage, "tf2_msgs/msg/TFMessage", schemas::tf_message);
ros_message!(EncoderCounts, "cannula_msgs/msg/EncoderCounts", schemas::encoder_counts);
ros_message!(TrackerFrame, "cannula_msgs/msg/TrackerFrame", schemas::tracker_frame);
ros_message!(Event, "cannula_msgs/msg/Event", schemas::event);

/// The 4-byte CDR encapsulation header: little-endian plain CDR.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Errors of CDR encoding and decoding.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CdrError {
    #[error("message of {len} bytes is shorter than the 4-byte CDR header")]
    TooShort { len: usize },
    #[error("unsupported CDR encapsulation {kind:02x}{options:02x} (expected 0001 little-endian or 0000 big-endian)")]
    Encapsulation { kind: u8, options: u8 },
    #[error("CDR: {0}")]
    Cdr(#[from] cdr_encoding::Error),
    #[error("a sequence claims {claimed} elements but only {remaining} bytes remain")]
    LengthTooLarge { claimed: u64, remaining: usize },
    #[error("the message ends inside a field at byte {at}")]
    Truncated { at: usize },
    #[error("{extra} bytes are left after the message: it was written with another definition of the type")]
    Trailing { extra: usize },
}

/// Encodes a message: the CDR header, then little-endian CDR.
pub fn encode<T: RosMessage>(message: &T) -> Result<Vec<u8>, CdrError> {
    // One buffer: the serializer aligns by the bytes it wrote itself, so the
    // header before them does not shift the body's alignment.
    let mut out = Vec::with_capacity(256);
    out.extend_from_slice(&CDR_LE_HEADER);
    cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut out, message)?;
    Ok(out)
}

/// Encodes messages whose header frame id and name list stay the same for a
/// whole recording (its JointStates and EncoderCounts): those parts are
/// encoded once, by [`RepeatedNamesEncoder::with_names`], and copied; only
/// the stamp and the numbers are written per message, and the names are not
/// compared each time (a recording's twelve names, 150,000 times, were 7 % of
/// `record`). The bytes equal [`encode`]'s; the tests hold them equal.
#[derive(Debug, Clone)]
pub struct RepeatedNamesEncoder {
    /// The body from the frame id to the end of the names (offset 8 on), padded to 4.
    fixed: Vec<u8>,
}

impl RepeatedNamesEncoder {
    /// An encoder for messages with `frame_id` and `names`.
    pub fn with_names(frame_id: &str, names: &[String]) -> Result<RepeatedNamesEncoder, CdrError> {
        let probe = EncoderCounts {
            header: Header {
                stamp: Time::default(),
                frame_id: frame_id.to_owned(),
            },
            name: names.to_vec(),
            counts: Vec::new(),
        };
        let bytes = encode(&probe)?;
        // Header (4), stamp (8), then the fixed part, then one empty count (4).
        Ok(RepeatedNamesEncoder {
            fixed: bytes[12..bytes.len() - 4].to_vec(),
        })
    }

    /// A `sensor_msgs/msg/JointState`.
    pub fn joint_state_of(&self, stamp: Time, position: &[f64], velocity: &[f64], effort: &[f64]) -> Vec<u8> {
        let n = position.len() + velocity.len() + effort.len();
        let mut out = start_with(&self.fixed, stamp, 32 + 8 * n);
        for seq in [position, velocity, effort] {
            put_f64_seq(&mut out, seq);
        }
        out
    }

    /// A `cannula_msgs/msg/EncoderCounts`.
    pub fn encoder_counts_of(&self, stamp: Time, counts: &[i64]) -> Vec<u8> {
        let mut out = start_with(&self.fixed, stamp, 16 + 8 * counts.len());
        put_counts(&mut out, counts);
        out
    }
}

/// The CDR header, the stamp and the fixed part.
fn start_with(fixed: &[u8], stamp: Time, capacity: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(12 + fixed.len() + capacity);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&stamp.sec.to_le_bytes());
    out.extend_from_slice(&stamp.nanosec.to_le_bytes());
    out.extend_from_slice(fixed);
    out
}

fn put_counts(out: &mut Vec<u8>, counts: &[i64]) {
    put_len(out, counts.len());
    if !counts.is_empty() {
        align_body(out, 8);
        for c in counts {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
}

/// Pads to `n` bytes, counted from the CDR body (after the 4-byte header).
fn align_body(out: &mut Vec<u8>, n: usize) {
    let body = out.len() - 4;
    out.resize(4 + body.div_ceil(n) * n, 0);
}

fn put_len(out: &mut Vec<u8>, n: usize) {
    align_body(out, 4);
    out.extend_from_slice(&(n as u32).to_le_bytes());
}

fn put_f64_seq(out: &mut Vec<u8>, v: &[f64]) {
    put_len(out, v.len());
    if !v.is_empty() {
        align_body(out, 8);
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// Decodes a message written with either byte order.
pub fn decode<T: RosMessage>(data: &[u8]) -> Result<T, CdrError> {
    decode_counted(data).map(|(v, _)| v)
}

/// Decodes a message and says how many body bytes it used.
fn decode_counted<T: RosMessage>(data: &[u8]) -> Result<(T, usize), CdrError> {
    if data.len() < 4 {
        return Err(CdrError::TooShort { len: data.len() });
    }
    let body = &data[4..];
    Ok(match (data[0], data[1]) {
        (0x00, 0x01) => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)?,
        (0x00, 0x00) => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body)?,
        (kind, options) => return Err(CdrError::Encapsulation { kind, options }),
    })
}

/// The parts of a `sensor_msgs/msg/JointState` that analysis needs, read
/// without allocating for the names: the stamp, the names as they are encoded
/// (so a reader compares them with the last message's bytes and decodes them
/// only when they change) and the positions.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPositions<'a> {
    pub stamp: Time,
    /// The name sequence's bytes as encoded (its count and every string).
    pub names_cdr: &'a [u8],
    /// The positions as encoded, eight bytes each; read with
    /// [`JointPositions::position`] (no allocation per message).
    positions_cdr: &'a [u8],
    big_endian: bool,
}

impl JointPositions<'_> {
    /// The number of positions.
    pub fn len(&self) -> usize {
        self.positions_cdr.len() / 8
    }

    /// No positions.
    pub fn is_empty(&self) -> bool {
        self.positions_cdr.is_empty()
    }

    /// Position `i`, if there is one.
    pub fn position(&self, i: usize) -> Option<f64> {
        let b: [u8; 8] = self.positions_cdr.get(i * 8..i * 8 + 8)?.try_into().ok()?;
        Some(if self.big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        })
    }

    /// All positions.
    pub fn positions(&self) -> Vec<f64> {
        (0..self.len()).filter_map(|i| self.position(i)).collect()
    }
}

/// A cursor over a CDR body that aligns each primitive to its size.
struct CdrCursor<'a> {
    body: &'a [u8],
    at: usize,
    big_endian: bool,
}

impl<'a> CdrCursor<'a> {
    fn align(&mut self, n: usize) {
        self.at = self.at.div_ceil(n) * n;
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.body.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated { at: self.at + 4 });
        };
        let bytes = &self.body[self.at..end];
        self.at = end;
        Ok(bytes)
    }

    fn u32(&mut self) -> Result<u32, CdrError> {
        self.align(4);
        let b: [u8; 4] = self
            .take(4)?
            .try_into()
            .map_err(|_| CdrError::Truncated { at: self.at })?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    /// A sequence length, checked against what is left (each element ≥ `min_size` bytes).
    fn count(&mut self, min_size: usize) -> Result<usize, CdrError> {
        let n = self.u32()? as usize;
        let remaining = self.body.len().saturating_sub(self.at);
        if n.saturating_mul(min_size) > remaining {
            return Err(CdrError::LengthTooLarge {
                claimed: n as u64,
                remaining,
            });
        }
        Ok(n)
    }

    /// A string, skipped.
    fn skip_string(&mut self) -> Result<(), CdrError> {
        let n = self.count(1)?;
        self.take(n).map(|_| ())
    }
}

/// A cursor after a message's `std_msgs/Header` (its frame id skipped), and
/// the header's stamp, in either byte order.
fn after_header(data: &[u8]) -> Result<(CdrCursor<'_>, Time), CdrError> {
    if data.len() < 4 {
        return Err(CdrError::TooShort { len: data.len() });
    }
    let big_endian = match (data[0], data[1]) {
        (0x00, 0x01) => false,
        (0x00, 0x00) => true,
        (kind, options) => return Err(CdrError::Encapsulation { kind, options }),
    };
    let mut c = CdrCursor {
        body: &data[4..],
        at: 0,
        big_endian,
    };
    let sec = c.u32()? as i32;
    let nanosec = c.u32()?;
    c.skip_string()?; // frame_id
    Ok((c, Time { sec, nanosec }))
}

/// Decodes the stamp, the encoded names and the positions of a JointState
/// message, in either byte order. The tests hold it equal to the full serde
/// decode.
pub fn decode_joint_positions(data: &[u8]) -> Result<JointPositions<'_>, CdrError> {
    decode_joint_positions_after(data, &[]).map(|(js, _)| js)
}

/// [`decode_joint_positions`], the names not walked string by string when
/// their bytes are `names` (the last message's `names_cdr`, as nearly every
/// message of a stream has): the same result, without twelve strings' worth
/// of length checks per message; and whether they were `names` (so that the
/// caller need not compare them again).
pub fn decode_joint_positions_after<'a>(data: &'a [u8], names: &[u8]) -> Result<(JointPositions<'a>, bool), CdrError> {
    let (mut c, stamp) = after_header(data)?;
    let big_endian = c.big_endian;
    c.align(4);
    let names_start = c.at;
    // The sequence starts 4-aligned whatever came before it, so equal bytes
    // there are the same strings with the same padding between them.
    let same_names = !names.is_empty() && c.body.get(names_start..).is_some_and(|rest| rest.starts_with(names));
    if same_names {
        c.at += names.len();
    } else {
        let count = c.count(4)?;
        for _ in 0..count {
            c.skip_string()?;
        }
    }
    let names_cdr = &c.body[names_start..c.at];
    let n = c.count(8)?;
    let positions_cdr = if n > 0 {
        c.align(8);
        c.take(n * 8)?
    } else {
        &[]
    };
    Ok((
        JointPositions {
            stamp,
            names_cdr,
            positions_cdr,
            big_endian,
        },
        same_names,
    ))
}

/// Decodes a `geometry_msgs/msg/PoseStamped`'s stamp and pose, in either
/// byte order, without its frame id (no allocation). The tests hold it
/// equal to the full serde decode.
pub fn decode_pose_stamped(data: &[u8]) -> Result<(Time, Pose), CdrError> {
    let (mut c, stamp) = after_header(data)?;
    let big_endian = c.big_endian;
    c.align(8);
    let mut v = [0.0; 7];
    for x in &mut v {
        let b: [u8; 8] = c.take(8)?.try_into().map_err(|_| CdrError::Truncated { at: c.at })?;
        *x = if big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        };
    }
    let pose = Pose {
        position: Point {
            x: v[0],
            y: v[1],
            z: v[2],
        },
        orientation: Quaternion {
            x: v[3],
            y: v[4],
            z: v[5],
            w: v[6],
        },
    };
    Ok((stamp, pose))
}

/// Decodes `data` as the type its channel's schema names, when that is one of
/// ours: `None` for other types, else whether the bytes fit the type. A
/// schema that does not match its messages shows up here, per channel.
pub fn check_decodes(schema_name: &str, data: &[u8]) -> Option<Result<(), CdrError>> {
    fn whole<T: RosMessage>(data: &[u8]) -> Result<(), CdrError> {
        let (_, used) = decode_counted::<T>(data)?;
        // Up to 3 bytes of alignment padding may follow; more is another layout.
        let extra = data.len().saturating_sub(4 + used);
        if extra > 3 {
            Err(CdrError::Trailing { extra })
        } else {
            Ok(())
        }
    }
    Some(match schema_name {
        n if n == JointState::TYPE_NAME => whole::<JointState>(data),
        n if n == PoseStamped::TYPE_NAME => whole::<PoseStamped>(data),
        n if n == TfMessage::TYPE_NAME => whole::<TfMessage>(data),
        n if n == EncoderCounts::TYPE_NAME => whole::<EncoderCounts>(data),
        n if n == TrackerFrame::TYPE_NAME => whole::<TrackerFrame>(data),
        n if n == Event::TYPE_NAME => whole::<Event>(data),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// JointState bytes laid out by hand from the CDR rules (4-byte lengths with
    /// the NUL, 8-byte alignment of f64 from the start of the body).
    #[test]
    fn joint_state_bytes_follow_the_cdr_rules() {
        let m = JointState {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "a".into(),
            },
            name: vec!["j".into()],
            position: vec![1.5],
            velocity: vec![],
            effort: vec![],
        };
        let bytes = encode(&m).unwrap();
        let mut want: Vec<u8> = vec![0, 1, 0, 0];
        want.extend(1i32.to_le_bytes());
        want.extend(2u32.to_le_bytes());
        want.extend(2u32.to_le_bytes()); // "a\0"
        want.extend(b"a\0");
        want.extend([0, 0]); // pad to 4
        want.extend(1u32.to_le_bytes()); // one name
        want.extend(2u32.to_le_bytes());
        want.extend(b"j\0");
        want.extend([0, 0]);
        want.extend(1u32.to_le_bytes()); // one position, at body offset 28..32
        want.extend(1.5f64.to_le_bytes()); // offset 32 is 8-aligned: no padding
        want.extend(0u32.to_le_bytes());
        want.extend(0u32.to_le_bytes());
        assert_eq!(bytes, want);
        let back: JointState = decode(&bytes).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn joint_positions_match_the_full_decode_in_both_byte_orders() {
        // Names of every length modulo 4 (the padding), frame ids too, and
        // sequences of zero to five positions.
        let names = ["a", "bc", "def", "ghij", "arm1/insertion", ""];
        for k in 0..names.len() {
            for n in 0..6usize {
                let m = JointState {
                    header: Header {
                        stamp: Time {
                            sec: 3 + k as i32,
                            nanosec: 4 + n as u32,
                        },
                        frame_id: names[(k + 1) % names.len()].into(),
                    },
                    name: names[..k].iter().map(|s| s.to_string()).collect(),
                    position: (0..n).map(|i| i as f64 * -1.25 + 0.5).collect(),
                    velocity: vec![1.0; n % 2],
                    ..Default::default()
                };
                let le = encode(&m).unwrap();
                let mut be = vec![0x00, 0x00, 0x00, 0x00];
                be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&m).unwrap());
                for bytes in [le, be] {
                    // The serde decode of the whole message is the reference.
                    let full: JointState = decode(&bytes).unwrap();
                    let lite = decode_joint_positions(&bytes).unwrap();
                    assert_eq!(
                        (lite.stamp, &lite.positions()),
                        (full.header.stamp, &full.position),
                        "{k} {n}"
                    );
                    assert!(lite.names_cdr.len() >= 4 + 4 * k, "{k}");
                    // Other names, other bytes.
                    let mut other = m.clone();
                    other.name = vec!["zz".into(); k + 1];
                    let other_bytes = encode(&other).unwrap();
                    assert_ne!(decode_joint_positions(&other_bytes).unwrap().names_cdr, lite.names_cdr);
                    // Given the names' bytes (its own, or another message's),
                    // the same decode.
                    assert_eq!(
                        decode_joint_positions_after(&bytes, lite.names_cdr).unwrap(),
                        (lite.clone(), true)
                    );
                    let others = decode_joint_positions(&other_bytes).unwrap();
                    assert_eq!(
                        decode_joint_positions_after(&bytes, others.names_cdr).unwrap(),
                        (lite.clone(), false)
                    );
                    assert_eq!(
                        decode_joint_positions_after(&other_bytes, lite.names_cdr).unwrap(),
                        (others, false)
                    );
                    assert!(!decode_joint_positions_after(&bytes, &[]).unwrap().1, "no names given");
                }
                // Cut anywhere: an error or (cut in the fields it does not
                // read) the right positions, never a panic or a wrong answer.
                let bytes = encode(&m).unwrap();
                let names = decode_joint_positions(&bytes).unwrap().names_cdr.to_vec();
                for cut in 0..bytes.len() {
                    // Given its names or not, the same answer.
                    let given = decode_joint_positions_after(&bytes[..cut], &names);
                    let r = decode_joint_positions(&bytes[..cut]);
                    assert_eq!(given.is_ok(), r.is_ok(), "cut at {cut}");
                    let right = match &r {
                        Err(_) => true,
                        Ok(l) => l.positions() == m.position,
                    };
                    assert!(right, "cut at {cut}: {r:?}");
                }
            }
        }
    }

    #[test]
    fn pose_stamped_matches_the_full_decode_in_both_byte_orders() {
        // Frame ids of every length modulo 8 (the padding before the f64s).
        for k in 0..17usize {
            let m = PoseStamped {
                header: Header {
                    stamp: Time {
                        sec: 1_767_225_600 + k as i32,
                        nanosec: 999_999_999 - k as u32,
                    },
                    frame_id: "r".repeat(k),
                },
                pose: Pose {
                    position: Point {
                        x: 0.1 * k as f64,
                        y: -2.5e-3,
                        z: 1e300,
                    },
                    orientation: Quaternion {
                        x: 0.5,
                        y: -0.5,
                        z: 0.5,
                        w: f64::MIN_POSITIVE,
                    },
                },
            };
            let le = encode(&m).unwrap();
            let mut be = vec![0x00, 0x00, 0x00, 0x00];
            be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&m).unwrap());
            for bytes in [le, be] {
                let full: PoseStamped = decode(&bytes).unwrap();
                assert_eq!(
                    decode_pose_stamped(&bytes).unwrap(),
                    (full.header.stamp, full.pose),
                    "{k}"
                );
                for cut in 0..bytes.len() {
                    match decode_pose_stamped(&bytes[..cut]) {
                        Err(_) => {}
                        Ok(got) => assert_eq!(got, (m.header.stamp, m.pose), "cut at {cut}"),
                    }
                }
            }
        }
        assert!(decode_pose_stamped(&[0, 7, 0, 0, 1, 2, 3]).is_err());
    }

    #[test]
    fn repeated_names_encoder_writes_the_bytes_of_the_serde_encoder() {
        let names = ["a", "bc", "def", "ghij", "arm1/insertion"];
        // Names and frame ids of every length modulo 4, and sequences of 0
        // to 3 values.
        for k in 0..24usize {
            let name: Vec<String> = names[..k % 6].iter().map(|s| s.to_string()).collect();
            let frame_id = names[k % 5];
            let stamp = Time {
                sec: 1_767_225_600 + k as i32,
                nanosec: 7 * k as u32,
            };
            let v = |n: usize| -> Vec<f64> { (0..n).map(|i| i as f64 * 0.25 - k as f64).collect() };
            let js = JointState {
                header: Header {
                    stamp,
                    frame_id: frame_id.into(),
                },
                name: name.clone(),
                position: v(k % 4),
                velocity: v(k % 3),
                effort: v(k % 2),
            };
            let ec = EncoderCounts {
                header: js.header.clone(),
                name: name.clone(),
                counts: (0..k % 4).map(|i| i as i64 * -1000 + k as i64).collect(),
            };
            let enc = RepeatedNamesEncoder::with_names(frame_id, &name).unwrap();
            let js_bytes = enc.joint_state_of(stamp, &js.position, &js.velocity, &js.effort);
            assert_eq!(js_bytes, encode(&js).unwrap(), "JointState {k}");
            assert_eq!(
                enc.encoder_counts_of(stamp, &ec.counts),
                encode(&ec).unwrap(),
                "EncoderCounts {k}"
            );
        }
    }

    #[test]
    fn truncated_and_garbage_messages_are_errors() {
        let m = TrackerFrame {
            frame_number: 7,
            sensors: vec![SensorPose::default(); 2],
            ..Default::default()
        };
        let bytes = encode(&m).unwrap();
        for cut in 0..bytes.len() {
            assert!(decode::<TrackerFrame>(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        assert!(decode::<JointState>(&[0, 7, 0, 0, 1, 2, 3]).is_err());
    }
}
