<!-- crowd: an open plaza with many people crossing between a mast-mounted sensor and the
     subject region (FreeMotion-like multi-person occlusion), a few lamp posts, trees and a
     kiosk, and a slowly patrolling robot carrying a second sensor (ego-motion).
     Conventions: simlidar/scene.py. -->
<mujoco model="crowd">
  <compiler angle="degree"/>
  <option timestep="0.005"/>
  <asset>
    <material name="paving" rgba="0.6 0.58 0.55 1"/>
    <material name="stone" rgba="0.7 0.7 0.68 1"/>
    <material name="metal" rgba="0.45 0.45 0.5 1"/>
    <material name="bark" rgba="0.35 0.25 0.15 1"/>
    <material name="foliage" rgba="0.2 0.5 0.2 1"/>
    <material name="plaster" rgba="0.85 0.8 0.7 1"/>
    <material name="plastic" rgba="0.9 0.9 0.9 1"/>
  </asset>
  <custom>
    <numeric name="path_robot" data="0.5  -8 -15 0   8 -15 0"/>
    <numeric name="person_01" data="1.3  -12 -3   12 -3"/>
    <numeric name="person_02" data="1.1  12 -5   -12 -5"/>
    <numeric name="person_03" data="1.5  -12 -7   12 -6"/>
    <numeric name="person_04" data="0.9  10 -1.8   -10 -2.2"/>
    <numeric name="person_05" data="1.2  -9 -10   9 2"/>
    <numeric name="person_06" data="1.4  9 -10   -9 2"/>
    <numeric name="person_07" data="1.0  -3 -11   -1 6   -6 10"/>
    <numeric name="person_08" data="1.2  4 9   2 -11"/>
    <numeric name="person_09" data="1.6  -12 3   12 3.5"/>
    <numeric name="person_10" data="0.8  6 -8.5   -6 -8.5"/>
    <numeric name="person_11" data="1.3  -12 -4   -2 -4   -2 -9   8 -9"/>
    <numeric name="person_12" data="1.1  12 6   -12 5"/>
  </custom>
  <worldbody>
    <light pos="0 0 30" dir="0 0 -1" directional="true"/>
    <geom name="ground_plaza" type="plane" size="40 40 0.1" material="paving"/>
    <geom name="clutter_fountain" type="cylinder" pos="-8 8 0.4" size="2 0.4" material="stone"/>
    <geom name="building_kiosk" type="box" pos="10 10 1.5" size="2 1.5 1.5" material="plaster"/>
    <geom name="building_kiosk_roof" type="box" pos="10 10 3.1" size="2.4 1.9 0.1" material="metal"/>
    <geom name="pole_lamp_1" type="cylinder" pos="-6 -6 2.5" size="0.07 2.5" material="metal"/>
    <geom name="pole_lamp_2" type="cylinder" pos="6 -6 2.5" size="0.07 2.5" material="metal"/>
    <geom name="pole_bollard_1" type="capsule" pos="-2 -12 0.45" size="0.1 0.35" material="metal"/>
    <geom name="pole_bollard_2" type="capsule" pos="2 -12 0.45" size="0.1 0.35" material="metal"/>
    <geom name="vegetation_tree_1_trunk" type="cylinder" pos="-14 -2 1.5" size="0.2 1.5" material="bark"/>
    <geom name="vegetation_tree_1_crown" type="sphere" pos="-14 -2 4" size="1.8" material="foliage"/>
    <geom name="vegetation_tree_2_trunk" type="cylinder" pos="14 -2 1.5" size="0.2 1.5" material="bark"/>
    <geom name="vegetation_tree_2_crown" type="ellipsoid" pos="14 -2 4.2" size="1.6 1.6 2.2" material="foliage"/>
    <geom name="clutter_bench_1" type="box" pos="0 12 0.45" size="1.5 0.3 0.05" material="stone"/>
    <body name="robot" mocap="true" pos="-8 -15 0">
      <geom name="clutter_robot_base" type="box" pos="0 0 0.3" size="0.4 0.3 0.2" material="plastic"/>
      <geom name="clutter_robot_mast" type="cylinder" pos="0 0 0.9" size="0.04 0.4" material="metal"/>
      <site name="lidar_robot" pos="0.05 0 1.35" euler="0 0 90"/>
    </body>
    <site name="lidar_mast" pos="0 -12 2.5" euler="0 0 90"/>
    <site name="subject_region" type="box" pos="0 0 0" size="1.5 1.5 0.01" rgba="0 1 0 0.2"/>
  </worldbody>
</mujoco>
