<?xml version="1.0"?>
<!--
  The 3-DOF spherical wrist of the paper's section 5 (Fig. 1).

  Axes: joint 1 about z of the base, joint 2 about x of link 1, joint 3 about
  z of link 2; all three intersect at the wrist centre. Hence
  z1 . z2 = 0, z2 . z3 = 0 and z1 . z3 = cos(q2), so that
  T = [[1, 0, 0], [0, 1, 0], [cos q2, 0, 1]] exactly.

  Rotor data: J_i = 1e-3 kg m^2, N = 1 (direct drive), as in the paper; the
  gear ratios are the transmissions below, the rotor inertias are in
  robots/rotors.toml [wrist3].

  Link masses and inertias: the paper gives none. These are ASSUMED, chosen
  to be plausible for a small wrist of aluminium links (0.6, 0.4 and 0.25 kg,
  centres of mass off the axes so that gravity and coupling act on every
  joint). The observer never uses them; only the simulated plant does.
-->
<robot name="wrist3">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="1.0"/>
      <inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
      <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
    </visual>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0.02 0 0.06"/>
      <mass value="0.6"/>
      <inertia ixx="8e-4" ixy="0" ixz="1e-5" iyy="9e-4" iyz="0" izz="4e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06"/>
      <geometry><cylinder radius="0.035" length="0.12"/></geometry>
      <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
    </visual>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.01 0.03 0.0"/>
      <mass value="0.4"/>
      <inertia ixx="3e-4" ixy="2e-5" ixz="0" iyy="2.5e-4" iyz="0" izz="3.5e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.1"/></geometry>
      <material name="orange"><color rgba="0.9 0.6 0.2 1"/></material>
    </visual>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.01 0 0.05"/>
      <mass value="0.25"/>
      <inertia ixx="2e-4" ixy="0" ixz="0" iyy="2e-4" iyz="0" izz="6e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.025" length="0.1"/></geometry>
      <material name="green"><color rgba="0.3 0.7 0.3 1"/></material>
    </visual>
  </link>
  <link name="flange"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="5" velocity="2"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.12"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="5" velocity="2"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="5" velocity="2"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="link3"/>
    <child link="flange"/>
    <origin xyz="0 0 0.1"/>
  </joint>

  <transmission name="joint1_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint1"/>
    <actuator name="motor1"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint2_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint2"/>
    <actuator name="motor2"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint3_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint3"/>
    <actuator name="motor3"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
</robot>
