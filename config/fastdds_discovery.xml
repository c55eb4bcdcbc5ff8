<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant defaults for the soft_arm stack (soft-arm-launch sets
     FASTRTPS_DEFAULT_PROFILES_FILE to this file unless it is set already).
     Faster discovery of processes started together: 20 initial announcements 50 ms apart
     (default 5 x 100 ms), then one every 1 s (default 3 s). Measured: the controller and
     the trajectory saw the recorder after 1.4-1.5 s instead of 1.3-5.3 s. The transports
     and the LOCALHOST discovery range stay as rmw_fastrtps sets them. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="soft_arm_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>20</count>
            <period><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
