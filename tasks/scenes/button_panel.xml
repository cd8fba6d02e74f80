<!-- A front panel with 9 push buttons (seed §3.4), a 3 x 3 grid at 40 mm pitch.

     Frames (world = robot base frame, z up). Body `button_panel` is the panel frame: origin
     at the centre of the plate's top surface, z out of the plate. Its position here is a
     default; qp_cobot.sim.buttons.place_panel() moves it in front of a robot before a run.

     Button i (i = 0..8, row-major: i = 3 * row + col, row along +x, col along +y) is body
     `button_i` with the slide joint `button_i_joint` (axis -z: qpos = depression [m],
     0 at rest, hard stop at 3 mm where the button bottoms out) and the square cap
     geom `button_i_cap` (16 mm x 16 mm, its top 5 mm above the plate at rest). Site
     `button_i_top` marks the centre of the cap's top at rest. The range's upper end (1 mm
     above rest) is never reached: at rest the cap floats at 0 on its spring, so no joint
     limit is active (cheaper physics) until the button bottoms out.

     The force profile (rise, snap, bottom out) is not a MuJoCo element: it is applied per
     physics step by qp_cobot.sim.buttons.ButtonPanel from the custom data below:
       button_click_force_n   true click (actuation) force of each button [N] = the profile's
                              peak, the ground truth for evaluation
       button_profile_x_mm    depression knots [mm]
       button_profile_ratio   spring force at the knots / click force (piecewise linear):
                              a preload of 0.35 taken up within the first 0.1 mm (a stiff
                              seat instead of a stop), peak 1.0 at 1.5 mm (the click), snap
                              down to 0.40 at 1.8 mm, rising again to 0.55 at the 3 mm
                              hard stop
     The caps' weight is compensated (gravcomp) so the profile is the force needed.
     Caps use geom priority 2 so their contact parameters (low friction like the tool's ball,
     a stiff solref) are the ones used against the tool's ball. -->
<mujoco model="button_panel">
  <custom>
    <numeric name="button_click_force_n" data="4.0 4.7 5.5 6.2 7.0 7.8 8.5 9.3 10.0"/>
    <numeric name="button_profile_x_mm" data="0.0 0.1 1.5 1.8 3.0"/>
    <numeric name="button_profile_ratio" data="0.0 0.35 1.0 0.40 0.55"/>
  </custom>
  <default>
    <default class="button">
      <joint type="slide" axis="0 0 -1" limited="true" range="-0.001 0.003" damping="1.0"
             armature="0" solreflimit="0.002 1" solimplimit="0.95 0.99 0.0005"/>
      <geom type="box" size="0.008 0.008 0.005" priority="2" friction="0.05 0.005 0.0001"
            solref="0.002 1" solimp="0.95 0.99 0.0005" rgba="0.85 0.15 0.1 1"/>
    </default>
  </default>
  <contact>
    <!-- the caps sit in the plate's openings -->
    <exclude body1="button_panel" body2="button_0"/>
    <exclude body1="button_panel" body2="button_1"/>
    <exclude body1="button_panel" body2="button_2"/>
    <exclude body1="button_panel" body2="button_3"/>
    <exclude body1="button_panel" body2="button_4"/>
    <exclude body1="button_panel" body2="button_5"/>
    <exclude body1="button_panel" body2="button_6"/>
    <exclude body1="button_panel" body2="button_7"/>
    <exclude body1="button_panel" body2="button_8"/>
  </contact>
  <worldbody>
    <body name="button_panel" pos="0.5 0 0.15">
      <geom name="panel_plate" type="box" size="0.08 0.08 0.005" pos="0 0 -0.005"
            friction="0.3 0.005 0.0001" rgba="0.25 0.25 0.3 1"/>
      <site name="panel_top" pos="0 0 0" size="0.004"/>
      <body name="button_0" pos="-0.04 -0.04 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_0_joint" class="button"/>
        <geom name="button_0_cap" class="button"/>
        <site name="button_0_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_1" pos="-0.04 0 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_1_joint" class="button"/>
        <geom name="button_1_cap" class="button"/>
        <site name="button_1_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_2" pos="-0.04 0.04 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_2_joint" class="button"/>
        <geom name="button_2_cap" class="button"/>
        <site name="button_2_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_3" pos="0 -0.04 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_3_joint" class="button"/>
        <geom name="button_3_cap" class="button"/>
        <site name="button_3_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_4" pos="0 0 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_4_joint" class="button"/>
        <geom name="button_4_cap" class="button"/>
        <site name="button_4_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_5" pos="0 0.04 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_5_joint" class="button"/>
        <geom name="button_5_cap" class="button"/>
        <site name="button_5_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_6" pos="0.04 -0.04 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_6_joint" class="button"/>
        <geom name="button_6_cap" class="button"/>
        <site name="button_6_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_7" pos="0.04 0 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_7_joint" class="button"/>
        <geom name="button_7_cap" class="button"/>
        <site name="button_7_top" pos="0 0 0.005" size="0.002"/>
      </body>
      <body name="button_8" pos="0.04 0.04 0" gravcomp="1">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="button_8_joint" class="button"/>
        <geom name="button_8_cap" class="button"/>
        <site name="button_8_top" pos="0 0 0.005" size="0.002"/>
      </body>
    </body>
  </worldbody>
</mujoco>
