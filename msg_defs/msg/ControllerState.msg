# Telemetry of the velocity-free adaptive controller, one message per attitude sample.
#
# header.stamp    the stamp of the attitude sample this state belongs to
std_msgs/Header header
uint64 seq                         # seq of that attitude sample

geometry_msgs/Vector3 e            # attitude tracking error e = q_d - q [dimensionless MRP]
geometry_msgs/Vector3 e_f          # filtered velocity-error signal e_f = -k e + p [dimensionless]
geometry_msgs/Vector3 p            # dirty-derivative filter state p [dimensionless]
geometry_msgs/Vector3 torque       # commanded torque tau_B [N*m], body frame

# Inertia estimate theta_hat [kg*m^2], order J11 J22 J33 J12 J13 J23 (as in the paper).
float64[6] theta_hat

# Counters of inputs rejected since start (non-finite, out of range or non-advancing stamps);
# a rejected input leaves every controller state untouched.
uint64 n_rejected_attitude
uint64 n_rejected_reference
uint64 n_rejected_stamp
uint64 n_stale                     # attitude samples marked stale by their source
uint64 n_steps                     # accepted samples since start

# Status of this step: STATUS_* below.
uint8 status
uint8 STATUS_OK = 0
uint8 STATUS_INITIALIZED = 1       # first accepted sample: filter and estimate initialized
uint8 STATUS_HELD = 2              # input rejected or stale: states held, last command repeated
uint8 STATUS_NO_REFERENCE = 3      # no reference received yet: zero torque
uint8 STATUS_RESTARTED = 4         # first sample after a gap > max_step_s: filter restarted (p = k e)
string status_text                 # human-readable reason for HELD / NO_REFERENCE
