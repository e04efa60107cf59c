<!-- Hopper-v5: authored for oac2 from the compiled-model facts (Hopper-v5.facts.json,
     MuJoCo 3.17.0). Every physics number is the compiled value;
     see models/author_mjcf.py and models/check_facts.py. -->
<mujoco model="Hopper-v5">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option integrator="RK4"/>
  <default>
    <geom friction="0.9 0.005 0.0001" condim="1" solimp="0.8 0.8 0.01 0.5 2" margin="0.001" material="body"/>
  </default>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.6 0.8" rgb2="0 0 0" width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.2 0.3" rgb2="0.2 0.3 0.4" width="64" height="64"/>
    <texture name="skin" type="cube" builtin="flat" rgb1="0.8 0.6 0.4" width="16" height="16"/>
    <material name="floor" texture="grid" texrepeat="20 20" reflectance="0.1"/>
    <material name="body" texture="skin"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 0.125" friction="1 0.005 0.0001" condim="3" material="floor"/>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <body name="torso" pos="0 0 1.25">
      <inertial pos="0 0 0" mass="3.6651914291880923" diaginertia="0.069245938072875 0.069245938072875 0.004450589592585541"/>
      <joint name="rootx" type="slide" pos="0 0 -1.25" axis="1 0 0"/>
      <joint name="rootz" type="slide" pos="0 0 -1.25" ref="1.25"/>
      <joint name="rooty" axis="0 1 0"/>
      <geom name="torso_geom" type="capsule" size="0.05 0.19999999999999996"/>
      <camera name="track" mode="trackcom" pos="0 -4 0.5" xyaxes="1 0 0 0 0 1"/>
      <body name="thigh" pos="0 0 -0.19999999999999996">
        <inertial pos="0 0 -0.2250000000000001" mass="4.057890510886818" diaginertia="0.09329875682692194 0.09329875682692194 0.004941463444708948"/>
        <joint name="thigh_joint" axis="0 -1 0" range="-2.6179938779914944 0" damping="1" armature="1"/>
        <geom name="thigh_geom" type="capsule" size="0.05 0.22500000000000003" pos="0 0 -0.2250000000000001"/>
        <body name="leg" pos="0 0 -0.7000000000000001">
          <inertial pos="0 0 0" mass="2.7813566959781637" diaginertia="0.07230254017320971 0.07230254017320971 0.0021821921450855186"/>
          <joint name="leg_joint" pos="0 0 0.25" axis="0 -1 0" range="-2.6179938779914944 0" damping="1" armature="1"/>
          <geom name="leg_geom" type="capsule" size="0.04 0.25"/>
          <body name="foot" pos="0.13 0 -0.35">
            <inertial pos="-0.065 0 0.1" quat="0.7071067811865476 0 -0.7071067811865475 0" mass="5.315574769873931" diaginertia="0.1035230805900054 0.1035230805900054 0.009242314259448886"/>
            <joint name="foot_joint" pos="-0.13 0 0.1" axis="0 -1 0" range="-0.7853981633974483 0.7853981633974483" damping="1" armature="1"/>
            <geom name="foot_geom" type="capsule" size="0.06 0.195" pos="-0.065 0 0.1" quat="0.7071067811865476 0 -0.7071067811865475 0" friction="2 0.005 0.0001"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="thigh_joint" gear="200" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="leg_joint" gear="200" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="foot_joint" gear="200" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
