<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings of the eha_control nodes (loaded by nodes/common.py unless
     FASTRTPS_DEFAULT_PROFILES_FILE is already set). Only what ROS QoS cannot express; transports
     and discovery stay rmw_fastrtps' own (ROS_AUTOMATIC_DISCOVERY_RANGE keeps them on loopback). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="eha_writer" is_default_profile="true">
      <times>
        <!-- Reliable writers announce what they sent every 0.1 s (Fast DDS default: 3 s), so a
             sample a starved reader missed is repaired within ~0.1 s, not seconds later - or never,
             when the writer exits first (docs/performance.md "Fast DDS profile": a run's last seconds were missing). -->
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
        <!-- Fast DDS's default 0 re-arms a per-reader timer, waking the writer's event thread, on
             every sample (~3 wakes per message with 3 readers, measured); while the window runs a
             reader's repair request for a just-sent sample waits for the next heartbeat instead. -->
        <nackSupressionDuration><sec>0</sec><nanosec>100000000</nanosec></nackSupressionDuration>
      </times>
    </data_writer>
  </profiles>
</dds>
