# A small follower-only design (biped) for the gait closed-loop test (tests/test_gait.py, N22).
# The 8 task-joint coordinates of q~ (e[9:17]) are scheduling parameters, not LMI states
# (lmi_exclude): the gait keeps the legs bounded; K has zero columns there.
version: 1
reference_rate: 10.0
rho: 6.5
solver: CVXOPT
margin: 1.0e-3
model_error: zero
lemma_rows: matched
coupling:
  gain: 0.01
  state_bound_leader: [20.0, 20.0, 4.2, 4.2, 1.5, 1.5]
  state_bound_follower_position: [20.0, 20.0, 3.7]
agents:
  follower:
    model: biped
    coupled_agents: 5
    weights:
      Q1: [0, 0, 0, 0, 0, 0, 0, 0, 1.0e-5, 1.0e-5, 1.0e-5, 1.0e-5]
      Q2: [1.0e-6, 1.0e-6, 1.0e-6]
      R: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]
    scheduling:
      - {name: "knee L", index: 15, range: [-0.1, 0.1], points: 2}
      - {name: "v_leg x L", index: 24, range: [-0.1, 0.1], points: 2}
    region: []
    lmi_exclude: [9, 10, 11, 12, 13, 14, 15, 16]
    max_gain: 100.0
