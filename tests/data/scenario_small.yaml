# Reduced scenario for the test suite: 2 teams x (1 tractor-trailer + 2 bipeds), 12 s.
version: 1
name: small
duration: 12.0
seed: 11
rates: {control: 100.0, integration_step: 0.005, reference_lookahead: 20}
lockstep: {mode: lockstep, timeout: 2.0, start_timeout: 90.0}
gains: {dir: design/gains, kind: hinf}
plant: {model_mismatch: true}
disturbance:
  variance: 0.01
  channels: velocity
  steps: [{start: 6.0, end: 7.0, value: -0.2}]
coupling: {gain: 0.01, channels: velocity}
initial_error:
  leader: [0.15, -0.1, 0.05, 0.05, 0.0, 0.0]
  follower: [0.1, -0.05, 0.05]
formation:
  leader_path:
    type: waypoints
    points: [[0, 0], [2, 0.3], [4, -0.2], [6, 0.3], [8, 0]]
    speed: 0.15
    ramp_time: 2.0
  duration: 60.0
  offset_transition_time: 4.0
  teams:
    - followers:
        - {offset: [-0.6, 0.5]}
        - {offset: [-0.6, -0.5]}
    - leader_offset: [0.0, 2.0]
      followers:
        - {offset: [-0.6, 0.5]}
        - {offset: [[0, [-0.6, -0.5]], [6, [-0.9, -0.3]]]}
