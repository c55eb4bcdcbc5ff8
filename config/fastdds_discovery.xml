<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant defaults for the soft_arm stack (soft-arm-launch sets
     FASTRTPS_DEFAULT_PROFILES_FILE to this file unless it is set already).
     Faster discovery of processes started together: 20 initial announcements 50 ms apart
     (default 5 x 100 ms), then one every 1 s (default 3 s).
     Local means local: the builtin transports (UDPv4 on every interface + shared memory)
     are replaced by one UDPv4 transport whitelisted to 127.0.0.1, so every receiving
     socket binds 127.0.0.1 (check: ss -ulpn). Shared memory is left out on purpose: under
     load it lost far more states at the recorder than loopback UDP, at the same loop
     latency (README, "DDS stays on this host", for the figures and the command). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>soft_arm_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="soft_arm_discovery" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>soft_arm_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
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
