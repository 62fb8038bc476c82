<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for GVDepth on one machine: a 32 MB shared-memory segment for 0.5-2 MB images and depth
  maps, UDP on the loopback interface only (discovery never leaves the machine), and 0.5 s announcements.
  Without it, reliable messages of that size stall 100-400 ms with the default transports.
  Use: export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/params/fastdds.xml ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>gvdepth_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>gvdepth_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="gvdepth_local" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>gvdepth_shm</transport_id>
        <transport_id>gvdepth_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseDuration>
            <sec>5</sec>
          </leaseDuration>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
          <initialAnnouncements>
            <count>5</count>
            <period>
              <sec>0</sec>
              <nanosec>100000000</nanosec>
            </period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
