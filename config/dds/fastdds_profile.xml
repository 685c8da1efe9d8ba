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

  heartbeatPeriod 100 ms (default 3 s): a reliable writer announces what it has every 100 ms,
  so a lost sample is repaired within about 0.2 s instead of about 3 s; a consensus round
  waiting on a lost message would otherwise stall the whole network for 3 s. Every heartbeat
  to a reader that has not acknowledged everything yet is answered by an ACKNACK: one pair of
  messages per period per writer and reader, each waking a thread at both ends.

  nackSupressionDuration 100 ms (default 0): after a sample goes out, a NACK for it is ignored
  for 100 ms (it is still on its way). Each write restarts the reader proxy's suppression
  timer, and restarting a timer that is not pending wakes the writer's event thread (a futex
  wake and a context switch, once per sample and reader, on the critical path of every
  round: a tenth of a sensor's CPU in the profile with 0). A writer that writes again within
  the duration finds the timer pending and wakes nothing; 10 ms covered the rounds of one
  step, 100 ms also covers the estimates and measurements of consecutive steps (N = 100:
  about 20 steps/s, one write per step). A lost sample waits for a heartbeat anyway.

  Measured (cmdf-launch, N = 100 in 10 processes, 300 steps, alternating runs): 50 ms / 10 ms
  median 17.7 steps/s of 14 runs (16.1-25.5), 100 ms / 100 ms median 23.7 of 7 (12.8-26.4);
  the README (Benchmarks) has the other pairs tried and the cost at the start.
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
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
      <nackResponseDelay>
        <sec>0</sec>
        <nanosec>0</nanosec>
      </nackResponseDelay>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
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
