<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of cmdf_ros (FASTRTPS_DEFAULT_PROFILES_FILE; cmdf-launch sets it unless the
  user did). Only the reliable-protocol timing of writers and readers is changed; participants,
  transports and discovery keep the rmw defaults, so ROS_AUTOMATIC_DISCOVERY_RANGE and
  ROS_DOMAIN_ID work as usual.

  heartbeatPeriod 50 ms (default 3 s): a reliable writer announces what it has every 50 ms, so a
  lost sample is repaired in well under 0.1 s instead of about 3 s; a consensus round waiting on
  a lost message would otherwise stall the whole network for 3 s.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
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
