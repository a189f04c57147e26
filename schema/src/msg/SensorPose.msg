# One tracked sensor in one tracker frame. SI units (m).
uint8 STATUS_OK=1
uint8 STATUS_MISSING=2
uint8 STATUS_OUT_OF_VOLUME=3
# Sensor role: "reference" or "tip" (or another tool name).
string name
# Device port handle.
uint8 port_handle
# One of the STATUS_* constants.
uint8 status
# Pose of the sensor in the tracker frame; identity when not STATUS_OK.
geometry_msgs/Pose pose
# RMS fit error reported by the device, m.
float64 rms_error_m
# Raw device port status bits (0x01 occupied, 0x10 initialized, 0x20 enabled,
# 0x40 out of volume, 0x80 partially in volume).
uint32 port_status
