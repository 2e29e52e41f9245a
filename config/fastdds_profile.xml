<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for starmap_ros (and anything else that moves camera images on one host).

  Fast DDS's default shared-memory segment is 512 KiB, smaller than one 640x480 rgb8 image (900 KiB), so by
  default images between processes go over fragmented UDP on loopback, where a best-effort (sensor-data)
  subscriber loses most frames. This profile gives the SHM transport a 16 MiB segment (a dozen full-HD
  frames in flight) and the UDPv4 transport 4 MiB socket buffers (for other hosts and for readers that
  cannot use SHM), and turns the built-in transports off so these two are the only ones.

  Use it by pointing both variables at this file in every process (node, camera driver, tools):
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/share/starmap_ros/config/fastdds_profile.xml
    export FASTDDS_DEFAULT_PROFILES_FILE=$FASTRTPS_DEFAULT_PROFILES_FILE
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>starmap_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>starmap_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="starmap_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>starmap_shm</transport_id>
        <transport_id>starmap_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
