# Raw motor encoder counts, one per motor. header.stamp is the encoder board's
# time where it has one.
std_msgs/Header header
# Motor names, e.g. "arm1/insertion".
string[] name
# Counts since power-up (both edges of both channels).
int64[] counts
