<!-- Ant-v5: authored for oac2 from the compiled-model facts (Ant-v5.facts.json,
     MuJoCo 3.17.0). Every physics number is the compiled value;
     see models/author_mjcf.py and models/check_facts.py. -->
<mujoco model="Ant-v5">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.01" integrator="RK4"/>
  <default>
    <joint damping="1" armature="1"/>
    <geom friction="1 0.5 0.5" conaffinity="0" margin="0.01" material="body"/>
  </default>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.6 0.8" rgb2="0 0 0" width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.2 0.3" rgb2="0.2 0.3 0.4" width="64" height="64"/>
    <texture name="skin" type="cube" builtin="flat" rgb1="0.8 0.6 0.4" width="16" height="16"/>
    <material name="floor" texture="grid" texrepeat="20 20" reflectance="0.1"/>
    <material name="body" texture="skin"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="40 40 40" conaffinity="1" material="floor"/>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <body name="torso" pos="0 0 0.75">
      <inertial pos="0 0 0" mass="0.32724923474893675" diaginertia="0.008181230868723419 0.008181230868723419 0.008181230868723419"/>
      <joint name="root" type="free" damping="0" armature="0" margin="0.01"/>
      <geom name="torso_geom" size="0.25"/>
      <camera name="track" mode="trackcom" pos="0 -4 0.5" xyaxes="1 0 0 0 0 1"/>
      <body name="front_left_leg" pos="0 0 0">
        <inertial pos="0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 -0.4999999999999999 0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
        <geom name="aux_1_geom" type="capsule" size="0.08 0.14142135623730953" pos="0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 -0.4999999999999999 0"/>
        <body name="aux_1" pos="0.2 0.2 0">
          <inertial pos="0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 -0.4999999999999999 0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
          <joint name="hip_1" range="-0.5235987755982988 0.5235987755982988"/>
          <geom name="left_leg_geom" type="capsule" size="0.08 0.14142135623730953" pos="0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 -0.4999999999999999 0"/>
          <body pos="0.2 0.2 0">
            <inertial pos="0.2 0.2 0" quat="0.7071067811865476 0.4999999999999999 -0.4999999999999999 0" mass="0.06759220453268026" diaginertia="0.0026747906600381815 0.0026747906600381815 0.00020943214063305483"/>
            <joint name="ankle_1" axis="-0.7071067811865475 0.7071067811865475 0" range="0.5235987755982988 1.2217304763960306"/>
            <geom name="left_ankle_geom" type="capsule" size="0.08 0.28284271247461906" pos="0.2 0.2 0" quat="0.7071067811865476 0.4999999999999999 -0.4999999999999999 0"/>
          </body>
        </body>
      </body>
      <body name="front_right_leg" pos="0 0 0">
        <inertial pos="-0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 0.4999999999999999 -0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
        <geom name="aux_2_geom" type="capsule" size="0.08 0.14142135623730953" pos="-0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 0.4999999999999999 -0"/>
        <body name="aux_2" pos="-0.2 0.2 0">
          <inertial pos="-0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 0.4999999999999999 -0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
          <joint name="hip_2" range="-0.5235987755982988 0.5235987755982988"/>
          <geom name="right_leg_geom" type="capsule" size="0.08 0.14142135623730953" pos="-0.1 0.1 0" quat="0.7071067811865476 0.4999999999999999 0.4999999999999999 -0"/>
          <body pos="-0.2 0.2 0">
            <inertial pos="-0.2 0.2 0" quat="0.7071067811865476 0.4999999999999999 0.4999999999999999 -0" mass="0.06759220453268026" diaginertia="0.0026747906600381815 0.0026747906600381815 0.00020943214063305483"/>
            <joint name="ankle_2" axis="0.7071067811865475 0.7071067811865475 0" range="-1.2217304763960306 -0.5235987755982988"/>
            <geom name="right_ankle_geom" type="capsule" size="0.08 0.28284271247461906" pos="-0.2 0.2 0" quat="0.7071067811865476 0.4999999999999999 0.4999999999999999 -0"/>
          </body>
        </body>
      </body>
      <body name="back_leg" pos="0 0 0">
        <inertial pos="-0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 0.4999999999999999 0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
        <geom name="aux_3_geom" type="capsule" size="0.08 0.14142135623730953" pos="-0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 0.4999999999999999 0"/>
        <body name="aux_3" pos="-0.2 -0.2 0">
          <inertial pos="-0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 0.4999999999999999 0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
          <joint name="hip_3" range="-0.5235987755982988 0.5235987755982988"/>
          <geom name="back_leg_geom" type="capsule" size="0.08 0.14142135623730953" pos="-0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 0.4999999999999999 0"/>
          <body pos="-0.2 -0.2 0">
            <inertial pos="-0.2 -0.2 0" quat="0.7071067811865476 -0.4999999999999999 0.4999999999999999 0" mass="0.06759220453268026" diaginertia="0.0026747906600381815 0.0026747906600381815 0.00020943214063305483"/>
            <joint name="ankle_3" axis="-0.7071067811865475 0.7071067811865475 0" range="-1.2217304763960306 -0.5235987755982988"/>
            <geom name="third_ankle_geom" type="capsule" size="0.08 0.28284271247461906" pos="-0.2 -0.2 0" quat="0.7071067811865476 -0.4999999999999999 0.4999999999999999 0"/>
          </body>
        </body>
      </body>
      <body name="right_back_leg" pos="0 0 0">
        <inertial pos="0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 -0.4999999999999999 0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
        <geom name="aux_4_geom" type="capsule" size="0.08 0.14142135623730953" pos="0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 -0.4999999999999999 0"/>
        <body name="aux_4" pos="0.2 -0.2 0">
          <inertial pos="0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 -0.4999999999999999 0" mass="0.03915775372846671" diaginertia="0.0005679660831928001 0.0005679660831928001 0.00011844189805957145"/>
          <joint name="hip_4" range="-0.5235987755982988 0.5235987755982988"/>
          <geom name="rightback_leg_geom" type="capsule" size="0.08 0.14142135623730953" pos="0.1 -0.1 0" quat="0.7071067811865476 -0.4999999999999999 -0.4999999999999999 0"/>
          <body pos="0.2 -0.2 0">
            <inertial pos="0.2 -0.2 0" quat="0.7071067811865476 -0.4999999999999999 -0.4999999999999999 0" mass="0.06759220453268026" diaginertia="0.0026747906600381815 0.0026747906600381815 0.00020943214063305483"/>
            <joint name="ankle_4" axis="0.7071067811865475 0.7071067811865475 0" range="0.5235987755982988 1.2217304763960306"/>
            <geom name="fourth_ankle_geom" type="capsule" size="0.08 0.28284271247461906" pos="0.2 -0.2 0" quat="0.7071067811865476 -0.4999999999999999 -0.4999999999999999 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hip_4" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="ankle_4" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="hip_1" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="ankle_1" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="hip_2" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="ankle_2" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="hip_3" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
    <motor joint="ankle_3" gear="150" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
