<?xml version="1.0"?>
<!--
  UFACTORY xArm Lite 6: kinematic chain only (no meshes, no inertias).
  Joint origins (parent -> child fixed transform, rpy = Rz(yaw) Ry(pitch) Rx(roll)) and joint
  limits are the published values of xarm_ros2 (xarm_description lite6 default kinematics and
  the unlimited-joint URDF limits); every joint rotates about its local z axis.
  link_eef is the tool flange: its z axis is the joint 6 axis and points away from the arm.
  Units: metres, radians, N m, rad/s.
-->
<robot name="lite6">
  <link name="link_base"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="link3"/>
  <link name="link4"/>
  <link name="link5"/>
  <link name="link6"/>
  <link name="link_eef"/>

  <joint name="joint1" type="revolute">
    <parent link="link_base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.2435" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="50.0" velocity="3.14"/>
  </joint>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 -1.5707963267948966 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.61799" upper="2.61799" effort="50.0" velocity="3.14"/>
  </joint>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.2002 0 0" rpy="-3.141592653589793 0 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.061087" upper="5.235988" effort="32.0" velocity="3.14"/>
  </joint>

  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.087 -0.22761 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="32.0" velocity="3.14"/>
  </joint>

  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.1642" upper="2.1642" effort="32.0" velocity="3.14"/>
  </joint>

  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0.0625 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="20.0" velocity="3.14"/>
  </joint>

  <joint name="joint_eef" type="fixed">
    <parent link="link6"/>
    <child link="link_eef"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
