<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of cmdf_ros (FASTRTPS_DEFAULT_PROFILES_FILE; cmdf-launch sets it unless the
  user did). Only timing is changed: the reliable protocol of writers and readers, and the
  participants' discovery announcements; transports, peers and locators keep the rmw defaults,
  so ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_DOMAIN_ID work as usual.

  Discovery: a participant announces itself 10 times 50 ms apart when it starts (default 5
  times 100 ms) and then every second (default 3 s). A participant that misses the first
  announcements of another (seen in about one of four ten-process starts) then finds it within
  about a second instead of 3-4 s, so the start barrier opens sooner; the cost is one small
  announcement per participant and second.

  heartbeatPeriod 50 ms (default 3 s): a reliable writer announces what it has every 50 ms, so a
  lost sample is repaired in well under 0.1 s instead of about 3 s; a consensus round waiting on
  a lost message would otherwise stall the whole network for 3 s.

  nackSupressionDuration 10 ms (default 0): after a sample goes out, a NACK for it is ignored
  for 10 ms (it is still on its way). With 0, every write to every reliable reader restarts
  the reader proxy's suppression timer, which wakes the writer's event thread once per sample
  and reader (a futex wake and a context switch on the critical path of every round, about a
  tenth of a sensor's CPU in the profile); with 10 ms the timer is still pending for the next
  rounds and the write does not wake anything. A lost sample waits for a heartbeat (50 ms)
  anyway, so repair is at most 10 ms later.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="cmdf_ros_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>1</sec>
            <nanosec>0</nanosec>
          </leaseAnnouncement>
          <initialAnnouncements>
            <count>10</count>
            <period>
              <sec>0</sec>
              <nanosec>50000000</nanosec>
            </period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="cmdf_ros_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
      <nackResponseDelay>
        <sec>0</sec>
        <nanosec>0</nanosec>
      </nackResponseDelay>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>10000000</nanosec>
      </nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="cmdf_ros_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay>
        <sec>0</sec>
        <nanosec>0</nanosec>
      </heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
