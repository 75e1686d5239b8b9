<!--
  hexfault hexapod: 6 legs x 3 position-controlled joints (coxa yaw, femur pitch, tibia pitch).

  Proportions after the ResiBots "pexod" of Cully et al. (Nature 2015): body 0.24 x 0.20 x 0.04 m
  of 1.0 kg; coxa range +-90 deg, femur and tibia +-45 deg. Link lengths and masses are ours
  (documented in docs/simulator.md): coxa 0.045 m / 0.03 kg, femur 0.08 m / 0.06 kg,
  tibia 0.10 m / 0.04 kg (+ a 0.01 m foot sphere), so the whole robot is about 1.8 kg.

  Frame: world x forward at zero heading, y left, z up. Joint and actuator j = 3 * leg + segment,
  legs in the order L-front, L-middle, L-rear, R-front, R-middle, R-rear (leg 0..5), segments
  coxa, femur, tibia (0..2). Every leg is built in its own frame rotated about z, pointing
  outwards along its local +x; a positive femur/tibia angle turns the link tip downwards.

  Collisions: only feet and the body touch the ground (contype 2 / conaffinity 1 on the robot,
  contype 1 / conaffinity 2 on the ground), so links never collide with each other. The height
  field is a placeholder: the simulator fills hfield_data per run and switches between the
  plane (flat) and the height field (rough) through geom_contype/geom_conaffinity.
