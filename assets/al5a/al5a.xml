<!--
  Lynxmotion AL5A, one arm, for dualarm_sim.physics.cell_scene.

  NOT A COMPLETE MODEL ON ITS OWN: every number that lives in assets/cell.toml
  (shoulder height and offset, humerus, forearm, wrist-to-grasp, gripper opening,
  base and link radii, joint limits) is a zero or 1 mm placeholder here, marked
  "cell.toml", and is set by cell_scene.build_cell from the CellConfig. See README.md.

  Frame of the arm: origin on the table on the base's turning axis, x the
  direction the arm faces at base angle 0, z up. Pitch hinges turn about -y so a
  positive angle raises the link (dualarm_sim/kinematics.py conventions).
-->
<mujoco model="al5a">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="al5a">
      <!-- armature: a hobby servo's rotor inertia reflected through its ~1:190 gear train
           (about 1e-7 kg m^2 x 190^2). -->
      <joint type="hinge" axis="0 -1 0" damping="0.02" armature="0.0036" frictionloss="0.005"/>
      <!-- Servo stiffness and stall torque per joint: cell.toml [physics.servo]. -->
      <!-- kp and forcerange: cell.toml [physics.servo] stiffness and torque_limit. -->
      <position kp="1" dampratio="1" forcerange="-0.001 0.001"/>
      <site group="4" size="0.003" rgba="1 0.5 0 1"/>

      <default class="visual">
        <geom type="box" contype="0" conaffinity="0" group="2" density="0"/>
        <!-- Hitec HS-422: 40.6 x 19.8 x 36.6 mm, 45.5 g; output shaft along the box's z
             (rotated per joint below; the shaft's 10 mm offset from the case centre is ignored). -->
        <default class="servo">
          <geom size="0.0203 0.0099 0.0183" mass="0.0455" rgba="0.1 0.1 0.1 1"/>
        </default>
        <!-- The wrist-rotate servo: a mini servo, about 32 x 17 x 31 mm and 31 g. -->
        <default class="mini_servo">
          <geom size="0.0163 0.0084 0.0155" mass="0.031" rgba="0.1 0.1 0.1 1"/>
        </default>
        <!-- Anodised aluminium brackets and tubes, a few grams each. -->
        <default class="bracket">
          <geom mass="0.005" rgba="0.25 0.25 0.28 1"/>
        </default>
        <default class="housing">
          <geom type="cylinder" mass="0.075" rgba="0.12 0.12 0.12 1"/>
        </default>
        <!-- A printed paper card, massless: white, so its material's texture shows as printed. -->
        <default class="card">
          <geom rgba="1 1 1 1"/>
        </default>
      </default>

      <!-- Massless collision hulls; contype/conaffinity are set per arm at composition
           (the arm never collides with itself, only with the table, the block and the other arm). -->
      <default class="collision">
        <geom type="capsule" group="3" density="0" contype="2" conaffinity="1" rgba="0.6 0.6 0.9 0.3"/>
      </default>

      <!-- Finger pads: the only geoms that hold the block, so they carry the grasp contact model;
           drawn as they are (group 2, with the visuals).
           condim 6 gives torsional and rolling friction against the round toothpick; the stiff
           solref/solimp keep the pads from sinking into it. -->
      <default class="finger">
        <joint type="slide" axis="0 1 0" damping="1" armature="1" frictionloss="0.01"/>
        <geom type="box" size="0.008 0.002 0.006" mass="0.004" group="2" contype="2" conaffinity="1"
              condim="6" friction="1 0.01 0.001" solref="0.004 1" solimp="0.95 0.99 0.0005"
              priority="1" rgba="0.7 0.7 0.72 1"/>
        <!-- Gripper: position control of the finger gap (m). A servo squeezing a 2 mm toothpick
             is far from its target, so the pads push with the force limit, a few newtons each. -->
        <!-- forcerange: cell.toml [physics.servo] gripper_force. -->
        <position kp="2000" dampratio="1" forcerange="-0.001 0.001"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base_link" childclass="al5a">
      <site name="base"/>
      <!-- Base column from the table up to just under the turntable; height and radius: cell.toml. -->
      <geom name="base_housing" class="housing" size="0.001" fromto="0 0 0 0 0 0.001"/>
      <geom name="base_servo" class="servo" pos="0 0 0"/>
      <geom name="base_column" class="collision" type="cylinder" size="0.001" fromto="0 0 0 0 0 0.001"/>

      <!-- Origin on the base axis at the shoulder axis's height (cell.toml: shoulder_height). -->
      <body name="turntable" pos="0 0 0">
        <joint name="base" axis="0 0 1"/>
        <geom name="turntable_plate" class="bracket" type="cylinder" size="0.035 0.0015" pos="0 0 -0.028"
              mass="0.012"/>
        <geom name="shoulder_bracket_l" class="bracket" size="0.012 0.001 0.014" pos="0 0.0215 -0.014"
              mass="0.003"/>
        <geom name="shoulder_bracket_r" class="bracket" size="0.012 0.001 0.014" pos="0 -0.0215 -0.014"
              mass="0.003"/>

        <!-- Shoulder axis, shoulder_offset ahead of the base axis (cell.toml). -->
        <body name="humerus" pos="0 0 0">
          <joint name="shoulder"/>
          <site name="shoulder"/>
          <geom name="shoulder_servo" class="servo" euler="1.5707963 0 0"/>
          <!-- Two side plates from the shoulder to the elbow axis; length: cell.toml humerus. -->
          <geom name="humerus_plate_l" class="bracket" size="0.008 0.001" fromto="0 0.0215 0 0.001 0.0215 0"
                mass="0.006"/>
          <geom name="humerus_plate_r" class="bracket" size="0.008 0.001" fromto="0 -0.0215 0 0.001 -0.0215 0"
                mass="0.006"/>
          <geom name="humerus_hull" class="collision" size="0.001" fromto="0 0 0 0.001 0 0"/>

          <!-- Elbow axis at the humerus's end (cell.toml: humerus). -->
          <body name="forearm" pos="0 0 0">
            <joint name="elbow"/>
            <site name="elbow"/>
            <geom name="elbow_servo" class="servo" euler="1.5707963 0 0"/>
            <!-- Aluminium tube to the wrist; length: cell.toml forearm. -->
            <geom name="forearm_tube" class="bracket" type="cylinder" size="0.006" fromto="0 0 0 0.001 0 0"
                  mass="0.010"/>
            <geom name="forearm_hull" class="collision" size="0.001" fromto="0 0 0 0.001 0 0"/>

            <!-- Wrist pitch axis at the forearm's end (cell.toml: forearm). -->
            <body name="hand" pos="0 0 0">
              <joint name="wrist_pitch"/>
              <site name="wrist"/>
              <geom name="wrist_servo" class="servo" euler="1.5707963 0 0" pos="-0.010 0 0"/>
              <geom name="wrist_bracket" class="bracket" size="0.010 0.012 0.001" pos="0.012 0 -0.011"/>
              <geom name="wrist_roll_servo" class="mini_servo" euler="0 1.5707963 0" pos="0.026 0 0"/>

              <!-- Origin at the grasp point, wrist_to_grasp ahead of the wrist pitch axis on the
                   gripper axis (cell.toml). The roll hinge is that axis, so its position along it is free. -->
              <body name="gripper" pos="0 0 0">
                <joint name="wrist_roll" axis="1 0 0"/>
                <!-- x: gripper axis (outwards), y: the fingers' closing line, z: up when level. -->
                <site name="grasp"/>
                <geom name="palm" class="bracket" size="0.003 0.018 0.010" pos="-0.015 0 0" mass="0.012"/>
                <geom name="gripper_servo" class="servo" pos="-0.024 0 0.0283"/>
                <!-- The ArUco fiducial stuck flat on the gripper servo's top, its image's rows along x
                     (outwards), up the image along y; its side, place on the servo's top face and
                     texture (cell.toml [markers], the arm's marker id) are set at composition. The site
                     is the card's centre on its printed face: its frame is the card's. -->
                <geom name="fiducial" class="card" size="0.001 0.001 0.001"/>
                <site name="fiducial"/>
                <geom name="palm_hull" class="collision" type="box" size="0.003 0.018 0.010" pos="-0.015 0 0"/>

                <!-- Fingers: each slide coordinate is its pad's inner face from the grasp point
                     (half the gap); range 0 .. gripper_opening / 2 (cell.toml). -->
                <body name="finger1">
                  <joint name="finger1" class="finger"/>
                  <geom name="finger1_pad" class="finger" pos="0 0.002 0"/>
                  <geom name="finger1_plate" class="bracket" size="0.003 0.0015 0.006" pos="-0.011 0.0035 0"
                        mass="0.002"/>
                </body>
                <body name="finger2">
                  <joint name="finger2" class="finger" axis="0 -1 0"/>
                  <geom name="finger2_pad" class="finger" pos="0 -0.002 0"/>
                  <geom name="finger2_plate" class="bracket" size="0.003 0.0015 0.006" pos="-0.011 -0.0035 0"
                        mass="0.002"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- The finger gap: the gripper servo's one degree of freedom. -->
    <fixed name="gap">
      <joint joint="finger1" coef="1"/>
      <joint joint="finger2" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <!-- One servo drives both fingers through gears: they move together. -->
    <joint joint1="finger1" joint2="finger2" polycoef="0 1 0 0 0" solref="0.004 1"/>
  </equality>

  <actuator>
    <position name="base" class="al5a" joint="base"/>
    <position name="shoulder" class="al5a" joint="shoulder"/>
    <position name="elbow" class="al5a" joint="elbow"/>
    <position name="wrist_pitch" class="al5a" joint="wrist_pitch"/>
    <position name="wrist_roll" class="al5a" joint="wrist_roll"/>
    <!-- ctrl: the finger gap in metres; ctrlrange 0 .. gripper_opening (cell.toml). -->
    <position name="gripper" class="finger" tendon="gap" ctrlrange="0 0.001"/>
  </actuator>
</mujoco>
