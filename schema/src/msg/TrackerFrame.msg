# One frame of an electromagnetic tracker (e.g. NDI Aurora): every sensor's raw
# pose in the tracker (field generator) frame. header.stamp is device time
# (from the frame number); header.frame_id is "tracker".
std_msgs/Header header
# Device frame counter (about 40 Hz on an Aurora).
uint32 frame_number
cannula_msgs/SensorPose[] sensors
