<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>intent_decision</name>
  <version>0.3.0</version>
  <description>Integrated intention prediction (spectrum attention net) and decision-making (PPO) for autonomous driving, with ROS 2 nodes.</description>
  <maintainer email="maintainers@users.noreply.github.com">intent_decision maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>

  <!-- Python dependencies with an apt-backed rosdep key (rosdep/python.yaml). The others
       (torch, gymnasium, highway-env, stable-baselines3, rosbags, mcap, tensorboard, onnx,
       onnxruntime, ray) have no apt-backed key (stable-baselines3's and onnxruntime's are -pip
       keys, which rosdep cannot install on Ubuntu 24.04's externally managed Python) and come from pip: requirements-ros.txt, see
       docs/install.md. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-imageio</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
