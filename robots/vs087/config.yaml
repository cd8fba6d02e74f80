# Denso VS-087 (RC8, b-CAP slave mode). URDF: our kinematic model (robots/vs087/vs087.urdf),
# joint origins, ranges, speeds and accelerations from DENSO's vs087 description and
# moveit joint_limits.yaml. Link masses in the URDF are estimates.
name: vs087
urdf: vs087.urdf
frames:
  base: base_link        # controller world frame
  flange: flange         # flange face (= J6 origin), z out of the flange
joints: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6]
command_interface: position   # b-CAP slvMove, joint targets
control_period_s: 0.002       # the seed's 2 ms; public drivers default to 8 ms (configurable)
limits:
  position_lower: [-2.967, -1.745, -2.374, -4.712, -2.094, -6.283]  # [rad]
  position_upper: [ 2.967,  2.356,  2.670,  4.712,  2.094,  6.283]  # [rad]
  velocity: [3.142, 2.880, 3.456, 4.320, 4.320, 6.912]              # [rad/s]
  acceleration: [11.40, 9.70, 10.97, 11.84, 11.14, 14.04]           # [rad/s²]
home: [0.0, 0.3, 1.4, 0.0, 1.441593, 0.0]   # tool pointing down, in front (J2+J3+J5 = π)
ft_sensor:
  pose_in_flange: {xyz: [0.0, 0.0, 0.0375], rpy: [0.0, 0.0, 0.0]}  # same block as ur5
  rate_hz: 500.0                 # Weiss KMS40 in the seed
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
  timestep: 0.0005               # [s] 4 steps per control period
  servo_kp: [20000, 20000, 15000, 5000, 4000, 2000]   # [N·m/rad] stiff industrial servos
  servo_kv: [400, 400, 300, 100, 80, 40]              # [N·m·s/rad] kp/50
  armature: [0.5, 0.5, 0.3, 0.1, 0.1, 0.05]           # [kg·m²]
  seed: 0
