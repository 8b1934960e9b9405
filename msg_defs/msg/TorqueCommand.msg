# Control torque answering one attitude sample.
#
# header.stamp    the stamp of the AttitudeMRP sample this command answers (not the send time)
std_msgs/Header header

# seq of the AttitudeMRP sample this command answers.
uint64 seq

# Commanded torque tau_B [N*m], body frame, after any saturation.
geometry_msgs/Vector3 torque

# True when at least one axis was clipped by the controller's torque limit.
bool saturated

# True when the controller did not update its states for this sample (input rejected or
# stale) and repeats its last good command.
bool held
