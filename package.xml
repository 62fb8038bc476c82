<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gvdepth</name>
  <version>0.1.0</version>
  <description>GVDepth: zero-shot metric monocular depth for ground vehicles by probabilistic fusion of the object-size and ground-contact cues, as a ROS 2 node with bag replay, scoring and calibration tools.</description>
  <maintainer email="dev@gvdepth.local">GVDepth developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <!-- launch/gvdepth.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <!-- Ray (ray==2.61.0 from pip, as requirements.txt and setup.py's extra "fleet"): only the fleet tools
       (replay/evaluate/calibrate with workers or a cluster address) need it; set GVDEPTH_FLEET=1 for rosdep. -->
  <exec_depend condition="$GVDEPTH_FLEET == 1">python3-ray-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
