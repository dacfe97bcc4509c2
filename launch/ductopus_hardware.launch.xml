<?xml version="1.0"?>
<!--
  ductopus_ros on the real vehicle: OptiTrack Motive streams NatNet to mocap_ingest, the flight
  board (STM32) is reached over MAVLink 2 by mavlink_bridge, the pilot's RC receiver arrives from
  the board as rc/joy and teleop turns it into attitude setpoints (paper Sec. VI-B: the reference is
  given by remote control). Same nodes and parameter files as ductopus_sim.launch.xml, no sim.

    ros2 launch ductopus_ros ductopus_hardware.launch.xml motive_address:=192.168.1.10 local_interface:=192.168.1.20 board:=/dev/ttyACM0
    ros2 launch ductopus_ros ductopus_hardware.launch.xml board:=udpin:0.0.0.0:14550 bridge_params:=/etc/ductopus/mavlink_bridge_signed.yaml

  Before the first flight: identified vehicle parameters in config/ductopus.yaml (`identify`), the
  rigid body named as `rigid_body_name` in Motive (its up axis in config/mocap_ingest.yaml,
  `up_axis`), and a board firmware that implements what the
  docs/real-vehicle.md lists (actuator targets, magnet commands with ACK,
  SERVO_OUTPUT_RAW, the actuator watchdog, magnets kept on link loss).
-->
<launch>
  <arg name="namespace" default="" description="vehicle namespace, e.g. /ductopus1"/>
  <arg name="motive_address" default="127.0.0.1" description="host running OptiTrack Motive"/>
  <arg name="local_interface" default="127.0.0.1" description="our interface address towards Motive"/>
  <arg name="natnet_transport" default="unicast" description="unicast (connect + keep-alive) or multicast"/>
  <arg name="natnet_command_port" default="1510" description="Motive command port"/>
  <arg name="rigid_body_name" default="ductopus" description="Motive rigid-body name of the vehicle"/>
  <arg name="board" default="/dev/ttyACM0" description="pymavlink connection of the flight board (serial device, udpin:..., tcp:...)"/>
  <arg name="baud" default="921600" description="serial baud rate"/>
  <arg name="bridge_params" default="$(find-pkg-share ductopus_ros)/config/mavlink_bridge.yaml"
       description="mavlink_bridge parameter file: copy it to set link.signing_key_file / link.require_signing, the ESC and servo maps, the magnet channels"/>
  <arg name="controller_type" default="ladrc" description="ladrc (paper) or pid (baseline)"/>
  <arg name="teleop" default="true" description="attitude setpoints from the RC receiver (rc/joy) via teleop"/>
  <arg name="record" default="true" description="record every topic with bag_record"/>
  <arg name="bag" default="ductopus_flight_bag" description="bag directory written by bag_record"/>
  <let name="config" value="$(find-pkg-share ductopus_ros)/config"/>

  <node pkg="ductopus_ros" exec="mocap_ingest" name="mocap_ingest" namespace="$(var namespace)" output="screen">
    <param from="$(var config)/mocap_ingest.yaml"/>
    <param name="source" value="natnet"/>
    <param name="natnet.server_address" value="$(var motive_address)"/>
    <param name="natnet.command_port" value="$(var natnet_command_port)"/>
    <param name="natnet.transport" value="$(var natnet_transport)"/>
    <param name="natnet.local_interface" value="$(var local_interface)"/>
    <param name="natnet.rigid_body_name" value="$(var rigid_body_name)"/>
  </node>

  <node pkg="ductopus_ros" exec="attitude_controller" name="attitude_controller" namespace="$(var namespace)" output="screen">
    <param from="$(var config)/ductopus.yaml"/>
    <param from="$(var config)/attitude_controller.yaml"/>
    <param name="controller_type" value="$(var controller_type)"/>
  </node>

  <node pkg="ductopus_ros" exec="actuator_allocator" name="actuator_allocator" namespace="$(var namespace)" output="screen">
    <param from="$(var config)/ductopus.yaml"/>
    <param from="$(var config)/actuator_allocator.yaml"/>
  </node>

  <node pkg="ductopus_ros" exec="slot_manager" name="slot_manager" namespace="$(var namespace)" output="screen">
    <param from="$(var config)/ductopus.yaml"/>
    <param from="$(var config)/slot_manager.yaml"/>
  </node>

  <node pkg="ductopus_ros" exec="mavlink_bridge" name="mavlink_bridge" namespace="$(var namespace)" output="screen">
    <param from="$(var bridge_params)"/>
    <param name="link.connection" value="$(var board)"/>
    <param name="link.baud" value="$(var baud)"/>
  </node>

  <node pkg="ductopus_ros" exec="teleop" name="teleop" namespace="$(var namespace)" output="screen" if="$(var teleop)">
    <param from="$(var config)/teleop.yaml"/>
    <!-- the board's RC receiver, forwarded by mavlink_bridge -->
    <remap from="joy" to="rc/joy"/>
  </node>

  <node pkg="ductopus_ros" exec="bag_record" name="bag_record" namespace="$(var namespace)" output="screen"
        args="-a -o $(var bag)" if="$(var record)"/>
</launch>
