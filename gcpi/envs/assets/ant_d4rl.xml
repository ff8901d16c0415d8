<!--
  The ant of D4RL's AntMaze, written for gcpi (gcpi/envs/maze.py, ant_model="d4rl").

  Same bodies, joints and geoms as gymnasium's ant; the physics parameters are D4RL's
  (d4rl/locomotion/assets/ant.xml):
    * timestep 0.02 s with RK4 (gymnasium: 0.01 s): with frame_skip 5 an agent step is 0.1 s;
    * contacts: solref 0.02 1, solimp 0.8 0.8 0.01 on every geom (gymnasium: MuJoCo's defaults);
    * motors: at most 30 N m per joint (gymnasium: 150). D4RL declares ctrlrange -30..30 with gear 1
      and wraps the env in NormalizedBoxEnv, which maps the agent's [-1, 1] onto that range. Here
      ctrlrange is -1..1 with gear 30: the same torque for the same agent action, and the action
      space stays Box(-1, 1, (8,)) like gymnasium's ant.
  Joint armature 1 and damping 1, friction 1 0.5 0.5, margin 0.01, density 5 are shared by both.
  The file must stay self-contained (no includes): gymnasium-robotics copies it, with the maze
  walls added, to a temporary directory.
-->
<mujoco model="ant_d4rl">
  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>
  <option timestep="0.02" integrator="RK4"/>
  <default>
    <joint limited="true" armature="1" damping="1"/>
    <geom condim="3" conaffinity="0" density="5.0" friction="1 0.5 0.5" margin="0.01"
          solref="0.02 1" solimp="0.8 0.8 0.01" rgba="0.8 0.6 0.4 1"/>
  </default>
  <asset>
    <texture type="skybox" builtin="gradient" width="100" height="100" rgb1="1 1 1" rgb2="0 0 0"/>
    <texture name="floor_tex" type="2d" builtin="checker" width="100" height="100"
             rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="60 60" shininess="1" specular="1"/>
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 1.3" dir="0 0 -1.3" diffuse="1 1 1" specular="0.1 0.1 0.1"/>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" conaffinity="1" condim="3"
          material="floor_mat" rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 0.75">
      <camera name="track" mode="trackcom" pos="0 -3 0.3" xyaxes="1 0 0 0 0 1"/>
      <geom name="torso_geom" type="sphere" size="0.25" pos="0 0 0"/>
      <joint name="root" type="free" limited="false" pos="0 0 0" margin="0.01" armature="0" damping="0"/>
      <!-- four legs: hip (about z, +-30 deg) then ankle (about the leg's horizontal normal) -->
      <body name="front_left_leg" pos="0 0 0">
        <geom name="aux_1_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
        <body name="aux_1" pos="0.2 0.2 0">
          <joint name="hip_1" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="left_leg_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
          <body pos="0.2 0.2 0">
            <joint name="ankle_1" type="hinge" pos="0 0 0" axis="-1 1 0" range="30 70"/>
            <geom name="left_ankle_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 0.4 0"/>
          </body>
        </body>
      </body>
      <body name="front_right_leg" pos="0 0 0">
        <geom name="aux_2_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
        <body name="aux_2" pos="-0.2 0.2 0">
          <joint name="hip_2" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="right_leg_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
          <body pos="-0.2 0.2 0">
            <joint name="ankle_2" type="hinge" pos="0 0 0" axis="1 1 0" range="-70 -30"/>
            <geom name="right_ankle_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 0.4 0"/>
          </body>
        </body>
      </body>
      <body name="back_leg" pos="0 0 0">
        <geom name="aux_3_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
        <body name="aux_3" pos="-0.2 -0.2 0">
          <joint name="hip_3" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="back_leg_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
          <body pos="-0.2 -0.2 0">
            <joint name="ankle_3" type="hinge" pos="0 0 0" axis="-1 1 0" range="-70 -30"/>
            <geom name="third_ankle_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 -0.4 0"/>
          </body>
        </body>
      </body>
      <body name="right_back_leg" pos="0 0 0">
        <geom name="aux_4_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
        <body name="aux_4" pos="0.2 -0.2 0">
          <joint name="hip_4" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="rightback_leg_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
          <body pos="0.2 -0.2 0">
            <joint name="ankle_4" type="hinge" pos="0 0 0" axis="1 1 0" range="30 70"/>
            <geom name="fourth_ankle_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 -0.4 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <!-- actuator order as gymnasium's ant (the action layout both models share) -->
  <actuator>
    <motor joint="hip_4" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="ankle_4" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="hip_1" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="ankle_1" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="hip_2" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="ankle_2" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="hip_3" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
    <motor joint="ankle_3" ctrllimited="true" ctrlrange="-1 1" gear="30"/>
  </actuator>
</mujoco>
