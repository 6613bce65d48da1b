<!-- Rover: a planar two-wheeled rover with a mast, a model of this repository's own (not one of
     Gymnasium's). The chassis moves in the x-z plane (rootx, rootz) and pitches (rooty); two
     wheels are driven by motors, and a third motor swings the mast, which costs energy and
     moves nothing forward: a policy that spends less energy per metre keeps it still.
     Units: metres, kilograms, seconds; motor torques in N m (gear 1). -->
<mujoco model="rover">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="implicitfast"/>

  <default>
    <joint damping="0.02" armature="0.005"/>
    <geom condim="3" friction="1.0 0.05 0.05" rgba="0.85 0.55 0.25 1"/>
    <motor ctrllimited="true" ctrlrange="-0.4 0.4" gear="1"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.3 0.35" rgb2="0.35 0.4 0.45"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="20 20" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="100 5 0.1" material="grid"/>
    <!-- The first body below the world body is the root: the energy meter's x(T) - x(0). -->
    <body name="chassis" pos="0 0 0.15">
      <joint name="rootx" type="slide" axis="1 0 0" damping="0" armature="0"/>
      <joint name="rootz" type="slide" axis="0 0 1" damping="0" armature="0"/>
      <joint name="rooty" type="hinge" axis="0 1 0" damping="0" armature="0"/>
      <geom name="chassis" type="box" size="0.3 0.12 0.04" mass="2.0"/>
      <body name="rear_wheel" pos="-0.24 0 -0.05">
        <joint name="rear_axle" type="hinge" axis="0 1 0"/>
        <geom name="rear_wheel" type="cylinder" size="0.1 0.03" euler="90 0 0" mass="0.3"
              rgba="0.15 0.15 0.15 1"/>
      </body>
      <body name="front_wheel" pos="0.24 0 -0.05">
        <joint name="front_axle" type="hinge" axis="0 1 0"/>
        <geom name="front_wheel" type="cylinder" size="0.1 0.03" euler="90 0 0" mass="0.3"
              rgba="0.15 0.15 0.15 1"/>
      </body>
      <body name="mast" pos="0 0 0.04">
        <joint name="mast" type="hinge" axis="0 1 0" range="-60 60" limited="true"/>
        <geom name="mast" type="capsule" fromto="0 0 0 0 0 0.3" size="0.02" mass="0.3"
              rgba="0.3 0.5 0.8 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="rear_motor" joint="rear_axle"/>
    <motor name="front_motor" joint="front_axle"/>
    <motor name="mast_motor" joint="mast"/>
  </actuator>
</mujoco>
