<?xml version="1.0"?>
<!--
  Denso VS-087, kinematics only (no meshes). Frames are all parallel to base_link at q = 0
  (arm upright); x points to the front of the robot.
  Joint origins, ranges and speeds: DENSO vs087_description / moveit joint_limits.yaml.
  Masses and inertias are NOT published: these are estimates (total about 36 kg incl. base),
  each link a solid cylinder between its joint and the next, centre of mass mid-link.
  Efforts are placeholders (not published).
-->
<robot name="vs087">
  <link name="base_link">  <!-- base, estimate -->
    <inertial>
      <origin xyz="0 0 0.09875" rpy="0 0 0"/>
      <mass value="10"/>
      <inertia ixx="0.0527552" ixy="0" ixz="0" iyy="0.0527552" iyz="0" izz="0.0405"/>
    </inertial>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="J1"/>
    <origin xyz="0 0 0.1975" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" velocity="3.142" effort="300"/>
  </joint>
  <link name="J1">  <!-- turret -->
    <inertial>
      <origin xyz="0.015 0 0.09875" rpy="0 0 0"/>
      <mass value="8"/>
      <inertia ixx="0.0388042" ixy="0" ixz="0" iyy="0.0388042" iyz="0" izz="0.0256"/>
    </inertial>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="J1"/>
    <child link="J2"/>
    <origin xyz="0.03 0 0.1975" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.745" upper="2.356" velocity="2.88" effort="300"/>
  </joint>
  <link name="J2">  <!-- upper arm, 0.445 m -->
    <inertial>
      <origin xyz="0 0 0.2225" rpy="0 0 0"/>
      <mass value="7.5"/>
      <inertia ixx="0.132953" ixy="0" ixz="0" iyy="0.132953" iyz="0" izz="0.018375"/>
    </inertial>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="J2"/>
    <child link="J3"/>
    <origin xyz="0 0 0.445" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.374" upper="2.67" velocity="3.456" effort="150"/>
  </joint>
  <link name="J3">  <!-- elbow and forearm root -->
    <inertial>
      <origin xyz="-0.01 0 0.1435" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.0388204" ixy="0" ixz="0" iyy="0.0388204" iyz="0" izz="0.009"/>
    </inertial>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="J3"/>
    <child link="J4"/>
    <origin xyz="-0.02 0 0.287" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.712" upper="4.712" velocity="4.32" effort="50"/>
  </joint>
  <link name="J4">  <!-- forearm -->
    <inertial>
      <origin xyz="0 0 0.0715" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="0.00698725" ixy="0" ixz="0" iyy="0.00698725" iyz="0" izz="0.00375"/>
    </inertial>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="J4"/>
    <child link="J5"/>
    <origin xyz="0 0 0.143" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" velocity="4.32" effort="50"/>
  </joint>
  <link name="J5">  <!-- wrist, J5 axis to flange 0.080 m -->
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.00187125" ixy="0" ixz="0" iyy="0.00187125" iyz="0" izz="0.0018225"/>
    </inertial>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="J5"/>
    <child link="J6"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283" upper="6.283" velocity="6.912" effort="30"/>
  </joint>
  <link name="J6">  <!-- flange rotor; J6 origin is on the flange face -->
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.000103333" ixy="0" ixz="0" iyy="0.000103333" iyz="0" izz="0.00018"/>
    </inertial>
  </link>
  <!-- flange: the J6 origin (the J5->J6 0.080 m already reaches the flange face) -->
  <joint name="flange_joint" type="fixed">
    <parent link="J6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>
</robot>
