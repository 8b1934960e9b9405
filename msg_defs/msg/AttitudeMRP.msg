# One attitude measurement: the only output interface of a plant (simulated or hardware).
#
# header.stamp    measurement time (sim time in lockstep, ROS time otherwise)
# header.frame_id body frame name (default "body"); the attitude is of that frame w.r.t. inertial
std_msgs/Header header

# Modified Rodrigues parameters sigma_BN of the body frame B w.r.t. the inertial frame N
# [dimensionless], sigma = k_hat * tan(phi / 4).
geometry_msgs/Vector3 q

# Sample counter of the source, strictly increasing by one per sample (gaps mean lost samples).
uint64 seq

# True when the source knows this sample is stale (e.g. a hardware link went silent and this
# repeats the last good frame); a controller must not update its states from a stale sample.
bool stale
