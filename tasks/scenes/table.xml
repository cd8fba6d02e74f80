<!-- A flat table in front of the robot (world frame = robot base frame, z up).
     Top surface at z = 0.20 m, 0.8 m x 1.2 m, centred at x = 0.5 m. Site `table_top` marks
     the centre of the top surface (z out of the surface). Contact stiffness is set by the
     geom's solref (time constant [s], damping ratio). -->
<mujoco model="table">
  <worldbody>
    <body name="table" pos="0.5 0 0.175">
      <geom name="table_surface" type="box" size="0.4 0.6 0.025" friction="0.8 0.005 0.0001"
            solref="0.005 1" rgba="0.6 0.5 0.4 1"/>
      <site name="table_top" pos="0 0 0.025" size="0.01"/>
    </body>
  </worldbody>
</mujoco>
