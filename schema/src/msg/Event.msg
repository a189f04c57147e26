# Something the recorder noticed: a device gap starting or ending, a refused command.
# kind: gap_start, gap_end, refused_command, warning.
std_msgs/Header header
string source
string kind
string text
