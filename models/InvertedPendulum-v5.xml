<!-- InvertedPendulum-v5: authored for oac2 from the compiled-model facts (InvertedPendulum-v5.facts.json,
     MuJoCo 3.17.0). Every physics number is the compiled value;
     see models/author_mjcf.py and models/check_facts.py. -->
<mujoco model="InvertedPendulum-v5">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.02" integrator="RK4"/>
  <default>
    <joint damping="1"/>
    <geom friction="1 0.1 0.1" contype="0"/>
  </default>
  <worldbody>
    <geom name="rail" type="capsule" size="0.02 1" quat="0.7071067811865476 0 0.7071067811865476 0"/>
    <body name="cart" pos="0 0 0">
      <inertial pos="0 0 0" quat="0.7071067811865476 0 0.7071067811865476 0" mass="10.47197551196598" diaginertia="0.12671090369478838 0.12671090369478838 0.04817108735504351"/>
      <joint name="slider" type="slide" axis="1 0 0" range="-1 1"/>
      <geom name="cart" type="capsule" size="0.1 0.1" quat="0.7071067811865476 0 0.7071067811865476 0"/>
      <body name="pole" pos="0 0 0">
        <inertial pos="0.0005 0 0.3" quat="0.0008333324652792869 -0 -0.9999996527784408 0" mass="5.018591641363306" diaginertia="0.1887497668730885 0.1887497668730885 0.0059064963098460705"/>
        <joint name="hinge" axis="0 1 0" range="-1.5707963267948966 1.5707963267948966"/>
        <geom name="cpole" type="capsule" size="0.049 0.3000004166663773" pos="0.0005 0 0.3" quat="0.0008333324652792869 -0 -0.9999996527784408 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="100" ctrllimited="true" ctrlrange="-3 3"/>
  </actuator>
</mujoco>
