<?xml version="1.0"?>
<!-- One link, the n = 1 case: a uniform rod of 2 kg and 0.6 m hanging from its joint at q = 0; axes y, links along -z. -->
<robot name="arm-1">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="100" velocity="8"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.3" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.06045" ixy="0" ixz="0" iyy="0.06045" iyz="0" izz="0.0009"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.3" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.6"/></geometry>
    </visual>
  </link>
</robot>