-->
<mujoco model="hexfault_hexapod">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal">
    <flag energy="disable"/>
  </option>
  <size memory="8M"/>

  <default>
    <joint damping="0.05" armature="0.002"/>
    <geom contype="0" conaffinity="0" density="0" rgba="0.6 0.6 0.65 1"/>
    <position kp="12" kv="0.08" forcerange="-2.5 2.5"/>
    <default class="coxa">
      <joint axis="0 0 1" range="-1.5708 1.5708"/>
      <position ctrlrange="-1.5708 1.5708"/>
    </default>
    <default class="pitch">
      <joint axis="0 1 0" range="-0.7854 0.7854"/>
      <position ctrlrange="-0.7854 0.7854"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.01" contype="2" conaffinity="1" friction="1.0 0.005 0.0001"
            condim="3" mass="0.005" rgba="0.2 0.2 0.2 1"/>
    </default>
  </default>

  <asset>
    <hfield name="terrain" nrow="401" ncol="401" size="12 12 0.04 0.1"/>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.3 0.35 0.4" rgb2="0.25 0.3 0.35"/>
    <material name="grid" texture="grid" texrepeat="20 20"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="15 15 0.1" contype="1" conaffinity="2"
          material="grid" friction="1.0 0.005 0.0001"/>
    <geom name="rough" type="hfield" hfield="terrain" pos="0 0 -0.02" contype="0"
          conaffinity="0" friction="1.0 0.005 0.0001" rgba="0.45 0.4 0.35 1"/>

    <body name="torso" pos="0 0 0.12">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.12 0.10 0.02" mass="1.0" contype="2"
            conaffinity="1" rgba="0.2 0.4 0.8 1"/>
      <site name="imu" pos="0 0 0" size="0.005"/>

      <!-- leg 0: L-front -->
      <body name="leg0" pos="0.11 0.09 0" euler="0 0 0.7854">
        <body name="coxa0">
          <joint name="j0" class="coxa"/>
          <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.012" mass="0.03"/>
          <body name="femur0" pos="0.045 0 0">
            <joint name="j1" class="pitch"/>
            <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.01" mass="0.06"/>
            <body name="tibia0" pos="0.08 0 0">
              <joint name="j2" class="pitch"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.10" size="0.008" mass="0.04"/>
              <geom name="foot0" class="foot" pos="0 0 -0.10"/>
            </body>
          </body>
        </body>
      </body>
      <!-- leg 1: L-middle -->
      <body name="leg1" pos="0 0.10 0" euler="0 0 1.5708">
        <body name="coxa1">
          <joint name="j3" class="coxa"/>
          <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.012" mass="0.03"/>
          <body name="femur1" pos="0.045 0 0">
            <joint name="j4" class="pitch"/>
            <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.01" mass="0.06"/>
            <body name="tibia1" pos="0.08 0 0">
              <joint name="j5" class="pitch"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.10" size="0.008" mass="0.04"/>
              <geom name="foot1" class="foot" pos="0 0 -0.10"/>
            </body>
          </body>
        </body>
      </body>
      <!-- leg 2: L-rear -->
      <body name="leg2" pos="-0.11 0.09 0" euler="0 0 2.3562">
        <body name="coxa2">
          <joint name="j6" class="coxa"/>
          <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.012" mass="0.03"/>
          <body name="femur2" pos="0.045 0 0">
            <joint name="j7" class="pitch"/>
            <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.01" mass="0.06"/>
            <body name="tibia2" pos="0.08 0 0">
              <joint name="j8" class="pitch"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.10" size="0.008" mass="0.04"/>
              <geom name="foot2" class="foot" pos="0 0 -0.10"/>
            </body>
          </body>
        </body>
      </body>
      <!-- leg 3: R-front -->
      <body name="leg3" pos="0.11 -0.09 0" euler="0 0 -0.7854">
        <body name="coxa3">
          <joint name="j9" class="coxa"/>
          <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.012" mass="0.03"/>
          <body name="femur3" pos="0.045 0 0">
            <joint name="j10" class="pitch"/>
            <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.01" mass="0.06"/>
            <body name="tibia3" pos="0.08 0 0">
              <joint name="j11" class="pitch"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.10" size="0.008" mass="0.04"/>
              <geom name="foot3" class="foot" pos="0 0 -0.10"/>
            </body>
          </body>
        </body>
      </body>
      <!-- leg 4: R-middle -->
      <body name="leg4" pos="0 -0.10 0" euler="0 0 -1.5708">
        <body name="coxa4">
          <joint name="j12" class="coxa"/>
          <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.012" mass="0.03"/>
          <body name="femur4" pos="0.045 0 0">
            <joint name="j13" class="pitch"/>
            <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.01" mass="0.06"/>
            <body name="tibia4" pos="0.08 0 0">
              <joint name="j14" class="pitch"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.10" size="0.008" mass="0.04"/>
              <geom name="foot4" class="foot" pos="0 0 -0.10"/>
            </body>
          </body>
        </body>
      </body>
      <!-- leg 5: R-rear -->
      <body name="leg5" pos="-0.11 -0.09 0" euler="0 0 -2.3562">
        <body name="coxa5">
          <joint name="j15" class="coxa"/>
          <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.012" mass="0.03"/>
          <body name="femur5" pos="0.045 0 0">
            <joint name="j16" class="pitch"/>
            <geom type="capsule" fromto="0 0 0 0.08 0 0" size="0.01" mass="0.06"/>
            <body name="tibia5" pos="0.08 0 0">
              <joint name="j17" class="pitch"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.10" size="0.008" mass="0.04"/>
              <geom name="foot5" class="foot" pos="0 0 -0.10"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Joint locks for the `locked` fault: inactive until onset; the simulator writes the held
       angle into eq_data[j, 0] (polycoef: q_j = c0) and activates the constraint. -->
  <equality>
    <joint name="lock0" joint1="j0" active="false" solref="0.004 1"/>
    <joint name="lock1" joint1="j1" active="false" solref="0.004 1"/>
    <joint name="lock2" joint1="j2" active="false" solref="0.004 1"/>
    <joint name="lock3" joint1="j3" active="false" solref="0.004 1"/>
    <joint name="lock4" joint1="j4" active="false" solref="0.004 1"/>
    <joint name="lock5" joint1="j5" active="false" solref="0.004 1"/>
    <joint name="lock6" joint1="j6" active="false" solref="0.004 1"/>
    <joint name="lock7" joint1="j7" active="false" solref="0.004 1"/>
    <joint name="lock8" joint1="j8" active="false" solref="0.004 1"/>
    <joint name="lock9" joint1="j9" active="false" solref="0.004 1"/>
    <joint name="lock10" joint1="j10" active="false" solref="0.004 1"/>
    <joint name="lock11" joint1="j11" active="false" solref="0.004 1"/>
    <joint name="lock12" joint1="j12" active="false" solref="0.004 1"/>
    <joint name="lock13" joint1="j13" active="false" solref="0.004 1"/>
    <joint name="lock14" joint1="j14" active="false" solref="0.004 1"/>
    <joint name="lock15" joint1="j15" active="false" solref="0.004 1"/>
    <joint name="lock16" joint1="j16" active="false" solref="0.004 1"/>
    <joint name="lock17" joint1="j17" active="false" solref="0.004 1"/>
  </equality>

  <actuator>
    <position name="a0" joint="j0" class="coxa"/>
    <position name="a1" joint="j1" class="pitch"/>
    <position name="a2" joint="j2" class="pitch"/>
    <position name="a3" joint="j3" class="coxa"/>
    <position name="a4" joint="j4" class="pitch"/>
    <position name="a5" joint="j5" class="pitch"/>
    <position name="a6" joint="j6" class="coxa"/>
    <position name="a7" joint="j7" class="pitch"/>
    <position name="a8" joint="j8" class="pitch"/>
    <position name="a9" joint="j9" class="coxa"/>
    <position name="a10" joint="j10" class="pitch"/>
    <position name="a11" joint="j11" class="pitch"/>
    <position name="a12" joint="j12" class="coxa"/>
    <position name="a13" joint="j13" class="pitch"/>
    <position name="a14" joint="j14" class="pitch"/>
    <position name="a15" joint="j15" class="coxa"/>
    <position name="a16" joint="j16" class="pitch"/>
    <position name="a17" joint="j17" class="pitch"/>
  </actuator>

  <sensor>
    <framequat name="quat" objtype="body" objname="torso"/>
  </sensor>
</mujoco>
