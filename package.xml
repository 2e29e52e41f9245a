<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>starmap_ros</name>
  <version>0.1.0</version>
  <description>Category-agnostic keypoint and viewpoint estimation (StarMap, ECCV 2018) as a ROS 2 perception node
    running the network with ONNX Runtime; the torch training side lives in the training/ subpackage.</description>
  <maintainer email="maintainers@starmap-ros.invalid">starmap_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/starmap.launch.py: launch and launch_ros are not on PyPI (nor in Debian), so the tests stand in for
       them with test/ros/launch_harness.py, which interprets the launch file and starts the node as launch_ros
       would; a ROS install (rosdep) provides the real ones. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Optional at run time: the node uses vision_msgs when it is installed (detections_type: vision_msgs). -->
  <exec_depend>vision_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- onnxruntime and rosbags have no rosdep key in every distro: `pip install .` (setup.py) installs them. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
