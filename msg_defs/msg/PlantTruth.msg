# Full state of the simulated plant, for logs and evaluation ONLY: a controller must never
# subscribe to this topic (it carries the angular velocity the controller must not see).
#
# header.stamp    simulation time of this state
std_msgs/Header header
uint64 seq                         # seq of the AttitudeMRP sample published at this time

geometry_msgs/Vector3 q            # true MRP sigma_BN [dimensionless] (no noise, no shadow switch)
geometry_msgs/Vector3 omega        # angular velocity omega_BN_B [rad/s], body frame
geometry_msgs/Vector3 torque_applied   # torque applied over the last period [N*m], body frame
                                       # (after saturation, without disturbance)
geometry_msgs/Vector3 torque_disturbance  # disturbance torque at this time [N*m], body frame

uint64 n_rejected_torque           # torque commands rejected (malformed or non-finite) since start
uint64 n_rejected_unmatched        # torque commands rejected since start because their seq and
                                   # stamp answer no sample this plant published (another
                                   # stack's controller, a stray publisher)
