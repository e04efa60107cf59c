<!-- HalfCheetah-v5: authored for oac2 from the compiled-model facts (HalfCheetah-v5.facts.json,
     MuJoCo 3.17.0). Every physics number is the compiled value;
     see models/author_mjcf.py and models/check_facts.py. -->
<mujoco model="HalfCheetah-v5">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.01"/>
  <size nuser_geom="1"/>
  <default>
    <joint solimplimit="0 0.8 0.03 0.5 2" armature="0.1"/>
    <geom friction="0.4 0.1 0.1" conaffinity="0" solimp="0 0.8 0.01 0.5 2" material="body"/>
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
    <body name="torso" pos="0 0 0.7">
      <inertial pos="0.15238987816307403 0 0.025398313027179008" quat="0.5224297915933479 0.4765155956059912 0.4765155956059912 0.5224297915933479" mass="6.25020920502092" diaginertia="0.8971176881117434 0.8856554522351578 0.01796092340796636"/>
      <joint name="rootx" type="slide" axis="1 0 0" armature="0"/>
      <joint name="rootz" type="slide" armature="0"/>
      <joint name="rooty" axis="0 1 0" armature="0"/>
      <geom name="torso" type="capsule" size="0.046 0.5" quat="0.7071067811865476 0 -0.7071067811865475 0"/>
      <geom name="head" type="capsule" size="0.046 0.15" pos="0.6 0 0.1" quat="0.9068700422993367 0 0.42141040136664804 0"/>
      <camera name="track" mode="trackcom" pos="0 -4 0.5" xyaxes="1 0 0 0 0 1"/>
      <body name="bthigh" pos="-0.5 0 0">
        <inertial pos="0.1 0 -0.13" quat="-0.32328956686350335 -0 -0.9463000876874145 -0" mass="1.5435146443514645" diaginertia="0.01684433958158996 0.01684433958158996 0.0015760215899581589"/>
        <joint name="bthigh" axis="0 1 0" range="-0.52 1.05" stiffness="240" damping="6"/>
        <geom name="bthigh" type="capsule" size="0.046 0.145" pos="0.1 0 -0.13" quat="-0.32328956686350335 -0 -0.9463000876874145 -0"/>
        <body name="bshin" pos="0.16 0 -0.25">
          <inertial pos="-0.14 0 -0.07" quat="0.5276199315484069 -0 -0.8494805517684643 -0" mass="1.5874476987447697" diaginertia="0.018267419079497905 0.018267419079497905 0.0016225027615062756"/>
          <joint name="bshin" axis="0 1 0" range="-0.785 0.785" stiffness="180" damping="4.5"/>
          <geom name="bshin" type="capsule" size="0.046 0.15" pos="-0.14 0 -0.07" quat="0.5276199315484069 -0 -0.8494805517684643 -0"/>
          <body name="bfoot" pos="-0.28 0 -0.14">
            <inertial pos="0.03 0 -0.097" quat="0.9909013312045479 -0 -0.1345903110073483 -0" mass="1.0953974895397491" diaginertia="0.0063524232635983275 0.0063524232635983275 0.0011019136401673642"/>
            <joint name="bfoot" axis="0 1 0" range="-0.4 0.785" stiffness="120" damping="3"/>
            <geom name="bfoot" type="capsule" size="0.046 0.094" pos="0.03 0 -0.097" quat="0.9909013312045479 -0 -0.1345903110073483 -0"/>
          </body>
        </body>
      </body>
      <body name="fthigh" pos="0.5 0 0">
        <inertial pos="-0.07 0 -0.12" quat="0.9663899781345132 0 0.2570805518921551 0" mass="1.4380753138075317" diaginertia="0.013739643347280341 0.013739643347280341 0.0014644667782426782"/>
        <joint name="fthigh" axis="0 1 0" range="-1 0.7" stiffness="180" damping="4.5"/>
        <geom name="fthigh" type="capsule" size="0.046 0.133" pos="-0.07 0 -0.12" quat="0.9663899781345132 0 0.2570805518921551 0"/>
        <body name="fshin" pos="-0.14 0 -0.24">
          <inertial pos="0.065 0 -0.09" quat="0.955336489125606 -0 -0.29552020666133955 -0" mass="1.200836820083682" diaginertia="0.008222108619246861 0.008222108619246861 0.001213468451882845"/>
          <joint name="fshin" axis="0 1 0" range="-1.2 0.87" stiffness="120" damping="3"/>
          <geom name="fshin" type="capsule" size="0.046 0.106" pos="0.065 0 -0.09" quat="0.955336489125606 -0 -0.29552020666133955 -0"/>
          <body name="ffoot" pos="0.13 0 -0.18">
            <inertial pos="0.045 0 -0.07" quat="0.955336489125606 -0 -0.29552020666133955 -0" mass="0.8845188284518829" diaginertia="0.003529109456066946 0.003529109456066946 0.0008788040167364017"/>
            <joint name="ffoot" axis="0 1 0" range="-0.5 0.5" stiffness="60" damping="1.5"/>
            <geom name="ffoot" type="capsule" size="0.046 0.07" pos="0.045 0 -0.07" quat="0.955336489125606 -0 -0.29552020666133955 -0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="bthigh" joint="bthigh" gear="120" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="bshin" joint="bshin" gear="90" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="bfoot" joint="bfoot" gear="60" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="fthigh" joint="fthigh" gear="120" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="fshin" joint="fshin" gear="60" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="ffoot" joint="ffoot" gear="30" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
