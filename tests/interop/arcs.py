"""What the Python writers of foreign logs share: the ROS 2 message
definitions they register with mcap-ros2-support, and an independent forward
kinematics of the three-arm tool (constant-curvature arcs composed as
homogeneous transforms, not POE)."""
import numpy as np

JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
POSE_STAMPED = """std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
"""

# The three-arm tool (m, rad): arms 1 and 2.
W0, LS, LP, LPD, LD, LT = 2.3e-3, 330e-3, 5.6e-3, 8.8e-3, 5.6e-3, 3.8e-3


def arm_angle(arm):
    """φ_j of arm `arm` (1-based)."""
    return np.radians(60.0) + (arm - 1) * 2 * np.pi / 3


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def tr(x, y, z):
    m = np.eye(4)
    m[:3, 3] = [x, y, z]
    return m


def arc(l, th, toward):
    """Constant-curvature arc bending toward `toward` (angle about z from local x)."""
    if abs(th) < 1e-12:
        u, z = 0.0, l
    else:
        u, z = l / th * (1 - np.cos(th)), l / th * np.sin(th)
    c, s = np.cos(th), np.sin(th)
    planar = np.array([[c, 0, s, u], [0, 1, 0, 0], [-s, 0, c, z], [0, 0, 0, 1.0]])
    return rz(toward) @ planar @ rz(-toward)


def tip(phi, ins, rot, prox, dist):
    """base_from_tip of the arm at angle `phi`; at home its axes are the base's."""
    t = tr(W0 * np.cos(phi), W0 * np.sin(phi), LS + ins) @ rz(phi + rot)
    t = t @ arc(LP, prox, np.pi / 2) @ tr(0, 0, LPD) @ arc(LD, dist, -np.pi / 2) @ tr(0, 0, LT)
    return t @ rz(-phi)


def quat(m):
    """(x, y, z, w) of a rotation matrix (the top-left 3×3 of `m`)."""
    w = np.sqrt(max(1e-12, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    return np.array([(m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w), w])
