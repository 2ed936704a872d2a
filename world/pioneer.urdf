<?xml version="1.0"?>
<!-- A Pioneer 2DX-class differential base for world/pioneer_world.py (PyBullet).

     base_link's origin is the drive axle's midpoint at the wheels' centre height (0.0975 m
     above the floor when standing): x forward, y left, z up (REP 103). The outer size is
     0.44 m long x 0.38 m wide (the top plate, over the wheels) x 0.22 m tall; 9.0 kg in all.
     Drive wheels: 0.195 m diameter, 0.047 m wide, track 0.33 m (their joint axes +y: a
     positive joint velocity drives forward); each touches the floor as a sphere of its radius. A rear caster: a sphere fixed under the tail
     (the world gives it almost no friction, so it slides as a swivel caster rolls).
     The red marker disk (0.12 m diameter) lies on the top plate right over the axle's
     midpoint, 0.222 m above the floor (0.1245 m over base_link): pioneer_world.py draws it as a
     flat mesh that follows the base (a URDF cylinder's top is shaded by its rim's normals).
     Body and wheels are grey and black so that the only red thing in the world is the marker.

     Inertias: solid boxes and cylinders of the masses given. -->
<robot name="pioneer2dx">
  <material name="body"><color rgba="0.40 0.40 0.42 1"/></material>
  <material name="plate"><color rgba="0.24 0.24 0.25 1"/></material>
  <material name="tyre"><color rgba="0.05 0.05 0.05 1"/></material>
  <material name="caster"><color rgba="0.45 0.45 0.45 1"/></material>

  <link name="base_link">
    <inertial>
      <!-- 7.6 kg: the chassis (box 0.44 x 0.26 x 0.17, centre 0.04 m behind the axle). -->
      <origin xyz="-0.04 0 0.0275" rpy="0 0 0"/>
      <mass value="7.6"/>
      <inertia ixx="0.0611" ixy="0" ixz="0" iyy="0.1409" iyz="0" izz="0.1654"/>
    </inertial>
    <!-- The chassis between the wheels: from 0.04 m to 0.21 m above the floor. -->
    <visual>
      <origin xyz="-0.04 0 0.0275" rpy="0 0 0"/>
      <geometry><box size="0.44 0.26 0.17"/></geometry>
      <material name="body"/>
    </visual>
    <collision>
      <origin xyz="-0.04 0 0.0275" rpy="0 0 0"/>
      <geometry><box size="0.44 0.26 0.17"/></geometry>
    </collision>
    <!-- The top plate over chassis and wheels: 0.21 m to 0.22 m above the floor. -->
    <visual>
      <origin xyz="-0.04 0 0.1175" rpy="0 0 0"/>
      <geometry><box size="0.44 0.38 0.01"/></geometry>
      <material name="plate"/>
    </visual>
    <collision>
      <origin xyz="-0.04 0 0.1175" rpy="0 0 0"/>
      <geometry><box size="0.44 0.38 0.01"/></geometry>
    </collision>
  </link>

  <link name="left_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00154" ixy="0" ixz="0" iyy="0.00154" iyz="0" izz="0.00285"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0975" length="0.047"/></geometry>
      <material name="tyre"/>
    </visual>
    <!-- A hub mark so that a turning wheel is seen turning. -->
    <visual>
      <origin xyz="0.05 0.024 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.015" length="0.002"/></geometry>
      <material name="caster"/>
    </visual>
    <collision>
      <!-- A sphere of the wheel's radius: one contact right under the axle (a cylinder's
           touches at its rims, one or the other, and the track would wander by its width). -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.0975"/></geometry>
    </collision>
  </link>
  <joint name="left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.165 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="right_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00154" ixy="0" ixz="0" iyy="0.00154" iyz="0" izz="0.00285"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0975" length="0.047"/></geometry>
      <material name="tyre"/>
    </visual>
    <visual>
      <origin xyz="0.05 -0.024 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.015" length="0.002"/></geometry>
      <material name="caster"/>
    </visual>
    <collision>
      <!-- A sphere of the wheel's radius: one contact right under the axle (a cylinder's
           touches at its rims, one or the other, and the track would wander by its width). -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.0975"/></geometry>
    </collision>
  </link>
  <joint name="right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.165 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- The rear caster: a 0.04 m sphere under the tail, touching the floor. -->
  <link name="caster">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000128" ixy="0" ixz="0" iyy="0.000128" iyz="0" izz="0.000128"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="caster"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster"/>
    <origin xyz="-0.20 0 -0.0575" rpy="0 0 0"/>
  </joint>
</robot>
