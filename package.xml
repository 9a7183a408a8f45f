<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uav_tracking</name>
  <version>0.1.0</version>
  <description>Observation-driven MPC for coordinated standoff tracking of a ground target by a team of fixed-wing UAVs (Sun et al.), with an LVFG baseline, an in-process simulator and a decentralized rclpy system.</description>
  <maintainer email="uav-tracking@example.org">uav_tracking developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every dependency by its rosdep key (rosdistro's rosdep/*.yaml); test/test_package_deps.py
       checks that every module the package and its tests import is declared here. Keys marked
       "pip convention" have no rosdistro entry yet (they follow its python3-<name>-pip naming):
       `rosdep install` needs a local rosdep source for them, or pip install -r requirements.txt. -->
  <!-- The planner kernel, uav_tracking/core/_kernel.pyx, is a Cython extension setup.py builds
       (with the C compiler every ROS build environment has). -->
  <build_depend>cython3</build_depend>
  <build_depend>python3-dev</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>          <!-- pip convention -->
  <exec_depend>python3-zstandard-pip</exec_depend>     <!-- pip convention -->
  <exec_depend>python3-distributed-pip</exec_depend>   <!-- pip convention -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
