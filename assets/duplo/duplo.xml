<!--
  DUPLO 2x2 brick with a toothpick standing in the centre of its top, for
  dualarm_sim.physics.cell_scene.

  NOT A COMPLETE MODEL ON ITS OWN: the brick's mesh, its mass properties, the
  toothpick's size and the grasp site's height are generated from assets/cell.toml
  ([block], [task] grasp_height) by cell_scene.build_cell; see README.md.
  The worldbody holds the parts directly: the cell attaches them to a frame with a
  free joint (MuJoCo allows a free joint on top-level bodies only).

  Frame: origin at the centre of the bottom face, z up, x towards the marker stud's side.
-->
<mujoco model="block">
  <compiler angle="radian"/>
  <default>
    <default class="block">
      <site group="4" size="0.002" rgba="0 1 1 1"/>
      <!-- ABS on the table: MuJoCo collides the mesh by its convex hull, a box with the studs on top. -->
      <default class="brick">
        <geom type="mesh" density="0" condim="3" friction="0.8 0.005 0.0001" contype="1" conaffinity="7"
              rgba="0.8 0.08 0.06 1"/>
      </default>
      <!-- The orientation mark: a visual cap over one stud, slightly larger than the stud. -->
      <default class="marker">
        <geom type="cylinder" density="0" contype="0" conaffinity="0" group="2" rgba="1 0.85 0.1 1"/>
      </default>
      <!-- What the fingers hold: same contact model as the finger pads (see assets/al5a). -->
      <default class="toothpick">
        <geom type="cylinder" density="0" condim="6" friction="1 0.01 0.001" solref="0.004 1"
              solimp="0.95 0.99 0.0005" priority="1" contype="1" conaffinity="7" rgba="0.85 0.72 0.5 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <site name="block" class="block"/>
    <!-- Radius, and the span from the brick's top to the tip: cell.toml [block]. -->
    <geom name="toothpick" class="toothpick" size="0.001" fromto="0 0 0 0 0 0.001"/>
    <!-- On the toothpick at the grasp plane's height above the brick's bottom: cell.toml task.grasp_height. -->
    <site name="toothpick_grasp" class="block" pos="0 0 0"/>
  </worldbody>
</mujoco>
