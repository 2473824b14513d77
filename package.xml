<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>joint_observer</name>
  <version>0.1.0</version>
  <description>
    Joint position and velocity estimation from noisy encoders (finite differences,
    Luenberger and steady-state Kalman observers) and observer-based state feedback,
    with a simulated joint, an offline bag replay and analysis CLI.
  </description>
  <maintainer email="joint-observer@example.org">joint_observer developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 interfaces and client library used by joint_observer/nodes -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- launch/*.launch.py (ros2 launch joint_observer demo.launch.py) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python libraries: Debian/Ubuntu packages -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- compiles the identification's filter loop (optional at run time: Python fallback) -->
  <exec_depend>python3-numba</exec_depend>

  <!-- Bag libraries: on PyPI only, so the rosdep keys are the pip ones
       (ros/rosdistro rosdep/python.yaml). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <!-- Optional, for a fleet of bags on a dask cluster (joint-observer replay|tune DIR with
       the scheduler option): dask and distributed from pip, as rosdep has no key for them;
       without them every other command, and a fleet on local processes, runs as before. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
