<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant defaults for the soft_arm stack (soft-arm-launch and the launch file
     set FASTRTPS_DEFAULT_PROFILES_FILE to this file unless it is set already, and with it
     ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT: soft_arm_control/bringup/description.py
     dds_env).
     Faster discovery of processes started together: 20 initial announcements 50 ms apart
     (default 5 x 100 ms), then one every 1 s (default 3 s).
     Local means local: every socket binds 127.0.0.1 (check: ss -uanp;
     test/test_dds_loopback.py). This profile is the whole of "localhost only":
     * one UDPv4 transport whitelisted to 127.0.0.1 and one shared-memory transport (no
       network socket: same-host data, as before 2026-12-18) replace the builtin ones (UDPv4
       on every interface + shared memory). Without shared memory the real-time planar
       circle answered 52 % of its states in time instead of 94 % (docs/reliability.md);
     * discovery (metatraffic) and user data listen on unicast 127.0.0.1 only: giving a
       unicast metatraffic locator means no multicast locator is made;
     * the participants find each other through the initial peers 127.0.0.1, on the ports of
       participant ids 0..31 (maxInitialPeersRange, as rmw_fastrtps's LOCALHOST range).
     It must not be combined with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: for that range
     rmw_fastrtps (Jazzy) appends its own shared-memory transport and a UDPv4 transport
     without an allowlist to these transports, and that one opens send sockets on 0.0.0.0 and
     on the host's address (docs/reliability.md, "DDS stays on this host"). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>soft_arm_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>soft_arm_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="soft_arm_discovery" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>soft_arm_shm</transport_id>
        <transport_id>soft_arm_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>20</count>
            <period><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
        </discovery_config>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
