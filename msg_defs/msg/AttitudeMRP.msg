# One attitude measurement: the only output interface of a plant (simulated or hardware).
#
# header.stamp    measurement time (sim time in lockstep, ROS time otherwise)
# header.frame_id body frame name (the plant's and hil_bridge's frame_id parameter, default
#                 "body"); the attitude is of that frame w.r.t. inertial
std_msgs/Header header

# Modified Rodrigues parameters sigma_BN of the body frame B w.r.t. the inertial frame N
# [dimensionless], sigma = k_hat * tan(phi / 4).
geometry_msgs/Vector3 q

# Sample counter of the source. The simulated plant counts one per sample, strictly increasing
# (a gap is a lost sample). hil_bridge passes on the device frame's sequence number, which the
# device's HELLO frames take too (one a second in realtime), so there a gap of one can be a
# HELLO; a stale repeat (stale = true) carries the last good sample's seq again.
uint64 seq

# True when the source knows this sample is stale (e.g. a hardware link went silent and this
# repeats the last good frame); a controller must not update its states from a stale sample.
bool stale
