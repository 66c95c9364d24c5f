<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS profile of every D-MARL process (ros.FASTDDS_PROFILE_FILE): a reliable writer announces what it
     holds every 50 ms instead of Fast DDS's default 3 s. A reader acknowledges, and asks for what it missed, only
     after a heartbeat, so with 3 s a node that exits waited up to 3 s for its last messages to be acknowledged,
     and a reader that lost a sample held the newer ones back that long (across hosts, 11 of 45 map exchanges timed
     out on test map 0 with the default heartbeat, none with 50 ms). QoS still comes from the nodes' code. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="dmarl_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
