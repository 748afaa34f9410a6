<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tensegrity_denkf</name>
  <version>0.1.0</version>
  <description>ROS 2 state estimator for a pneumatic tensegrity arm: a differentiable ensemble Kalman filter on learned ONNX modules (the node `denkf`, its params files, the shipped models and bags).</description>
  <maintainer email="maintainers@tensegrity-denkf.invalid">tensegrity-denkf maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- The messages of its topics and services, for the tools that read them. -->
  <exec_depend>tensegrity_denkf_msgs</exec_depend>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>
