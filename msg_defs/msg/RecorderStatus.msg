# Progress of the recorder (attitude_log/recorder_node), published after every flush: what
# is on disk, so a lockstep plant can hold the loop while the log falls behind (flow
# control), and what the recording missed.
#
# header.stamp    the recorder's system time of the flush
std_msgs/Header header

# Every message of the per-sample topics (attitude, reference, torque, controller state,
# plant truth) stamped at or before this time is in complete chunks on disk (OS level):
# a SIGKILL of the recorder from now on loses none of them. Zero until each of those topics
# has been flushed once.
builtin_interfaces/Time durable_stamp

uint64 messages_durable            # messages in complete chunks on disk
uint64 sequence_gaps               # publication sequence numbers missing, over all topics
uint64 messages_lost               # samples the middleware reported lost (message-lost events)
