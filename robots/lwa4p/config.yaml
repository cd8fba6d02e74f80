# Schunk Powerball LWA 4P (CANopen). URDF: our kinematic model (robots/lwa4p/lwa4p.urdf),
# geometry from ipa320 schunk_description, ranges from larics schunk_lwa4p_ros.
# Speed: 1.26 rad/s, the datasheet value with nominal load. Acceleration limits are not
# published: 4 rad/s² is our choice. Link masses in the URDF are estimates.
name: lwa4p
urdf: lwa4p.urdf
frames:
  base: base_link        # controller world frame
  flange: flange         # flange face, 0.0837 m beyond the wrist centre, z out of the flange
joints: [arm_1_joint, arm_2_joint, arm_3_joint, arm_4_joint, arm_5_joint, arm_6_joint]
command_interface: velocity   # joint velocity, as the seed did
control_period_s: 0.010       # 100 Hz (the seed)
limits:
  position_lower: [-2.947, -2.947, -2.694, -2.947, -2.947, -2.947]  # [rad]
  position_upper: [ 2.947,  2.947,  2.694,  2.947,  2.947,  2.947]  # [rad]
  velocity: [1.26, 1.26, 1.26, 1.26, 1.26, 1.26]                    # [rad/s]
  acceleration: [4.0, 4.0, 4.0, 4.0, 4.0, 4.0]                      # [rad/s²]
home: [0.0, -0.2, 1.6, 0.0, 1.341593, 0.0]  # tool pointing down, in front (J2 about -y: -J2+J3+J5 = π)
ft_sensor:
  pose_in_flange: {xyz: [0.0, 0.0, 0.0375], rpy: [0.0, 0.0, 0.0]}  # same block as ur5
  rate_hz: 100.0
  noise_force_std: 0.1           # [N]   (sim)
  noise_torque_std: 0.005        # [N·m] (sim)
  offset_force: [1.2, -0.8, 2.5] # [N]   constant bias (sim)
  offset_torque: [0.05, 0.03, -0.02]  # [N·m] (sim)
tool:                            # the teaching handle ending in a ball transfer unit
  mass: 0.8                      # [kg]
  com_in_sensor: [0.0, 0.0, 0.06]           # [m]
  tcp_in_sensor: {xyz: [0.0, 0.0, 0.132], rpy: [0.0, 0.0, 0.0]}  # ball centre
  handle_length: 0.12            # [m]
  handle_radius: 0.018           # [m]
  ball_radius: 0.012             # [m]
sim:
  timestep: 0.0005               # [s] 20 steps per control period
  servo_kp: [20000, 20000, 10000, 5000, 3000, 2000]   # [N·m/rad]
  servo_kv: [400, 400, 200, 100, 60, 40]              # [N·m·s/rad] kp/50
  armature: [0.3, 0.3, 0.2, 0.1, 0.05, 0.05]          # [kg·m²]
  seed: 0
