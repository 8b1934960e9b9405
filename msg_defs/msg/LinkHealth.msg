# Health of a hardware-in-the-loop link (published by hil_bridge, logged by the recorder).
#
# header.stamp    time this report was made
std_msgs/Header header

uint64 frames_in                   # valid frames received from the device
uint64 frames_out                  # frames sent to the device
uint64 crc_failures                # frames dropped for a bad CRC
uint64 auth_failures               # frames dropped for a bad authentication tag
uint64 replays                     # frames dropped for a repeated or old sequence number
uint64 malformed                   # frames dropped for a bad length, version or type
uint64 gaps                        # missing device sequence numbers
float64 rtt_ms                     # latest round-trip time [ms] (NaN when unknown)
uint64 torque_unmatched            # TorqueCommands not sent: their seq and stamp answer no
                                   # sample the bridge published (another stack, a stray publisher)
bool stale                         # true while the device is silent beyond its timeout
