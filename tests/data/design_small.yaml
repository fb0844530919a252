# A reduced design (leader only, small region) that the test suite runs end to end.
version: 1
reference_rate: 10.0
rho: 6.5
solver: CLARABEL
margin: 1.0e-3
model_error: zero               # nominal design; `estimate` is infeasible here (see the test)
coupling:
  gain: 0.01
  state_bound_leader: [5.0, 5.0, 3.2, 3.2, 0.5, 1.0]
  state_bound_follower_position: [5.0, 5.0, 3.2]
agents:
  leader:
    model: tractor_trailer
    coupled_agents: 2
    weights:
      Q1: [5.0e-3, 5.0e-3, 1.0e-3, 1.0e-3]
      Q2: [1.0e-3, 1.0e-3]
      R: [1.0e-3, 1.0e-3]
    scheduling:
      - {name: "v_d0", index: 4, range: [0.2, 0.3], points: 2}
      - {name: "phi~1", index: 11, range: [-0.1, 0.1], points: 3}
      - {name: "v~", index: 13, range: [-0.02, 0.02], points: 2}
