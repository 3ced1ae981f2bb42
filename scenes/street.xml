<!-- street: a road (x along it) between two sidewalks and building facades, parked cars,
     lamp poles and trees; a car drives past on the road between the tripod sensor (south
     sidewalk) and the subject region (north sidewalk); pedestrians walk the sidewalks and
     one crosses the road. Conventions (names, paths, sites): see simlidar/scene.py. -->
<mujoco model="street">
  <compiler angle="degree"/>
  <option timestep="0.005"/>
  <asset>
    <material name="asphalt" rgba="0.25 0.25 0.27 1"/>
    <material name="concrete" rgba="0.65 0.65 0.62 1"/>
    <material name="brick" rgba="0.6 0.32 0.25 1"/>
    <material name="plaster" rgba="0.85 0.82 0.74 1"/>
    <material name="glass" rgba="0.5 0.65 0.75 1"/>
    <material name="car_paint" rgba="0.7 0.1 0.1 1"/>
    <material name="car_paint_blue" rgba="0.15 0.25 0.6 1"/>
    <material name="rubber" rgba="0.05 0.05 0.05 1"/>
    <material name="metal" rgba="0.5 0.5 0.55 1"/>
    <material name="bark" rgba="0.35 0.25 0.15 1"/>
    <material name="foliage" rgba="0.2 0.5 0.2 1"/>
  </asset>
  <custom>
    <!-- speed (m/s), then x y z waypoints: the driving car -->
    <numeric name="path_car" data="8.0  -45 -2 0   45 -2 0"/>
    <!-- speed (m/s), then x y waypoints: other pedestrians -->
    <numeric name="person_north" data="1.4  -25 5.2   25 5.2"/>
    <numeric name="person_north_slow" data="1.0  18 7.3   -18 7.3"/>
    <numeric name="person_south" data="1.2  20 -5.5   -20 -5.5"/>
    <numeric name="person_crossing" data="1.3  6 -7   6 -4.2   6.5 4.2   6.5 7"/>
  </custom>
  <worldbody>
    <light pos="0 0 30" dir="0 0 -1" directional="true"/>
    <geom name="ground_road" type="plane" size="80 40 0.1" material="asphalt"/>
    <geom name="ground_sidewalk_north" type="box" pos="0 6 0.075" size="60 2 0.075" material="concrete"/>
    <geom name="ground_sidewalk_south" type="box" pos="0 -6 0.075" size="60 2 0.075" material="concrete"/>

    <geom name="building_north_1" type="box" pos="-31 12 6" size="9 4 6" material="brick"/>
    <geom name="building_north_2" type="box" pos="-11 12.5 8" size="10 4.5 8" material="plaster"/>
    <geom name="building_north_2_shopfront" type="box" pos="-11 7.9 1.5" size="6 0.1 1.2" material="glass"/>
    <geom name="building_north_3" type="box" pos="9 12 5" size="9.5 4 5" material="brick"/>
    <geom name="building_north_4" type="box" pos="30 12.5 9" size="10 4.5 9" material="plaster"/>
    <geom name="building_south_1" type="box" pos="-25 -12 7" size="14 4 7" material="plaster"/>
    <geom name="building_south_2" type="box" pos="5 -12.5 10" size="15 4.5 10" material="brick"/>
    <geom name="building_south_3" type="box" pos="32 -12 6" size="11 4 6" material="plaster"/>

    <body name="parked_car_1" pos="-9 3.1 0">
      <geom name="vehicle_parked_1_body" type="box" pos="0 0 0.7" size="2.15 0.88 0.4" material="car_paint_blue"/>
      <geom name="vehicle_parked_1_cabin" type="box" pos="-0.2 0 1.35" size="1.15 0.8 0.28" material="glass"/>
      <geom name="vehicle_parked_1_wheel_fl" type="cylinder" pos="1.35 0.85 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <geom name="vehicle_parked_1_wheel_fr" type="cylinder" pos="1.35 -0.85 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <geom name="vehicle_parked_1_wheel_rl" type="cylinder" pos="-1.35 0.85 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <geom name="vehicle_parked_1_wheel_rr" type="cylinder" pos="-1.35 -0.85 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
    </body>
    <body name="parked_car_2" pos="9 3.1 0">
      <geom name="vehicle_parked_2_body" type="box" pos="0 0 0.75" size="2.4 0.95 0.45" material="metal"/>
      <geom name="vehicle_parked_2_cabin" type="box" pos="-0.4 0 1.5" size="1.5 0.88 0.3" material="glass"/>
      <geom name="vehicle_parked_2_wheel_fl" type="cylinder" pos="1.5 0.9 0.35" euler="90 0 0" size="0.35 0.1" material="rubber"/>
      <geom name="vehicle_parked_2_wheel_fr" type="cylinder" pos="1.5 -0.9 0.35" euler="90 0 0" size="0.35 0.1" material="rubber"/>
      <geom name="vehicle_parked_2_wheel_rl" type="cylinder" pos="-1.5 0.9 0.35" euler="90 0 0" size="0.35 0.1" material="rubber"/>
      <geom name="vehicle_parked_2_wheel_rr" type="cylinder" pos="-1.5 -0.9 0.35" euler="90 0 0" size="0.35 0.1" material="rubber"/>
    </body>

    <geom name="pole_lamp_1" type="cylinder" pos="-15 4.4 3.15" size="0.08 3" material="metal"/>
    <geom name="pole_lamp_1_head" type="box" pos="-15 3.9 6.1" size="0.15 0.5 0.08" material="metal"/>
    <geom name="pole_lamp_2" type="cylinder" pos="15 4.4 3.15" size="0.08 3" material="metal"/>
    <geom name="pole_lamp_2_head" type="box" pos="15 3.9 6.1" size="0.15 0.5 0.08" material="metal"/>
    <geom name="pole_lamp_3" type="cylinder" pos="-4 -4.4 3.15" size="0.08 3" material="metal"/>
    <geom name="pole_lamp_3_head" type="box" pos="-4 -3.9 6.1" size="0.15 0.5 0.08" material="metal"/>
    <geom name="pole_sign_1" type="capsule" pos="4 4.4 1.4" size="0.04 1.25" material="metal"/>
    <geom name="pole_sign_1_plate" type="cylinder" pos="4 4.4 2.8" euler="0 90 0" size="0.3 0.02" material="metal"/>

    <geom name="vegetation_tree_1_trunk" type="cylinder" pos="-20 6.5 1.65" size="0.18 1.5" material="bark"/>
    <geom name="vegetation_tree_1_crown" type="sphere" pos="-20 6.5 4.4" size="1.6" material="foliage"/>
    <geom name="vegetation_tree_2_trunk" type="cylinder" pos="20 -6.8 1.65" size="0.16 1.5" material="bark"/>
    <geom name="vegetation_tree_2_crown" type="ellipsoid" pos="20 -6.8 4.6" size="1.4 1.4 2.0" material="foliage"/>
    <geom name="vegetation_tree_3_trunk" type="cylinder" pos="-12 -6.8 1.65" size="0.15 1.5" material="bark"/>
    <geom name="vegetation_tree_3_crown" type="sphere" pos="-12 -6.8 4.2" size="1.3" material="foliage"/>
    <geom name="vegetation_hedge_1" type="capsule" pos="14 7.4 0.6" euler="0 90 0" size="0.45 2.5" material="foliage"/>
    <geom name="clutter_bin_1" type="cylinder" pos="-3.5 4.6 0.6" size="0.25 0.45" material="metal"/>
    <geom name="clutter_bench_1" type="box" pos="-6 7.4 0.6" size="1 0.25 0.05" material="metal"/>

    <body name="car" mocap="true" pos="-45 -2 0">
      <geom name="vehicle_car_body" type="box" pos="0 0 0.7" size="2.1 0.9 0.4" material="car_paint"/>
      <geom name="vehicle_car_cabin" type="box" pos="-0.2 0 1.35" size="1.1 0.8 0.28" material="glass"/>
      <geom name="vehicle_car_wheel_fl" type="cylinder" pos="1.3 0.88 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <geom name="vehicle_car_wheel_fr" type="cylinder" pos="1.3 -0.88 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <geom name="vehicle_car_wheel_rl" type="cylinder" pos="-1.3 0.88 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <geom name="vehicle_car_wheel_rr" type="cylinder" pos="-1.3 -0.88 0.33" euler="90 0 0" size="0.33 0.1" material="rubber"/>
      <!-- a roof-mounted sensor: ego-motion -->
      <site name="lidar_car_roof" pos="0.2 0 1.85"/>
    </body>

    <!-- the main sensor on a tripod on the south sidewalk, facing +y (the subject) -->
    <site name="lidar_tripod" pos="0 -6.5 1.85" euler="0 0 90"/>
    <site name="subject_region" type="box" pos="0 6 0.15" size="3 1.5 0.01" rgba="0 1 0 0.2"/>
  </worldbody>
</mujoco>
