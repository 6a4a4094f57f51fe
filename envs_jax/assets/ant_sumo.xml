<!-- Ant sumo (envs_jax.ant_sumo): two ants on a round ring, for MuJoCo MJX.

Bodies, joints and motors are those of openai/multiagent-competition
(gym_compete/new_envs/assets/ant_body.xml, the ants of sumo-ants-v0): torso sphere
r 0.25; four legs of capsules r 0.08 (torso-to-hip 0.28 long, hip-to-knee 0.28,
shin 0.57); hips +-30 deg about z, ankles 30 to 70 deg; armature 1, damping 1,
density 5, friction 1 0.5 0.5; 8 motors per ant, gear 150, ctrl in [-1, 1], in
the reference's order (hip_4, ankle_4, hip_1, ankle_1, ..., ankle_3).

Changes for MJX and speed (documented in envs_jax/ant_sumo.py):
- the ring's top is the plane z = 0 (the reference's arena is a cylinder whose top
  is at z = 0.5; MJX does not collide cylinders with spheres); leaving the ring is
  tested analytically (torso xy radius > 2.5). The cylinder below is drawn only.
- contacts only between ant and floor (torso spheres and foot spheres, a foot
  sphere of the leg's radius at each shin's tip, mass 0, as in brax's ant) and
  between the two ants (torso and leg/shin capsules; no self-collisions; the short
  torso-to-hip capsules keep their mass but not their contacts). Bits: floor
  contype 1; ant0 contype 2; ant1 conaffinity 2; torso and feet conaffinity 1.
- Newton, 1 iteration, 4 line-search steps, Euler without implicit damping
  (brax's MJX ant settings), a larger timestep than the reference's 0.003 s RK4
  and a contact budget (max_geom_pairs, max_contact_points; read by MJX only).
- spawns at x = -1 (ant0, facing +x) and x = +1 (ant1, facing -x), standing with
  the ankles at +-1 rad (brax's ant init_qpos); keyframe "spawn".
-->
<mujoco model="ant_sumo">
  <compiler angle="degree" inertiafromgeom="true" autolimits="true"/>
  <option timestep="0.005" integrator="Euler" solver="Newton" iterations="1" ls_iterations="4"
          cone="pyramidal" jacobian="dense">
    <flag eulerdamp="disable"/>
  </option>
  <custom>
    <numeric name="max_geom_pairs" data="8"/>
    <numeric name="max_contact_points" data="20"/>
  </custom>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom condim="3" density="5" friction="1 0.5 0.5" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <default class="ant0">
      <geom contype="2" conaffinity="0" rgba="0.6 0.25 0.25 1"/>
      <default class="ant0_torso"><geom contype="2" conaffinity="1"/></default>
      <default class="ant0_inert"><geom contype="0" conaffinity="0"/></default>
      <default class="ant0_foot">
        <geom type="sphere" size="0.08" mass="0" contype="0" conaffinity="1"/>
      </default>
    </default>
    <default class="ant1">
      <geom contype="0" conaffinity="2" rgba="0.25 0.4 0.6 1"/>
      <default class="ant1_torso"><geom contype="0" conaffinity="3"/></default>
      <default class="ant1_inert"><geom contype="0" conaffinity="0"/></default>
      <default class="ant1_foot">
        <geom type="sphere" size="0.08" mass="0" contype="0" conaffinity="1"/>
      </default>
    </default>
  </default>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="0 0 -1" diffuse="1 1 1"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="1" conaffinity="0"
          friction="1 0.1 0.1" rgba="0.8 0.9 0.8 1"/>
    <geom name="ring" type="cylinder" size="2.5 0.25" pos="0 0 -0.251" contype="0"
          conaffinity="0" rgba="0.3 0.3 0.5 1"/>
    <body name="ant0/torso" pos="-1 0 0.55" euler="0 0 0" childclass="ant0">
      <joint name="ant0/root" type="free" armature="0" damping="0" limited="false"/>
      <geom name="ant0/torso_geom" class="ant0_torso" type="sphere" size="0.25"/>
      <geom name="ant0/aux_1_geom" class="ant0_inert" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
      <body name="ant0/front_left_hip" pos="0.2 0.2 0">
        <joint name="ant0/hip_1" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant0/leg_1_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
        <body name="ant0/front_left_shin" pos="0.2 0.2 0">
          <joint name="ant0/ankle_1" type="hinge" axis="-1 1 0" range="30 70"/>
          <geom name="ant0/ankle_1_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 0.4 0"/>
          <geom name="ant0/foot_1" class="ant0_foot" pos="0.4 0.4 0"/>
        </body>
      </body>
      <geom name="ant0/aux_2_geom" class="ant0_inert" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
      <body name="ant0/front_right_hip" pos="-0.2 0.2 0">
        <joint name="ant0/hip_2" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant0/leg_2_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
        <body name="ant0/front_right_shin" pos="-0.2 0.2 0">
          <joint name="ant0/ankle_2" type="hinge" axis="1 1 0" range="-70 -30"/>
          <geom name="ant0/ankle_2_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 0.4 0"/>
          <geom name="ant0/foot_2" class="ant0_foot" pos="-0.4 0.4 0"/>
        </body>
      </body>
      <geom name="ant0/aux_3_geom" class="ant0_inert" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
      <body name="ant0/back_hip" pos="-0.2 -0.2 0">
        <joint name="ant0/hip_3" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant0/leg_3_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
        <body name="ant0/back_shin" pos="-0.2 -0.2 0">
          <joint name="ant0/ankle_3" type="hinge" axis="-1 1 0" range="-70 -30"/>
          <geom name="ant0/ankle_3_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 -0.4 0"/>
          <geom name="ant0/foot_3" class="ant0_foot" pos="-0.4 -0.4 0"/>
        </body>
      </body>
      <geom name="ant0/aux_4_geom" class="ant0_inert" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
      <body name="ant0/right_back_hip" pos="0.2 -0.2 0">
        <joint name="ant0/hip_4" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant0/leg_4_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
        <body name="ant0/right_back_shin" pos="0.2 -0.2 0">
          <joint name="ant0/ankle_4" type="hinge" axis="1 1 0" range="30 70"/>
          <geom name="ant0/ankle_4_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 -0.4 0"/>
          <geom name="ant0/foot_4" class="ant0_foot" pos="0.4 -0.4 0"/>
        </body>
      </body>
    </body>

    <body name="ant1/torso" pos="1 0 0.55" euler="0 0 180" childclass="ant1">
      <joint name="ant1/root" type="free" armature="0" damping="0" limited="false"/>
      <geom name="ant1/torso_geom" class="ant1_torso" type="sphere" size="0.25"/>
      <geom name="ant1/aux_1_geom" class="ant1_inert" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
      <body name="ant1/front_left_hip" pos="0.2 0.2 0">
        <joint name="ant1/hip_1" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant1/leg_1_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 0.2 0"/>
        <body name="ant1/front_left_shin" pos="0.2 0.2 0">
          <joint name="ant1/ankle_1" type="hinge" axis="-1 1 0" range="30 70"/>
          <geom name="ant1/ankle_1_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 0.4 0"/>
          <geom name="ant1/foot_1" class="ant1_foot" pos="0.4 0.4 0"/>
        </body>
      </body>
      <geom name="ant1/aux_2_geom" class="ant1_inert" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
      <body name="ant1/front_right_hip" pos="-0.2 0.2 0">
        <joint name="ant1/hip_2" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant1/leg_2_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 0.2 0"/>
        <body name="ant1/front_right_shin" pos="-0.2 0.2 0">
          <joint name="ant1/ankle_2" type="hinge" axis="1 1 0" range="-70 -30"/>
          <geom name="ant1/ankle_2_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 0.4 0"/>
          <geom name="ant1/foot_2" class="ant1_foot" pos="-0.4 0.4 0"/>
        </body>
      </body>
      <geom name="ant1/aux_3_geom" class="ant1_inert" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
      <body name="ant1/back_hip" pos="-0.2 -0.2 0">
        <joint name="ant1/hip_3" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant1/leg_3_geom" type="capsule" size="0.08" fromto="0 0 0 -0.2 -0.2 0"/>
        <body name="ant1/back_shin" pos="-0.2 -0.2 0">
          <joint name="ant1/ankle_3" type="hinge" axis="-1 1 0" range="-70 -30"/>
          <geom name="ant1/ankle_3_geom" type="capsule" size="0.08" fromto="0 0 0 -0.4 -0.4 0"/>
          <geom name="ant1/foot_3" class="ant1_foot" pos="-0.4 -0.4 0"/>
        </body>
      </body>
      <geom name="ant1/aux_4_geom" class="ant1_inert" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
      <body name="ant1/right_back_hip" pos="0.2 -0.2 0">
        <joint name="ant1/hip_4" type="hinge" axis="0 0 1" range="-30 30"/>
        <geom name="ant1/leg_4_geom" type="capsule" size="0.08" fromto="0 0 0 0.2 -0.2 0"/>
        <body name="ant1/right_back_shin" pos="0.2 -0.2 0">
          <joint name="ant1/ankle_4" type="hinge" axis="1 1 0" range="30 70"/>
          <geom name="ant1/ankle_4_geom" type="capsule" size="0.08" fromto="0 0 0 0.4 -0.4 0"/>
          <geom name="ant1/foot_4" class="ant1_foot" pos="0.4 -0.4 0"/>
        </body>
      </body>
    </body>

  </worldbody>
  <actuator>
    <motor name="ant0/hip_4" class="ant0" joint="ant0/hip_4"/>
    <motor name="ant0/ankle_4" class="ant0" joint="ant0/ankle_4"/>
    <motor name="ant0/hip_1" class="ant0" joint="ant0/hip_1"/>
    <motor name="ant0/ankle_1" class="ant0" joint="ant0/ankle_1"/>
    <motor name="ant0/hip_2" class="ant0" joint="ant0/hip_2"/>
    <motor name="ant0/ankle_2" class="ant0" joint="ant0/ankle_2"/>
    <motor name="ant0/hip_3" class="ant0" joint="ant0/hip_3"/>
    <motor name="ant0/ankle_3" class="ant0" joint="ant0/ankle_3"/>
    <motor name="ant1/hip_4" class="ant1" joint="ant1/hip_4"/>
    <motor name="ant1/ankle_4" class="ant1" joint="ant1/ankle_4"/>
    <motor name="ant1/hip_1" class="ant1" joint="ant1/hip_1"/>
    <motor name="ant1/ankle_1" class="ant1" joint="ant1/ankle_1"/>
    <motor name="ant1/hip_2" class="ant1" joint="ant1/hip_2"/>
    <motor name="ant1/ankle_2" class="ant1" joint="ant1/ankle_2"/>
    <motor name="ant1/hip_3" class="ant1" joint="ant1/hip_3"/>
    <motor name="ant1/ankle_3" class="ant1" joint="ant1/ankle_3"/>
  </actuator>
  <keyframe>
    <key name="spawn" qpos="-1 0 0.55 1 0 0 0 0 1 0 -1 0 -1 0 1  1 0 0.55 0 0 0 1 0 1 0 -1 0 -1 0 1"/>
  </keyframe>
</mujoco>
