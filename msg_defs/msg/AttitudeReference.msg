# Desired attitude q_d(t) with its first three time derivatives, all expressed as MRPs of the
# desired frame D w.r.t. the inertial frame N. The controller needs all four (eqs. 26-30).
#
# header.stamp    the time t at which q_d and its derivatives are evaluated
# header.frame_id the frame the desired attitude is given against: the reference node's
#                 frame_id parameter, default "inertial" (N)
std_msgs/Header header

geometry_msgs/Vector3 q_d          # MRP [dimensionless]
geometry_msgs/Vector3 q_d_dot      # first derivative [1/s]
geometry_msgs/Vector3 q_d_ddot     # second derivative [1/s^2]
geometry_msgs/Vector3 q_d_dddot    # third derivative [1/s^3]

# Name of the trajectory generating this reference ("paper", "hold", "slew", "spin").
string trajectory
