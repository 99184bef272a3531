<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS participant defaults for visirl (FASTRTPS_DEFAULT_PROFILES_FILE, set by ./visirl; Fast DDS 2.14 reads that name).
     Only discovery timing changes: a participant re-announces itself every 250 ms instead of 3 s, so a
     tool that joins a running graph (topic list/echo, bag record) matches in well under a second.
     Transports are not touched; ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST still keeps traffic on this machine. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="visirl_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
