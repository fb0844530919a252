# 12-joint biped (follower) parameters: Table 2 of the paper, SI units.
# Link i (1..12) is the body moved by joint i; odd = left leg, even = right leg.
# Per leg the chain is  hip yaw (1/2) - hip roll (3/4) - hip pitch (5/6) - knee (7/8)
#                       - ankle pitch (9/10) - ankle roll (11/12); see design/NOTES.md.
link_lengths:        # Table 2(c) [m]
  L1: 0.035          # lateral offset body -> hip
  L2: 0.0907         # body COM_0 -> hip yaw axis (down)
  L3: 0.0285         # hip yaw -> hip roll/pitch (down)
  L4: 0.11           # thigh
  L5: 0.11           # shank
  L6: 0.0305         # ankle -> sole
masses: [6.869, 0.243, 0.243, 1.405, 1.405, 3.095, 3.095, 2.401, 2.401, 1.045, 1.045, 0.233, 0.233]
# Table 2(a): rotational inertia about each link's COM, scale * Pos(Ixx, Iyy, Izz, Ixy, Ixz, Iyz)
inertias:
  - [1.0e-2, [3.603, 2.21, 3.82, 0, 0, 0]]
  - [1.0e-4, [2, 10, 9, 0, 0, 0]]
  - [1.0e-4, [2, 10, 9, 0, 0, 0]]
  - [1.0e-4, [6, 17, 17, 0, 0, 0]]
  - [1.0e-4, [6, 17, 17, 0, 0, 0]]
  - [1.0e-4, [433, 404, 56, 3, 29, -20]]
  - [1.0e-4, [433, 404, 56, -3, 29, 20]]
  - [1.0e-4, [197, 196, 57, 3, -29, -14]]
  - [1.0e-4, [197, 196, 57, -3, 29, 14]]
  - [1.0e-4, [6, 17, 17, 0, 0, 0]]
  - [1.0e-4, [6, 17, 17, 0, 0, 0]]
  - [1.0e-5, [22, 99, 91, 0, -0.1, 0]]
  - [1.0e-5, [22, 99, 91, 0, -0.1, 0]]
# Table 2(b): COM of links 1..12 in the body frame COM_0, neutral posture (all joints zero).
coms:
  - [-0.017, 0.035, -0.1157]
  - [-0.017, -0.035, -0.1157]
  - [-0.073, 0.035, -0.1192]
  - [-0.073, -0.035, -0.1192]
  - [0.017, 0.028, -0.3392]
  - [0.017, -0.028, -0.3392]
  - [-0.007, 0.035, -0.3972]
  - [-0.007, -0.031, -0.3972]
  - [-0.016, 0.037, -0.4177]
  - [-0.016, -0.037, -0.4177]
  - [-0.075, 0.035, -0.5222]
  - [-0.075, -0.035, -0.5222]
gravity: [0.0, 0.0, -9.81]
joint_viscous_friction: 0.0      # [N m s/rad] nominal model: none
# Operating posture (Assumption II.B.1: knees bent keep J_b well conditioned), paper joint order.
standing_posture: [0, 0, 0, 0, -0.5, -0.5, 1.0, 1.0, -0.5, -0.5, 0, 0]
# Stance weighting of G (16): width of the smooth switch on the ankle height difference [m].
stance_switch_width: 0.005
# Mechanical joint stops (NOTES N53), paper joint order, well outside the walking range (the 170 s
# paper run spans hip roll +-0.34, hip pitch [-0.91, -0.11], knee [0.74, 1.34]) and inside the set
# where the task Jacobian J_b of (15) is regular: the knee off 0 and pi, the hip roll off +-pi/2,
# and the thigh-shank direction hip pitch + knee/2 off +-pi/2 (a horizontal leg puts the ankle on
# the hip-roll axis); here it stays within [-1.15, 1.25]. Beyond a limit the joint meets a
# spring-damper of natural frequency `frequency` [rad/s] and damping ratio `damping_ratio` on the
# joint's own inertia M_ii at the standing posture.
joint_stops:
  lower: [-0.8, -0.8, -0.7, -0.7, -1.3, -1.3, 0.3, 0.3, -1.6, -1.6, -0.7, -0.7]
  upper: [0.8, 0.8, 0.7, 0.7, 0.3, 0.3, 1.9, 1.9, 0.5, 0.5, 0.7, 0.7]
  frequency: 80.0
  damping_ratio: 1.0
true_plant:
  relative_mismatch: 0.10
  seed: 2
  joint_viscous_friction: 0.05
