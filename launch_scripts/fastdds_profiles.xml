<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings the launcher gives every node of a run (FASTRTPS_DEFAULT_PROFILES_FILE,
  unless the environment already names a profiles file).

  heartbeatPeriod: a reliable writer announces what it has every 3 s by default, and a reader
  that missed a sample (a shared-memory or UDP buffer that overflowed under load) holds every
  later sample of that writer until the repair, which waits for that heartbeat. Seen: the
  recorder got no /attitude for 1.3 s of a loaded lockstep run while the controller did, and
  a SIGKILL then lost messages 1.96 s old. At 0.1 s a repair fits the log's 1 s promise.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="attitude_stack_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
