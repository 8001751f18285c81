<?xml version="1.0"?>
<!--
  Mitsubishi Heavy Industries PA10-7C, 7 dof (S1 S2 S3 E1 E2 W1 W2: roll pitch roll pitch roll
  pitch roll), with a light contact probe on the tool flange. Zero pose: arm straight up along the
  base z axis; every link frame sits on its joint and is parallel to the base frame at q = 0.

  Sources (compiled in shared/notes/pa10.md, section 5 "Recommended table"):
  - Lengths: the PA10-7C ("Variant B") family: base to S2 0.317 m, S2 to E1 0.450 m, E1 to W1
    0.480 m, W1 to flange 0.070 m (INRIA HuMAnS "PA10-7CE", NTUA OpenBionics, Alicante aurobot).
  - Position limits: MHI data as shipped in Choreonoid/OpenHRP.
  - Velocity and effort limits: INRIA HuMAnS (siconos history), single-sourced.
  - Masses and centres of mass: MHI data (NUS page and Choreonoid, which agree), defined on the
    original PA-10 geometry and mapped onto the 7C lengths by keeping each offset from its nearest
    joint (error at most about 2 cm). Moving mass S1..W2: 31.16 kg.
  - INERTIA TENSORS ARE ESTIMATES, NOT PUBLISHED DATA: no consistent per-link tensor of the PA10
    is public. Each link is a solid cylinder about its centre of mass (pa10.md section 3d):
    Ixx = Iyy = m (3 r^2 + L^2) / 12, Izz = m r^2 / 2.
  - Rotor inertias (link side, kg m^2) are not expressible in URDF; coop.pa10.load_pa10 sets
    them as the model's armature.

  Collision shapes: URDF has no capsule element and the parser rejects one, so EVERY <cylinder>
  below stands for a capsule of that radius whose segment has that length (the spherical caps add
  one radius at each end). coop.pa10.load_pa10 turns each into a coal.Capsule; do not load this
  file's collision geometry with another loader and expect capsules. Radii follow pa10.md
  section 4 (Choreonoid primitives); segments run between the joint origins of the 7C geometry.

  The probe (link "probe", frame "tip" at its end) is our addition, not part of the MHI arm: a
  0.10 m aluminium rod with a rounded end, 0.10 kg, whose collision capsule ends exactly at the
  tip frame. It keeps the wrist clear of the surface the tip presses on. Frame "flange" is the
  bare tool flange.
-->
<robot name="pa10_7c">

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.075"/>
      <mass value="3.04"/>
      <inertia ixx="0.0202" ixy="0" ixz="0" iyy="0.0202" iyz="0" izz="0.0201"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.1"/>
      <geometry><cylinder radius="0.115" length="0.03"/></geometry>
    </collision>
  </link>

  <joint name="S1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.200"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0892" upper="3.0892" velocity="1.0" effort="158"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.052"/>
      <mass value="9.78"/>
      <inertia ixx="0.0622" ixy="0" ixz="0" iyy="0.0622" iyz="0" izz="0.0592"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0585"/>
      <geometry><cylinder radius="0.09" length="0.117"/></geometry>
    </collision>
  </link>

  <joint name="S2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.117"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.6406" upper="1.6406" velocity="1.0" effort="158"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.063"/>
      <mass value="8.41"/>
      <inertia ixx="0.0625" ixy="0" ixz="0" iyy="0.0625" iyz="0" izz="0.0151"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.1585"/>
      <geometry><cylinder radius="0.06" length="0.317"/></geometry>
    </collision>
  </link>

  <joint name="S3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.317"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0369" upper="3.0369" velocity="2.0" effort="68"/>
  </joint>

  <!-- CoM 0.089 m below E1, which is 0.133 m above S3 -->
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0.044"/>
      <mass value="3.51"/>
      <inertia ixx="0.0116" ixy="0" ixz="0" iyy="0.0116" iyz="0" izz="0.0063"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0665"/>
      <geometry><cylinder radius="0.06" length="0.133"/></geometry>
    </collision>
  </link>

  <joint name="E1" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.133"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.3911" upper="2.3911" velocity="2.0" effort="68"/>
  </joint>

  <link name="link4">
    <inertial>
      <origin xyz="0 0 0.046"/>
      <mass value="4.31"/>
      <inertia ixx="0.0251" ixy="0" ixz="0" iyy="0.0251" iyz="0" izz="0.0054"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.1425"/>
      <geometry><cylinder radius="0.05" length="0.285"/></geometry>
    </collision>
  </link>

  <joint name="E2" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.285"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.4506" upper="4.4506" velocity="6.283" effort="17"/>
  </joint>

  <!-- CoM 0.165 m below W1, which is 0.195 m above E2 -->
  <link name="link5">
    <inertial>
      <origin xyz="0 0 0.030"/>
      <mass value="3.45"/>
      <inertia ixx="0.0197" ixy="0" ixz="0" iyy="0.0197" iyz="0" izz="0.0035"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0975"/>
      <geometry><cylinder radius="0.05" length="0.195"/></geometry>
    </collision>
  </link>

  <joint name="W1" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.195"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.8798" upper="2.8798" velocity="6.283" effort="17"/>
  </joint>

  <!-- wrist housing: a short capsule along the W1 (y) axis -->
  <link name="link6">
    <inertial>
      <origin xyz="0 0 -0.030"/>
      <mass value="1.46"/>
      <inertia ixx="0.0014" ixy="0" ixz="0" iyy="0.0014" iyz="0" izz="0.0009"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.05"/></geometry>
    </collision>
  </link>

  <!-- W2 sits on W1 in the 7C geometry; the flange is 0.070 m further -->
  <joint name="W2" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0 0 0.000"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.4506" upper="4.4506" velocity="6.283" effort="17"/>
  </joint>

  <link name="link7">
    <inertial>
      <origin xyz="0 0 0.041"/>
      <mass value="0.24"/>
      <inertia ixx="0.00014" ixy="0" ixz="0" iyy="0.00014" iyz="0" izz="0.00019"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0275"/>
      <geometry><cylinder radius="0.035" length="0.015"/></geometry>
    </collision>
  </link>

  <joint name="flange" type="fixed">
    <parent link="link7"/>
    <child link="probe"/>
    <origin xyz="0 0 0.070"/>
  </joint>

  <!-- our contact probe (not MHI data): solid-rod inertia, r 0.01 m, L 0.10 m -->
  <link name="probe">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="0.10"/>
      <inertia ixx="0.000086" ixy="0" ixz="0" iyy="0.000086" iyz="0" izz="0.000005"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.02" length="0.06"/></geometry>
    </collision>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="probe"/>
    <child link="tip"/>
    <origin xyz="0 0 0.10"/>
  </joint>

  <link name="tip"/>

</robot>
