<!-- A flat plate in front of the UR5 (world frame = robot base frame, z up), tilted 3°
     about world y (its top rises towards +x): the surface normal is not world z, so a
     force controller must follow the task frame. Top surface centre at (0.50, 0.10,
     0.235) m at rest (site `plate_top`, z out of the surface).
     Contact compliance in N/m: the plate (2 kg) rides on a slide joint along its normal
     with a spring (stiffness 20 kN/m, damping ratio ~0.25, spring reference offset so the
     plate's weight does not sag it); the ball-plate contact itself is stiff (solref time
     constant 1 ms). MuJoCo's solref stiffness is per unit effective mass, so a soft solref
     alone does not give a contact stiffness in N/m. Friction: the tool ball's (priority 1,
     μ = 0.05). A 0.2 kg plate stick-slipped on that friction (±3 N at a 2 mm spatial period);
     2 kg does not. -->
<mujoco model="plate">
  <worldbody>
    <body name="plate_mount" pos="0.5 0.1 0.225" euler="0 -3 0">
      <site name="plate_top" pos="0 0 0.01" size="0.01"/>
      <body name="plate">
        <joint name="plate_spring" type="slide" axis="0 0 1" stiffness="20000" damping="100"
               springref="0.00098"/>
        <geom name="plate_surface" type="box" size="0.2 0.2 0.01" mass="2.0"
              solref="0.001 1" rgba="0.5 0.6 0.7 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
