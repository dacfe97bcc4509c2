<?xml version="1.0"?>
<!--
  ductopus_ros in simulation: the same node graph as on the vehicle, with `sim` standing in for the
  vehicle, its payloads, the OptiTrack system (NatNet on loopback) and the flight board (MAVLink over
  UDP on loopback). On a full ROS 2 Jazzy install:

    ros2 launch ductopus_ros ductopus_sim.launch.xml
    ros2 launch ductopus_ros ductopus_sim.launch.xml namespace:=/ductopus1 natnet_command_port:=1610 natnet_data_port:=1611 mavlink_port:=14561
    ros2 run ductopus_ros scenario_runner paper_flight          # then fly the paper's experiment

  Parameter files come from the package's share/ductopus_ros/config (the vehicle file to the nodes
  that model the vehicle, each node's own file to it); the few values set here wire the nodes
  together (ports, the board link) and are what differs from the hardware launch.
-->
<launch>
  <arg name="namespace" default="" description="vehicle namespace, e.g. /ductopus1 (one graph per vehicle)"/>
  <arg name="natnet_command_port" default="1510" description="NatNet command port of the emulated Motive"/>
  <arg name="natnet_data_port" default="1511" description="NatNet data port of the emulated Motive"/>
  <arg name="mavlink_port" default="14560" description="UDP port of the flight-board stand-in"/>
  <arg name="controller_type" default="ladrc" description="ladrc (paper) or pid (baseline)"/>
  <arg name="record" default="true" description="record every topic with bag_record"/>
  <arg name="bag" default="ductopus_sim_bag" description="bag directory written by bag_record"/>
  <let name="config" value="$(find-pkg-share ductopus_ros)/config"/>

  <node pkg="ductopus_ros" exec="sim" name="sim" namespace="$(var namespace)" output="screen">
    <param from="$(var config)/ductopus.yaml"/>
    <param from="$(var config)/sim.yaml"/>
    <param name="board.mode" value="mavlink"/>
    <param name="board.connection" value="udpin:127.0.0.1:$(var mavlink_port)"/>
    <param name="natnet.enabled" value="true"/>
    <param name="natnet.bind_address" value="127.0.0.1"/>
    <param name="natnet.command_port" value="$(var natnet_command_port)"/>
    <param name="natnet.data_port" value="$(var natnet_data_port)"/>
    <param name="publish_state" value="false"/>
    <!-- the sim's own ROS pose stream must not collide with mocap_ingest's mocap/pose -->
    <remap from="mocap/pose" to="sim/mocap/pose"/>
  </node>

  <node pkg="ductopus_ros" exec="mocap_ingest" name="mocap_ingest" namespace="$(var namespace)" output="screen">
    <param from="$(var config)/mocap_ingest.yaml"/>
    <param name="source" value="natnet"/>
    <param name="natnet.server_address" value="127.0.0.1"/>
    <param name="natnet.command_port" value="$(var natnet_command_port)"/>
    <param name="natnet.transport" value="unicast"/>
    <param name="natnet.local_interface" value="127.0.0.1"/>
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
    <param from="$(var config)/mavlink_bridge.yaml"/>
    <param name="link.connection" value="udpout:127.0.0.1:$(var mavlink_port)"/>
  </node>

  <node pkg="ductopus_ros" exec="bag_record" name="bag_record" namespace="$(var namespace)" output="screen"
        args="-a -o $(var bag)" if="$(var record)"/>
</launch>
