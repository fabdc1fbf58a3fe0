<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings of the eha_control nodes (loaded by nodes/common.py unless
     FASTRTPS_DEFAULT_PROFILES_FILE is already set). Only what ROS QoS cannot express; discovery
     stays rmw_fastrtps' own (ROS_AUTOMATIC_DISCOVERY_RANGE keeps it on loopback), user data goes
     over UDP on loopback (below). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <!-- User data (every /eha topic) over UDP on 127.0.0.1, not over the shared-memory transport
         rmw_fastrtps adds for ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. A node restarted after a
         SIGKILL gets the dead participant's ID, so the same SHM port number; Fast DDS 2.14's recovery
         of the dead port races the new node's opening of it, and the writers then push into a live
         segment of that name while the new node listens on an unlinked one (/proc/<pid>/maps:
         "fastrtps_port60171 (deleted)"): a restarted DOB matched every endpoint yet received no state,
         and the valve stayed at 0 mA (docs/faults.md, "Restarted node"). A dead process's UDP socket
         goes with it. No port given: Fast DDS's well-known user port (7400 + 250 domain + 11 + 2 id). -->
    <participant profile_name="eha_participant" is_default_profile="true">
      <rtps>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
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
