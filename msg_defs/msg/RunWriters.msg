# The writers of one run's own nodes, as the launcher saw them on the live graph at the start
# gate (every node matched, each node name once). The recorder writes only what these writers
# sent and counts every other writer's messages as foreign (attitude-log info shows them); the
# launcher reads its progress and summary from its own controller's writer alone.
#
# header.stamp    when the launcher took the snapshot (ROS time)
std_msgs/Header header
string run_id                      # the run folder's name
string[] topics                    # topic of each writer
string[] nodes                     # node name of each writer
uint8[] gids                       # the writers' GIDs, 16 bytes each (TopicEndpointInfo
                                   # endpoint_gid), in the order of topics and nodes
