<?xml version="1.0"?>
<!-- Tractor-trailer (leader) description, from tractor_trailer.yaml (Table 1), SI units.

     Frames (z up, x forward; link names are plain, the run prefixes them per agent):
       base_link     tractor, origin at P0 (midpoint of the driven wheels) on the ground, x along phi_0
       left/right_wheel_link   driven wheels at P0 +/- b n_0 (left = +y), axle height r
       hitch_link    drawbar, pivots about z at P0 (hitch_joint, angle = phi_1 - phi_0 = -delta)
       trailer_link  trailer, origin at P1 (midpoint of its wheels) on the ground, d = 0.2 m behind
                     the hitch (trailer_joint, fixed): P0 = P1 + d e_1 as in models/tractor_trailer.py
     So world -> base_link = (P0, phi_0) and world -> trailer_link = (x_t1, y_t1, phi_1) of X_t.

     Masses: tractor body m_t0 = 1 at P0c = P0 + l_0 e_0 (l_0 = 0.03), each driven wheel m_w = 0.03,
     trailer m_t1 = 0.35 at P1c = P1 + l_1 e_1 (l_1 = 0): total 1.41 kg.  The model has no trailer
     wheel bodies (they are drawn on trailer_link) and no drawbar mass.  Yaw inertias about the COMs
     are Table 1's I_phi0 = 0.005116 and I_phi1 = 0.043416; roll/pitch split them as a thin plate
     with the aspect ratio of the drawn box (ixx + iyy = izz).  Wheels: uniform disks (r = 0.025,
     0.01 wide, width not in Table 1), whose own inertia the planar model neglects.
     Box sizes, heights and the wheel width are drawing choices (design/NOTES.md). -->
<robot name="tractor_trailer">
  <material name="tractor_grey"><color rgba="0.85 0.85 0.85 1"/></material>
  <material name="trailer_grey"><color rgba="0.55 0.55 0.6 1"/></material>
  <material name="wheel_black"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="drawbar_dark"><color rgba="0.3 0.3 0.3 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0.03 0 0.025" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001437078652" ixy="0" ixz="0" iyy="0.003678921348" iyz="0" izz="0.005116"/>
    </inertial>
    <visual>
      <origin xyz="0.03 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.16 0.1 0.03"/></geometry>
      <material name="tractor_grey"/>
    </visual>
  </link>

  <joint name="left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="left_wheel_link"/>
    <origin xyz="0 0.06 0.025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <link name="left_wheel_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="4.9375e-06" ixy="0" ixz="0" iyy="9.375e-06" iyz="0" izz="4.9375e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.025" length="0.01"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>

  <joint name="right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="right_wheel_link"/>
    <origin xyz="0 -0.06 0.025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <link name="right_wheel_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="4.9375e-06" ixy="0" ixz="0" iyy="9.375e-06" iyz="0" izz="4.9375e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.025" length="0.01"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>

  <joint name="hitch_joint" type="continuous">
    <parent link="base_link"/>
    <child link="hitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="hitch_link">
    <visual>
      <origin xyz="-0.1 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.2 0.008 0.008"/></geometry>
      <material name="drawbar_dark"/>
    </visual>
  </link>

  <joint name="trailer_joint" type="fixed">
    <parent link="hitch_link"/>
    <child link="trailer_link"/>
    <origin xyz="-0.2 0 0" rpy="0 0 0"/>
  </joint>
  <link name="trailer_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.01466756757" ixy="0" ixz="0" iyy="0.02874843243" iyz="0" izz="0.043416"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.14 0.1 0.03"/></geometry>
      <material name="trailer_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.06 0.025" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.025" length="0.01"/></geometry>
      <material name="wheel_black"/>
    </visual>
    <visual>
      <origin xyz="0 -0.06 0.025" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.025" length="0.01"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>
</robot>
