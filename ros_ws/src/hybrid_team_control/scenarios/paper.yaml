# The paper's scenario (Section VI): three hybrid teams, each one tractor-trailer leader and six
# biped followers; team 1's leader tracks r_{0,1}(t) for t_f = 170 s, the other leaders keep
# time-varying offsets d_{0,2}, d_{0,3}; the formation changes shape at 80 s; follower 1 of team 1
# pre-plans a detour around an obstacle on its route. `hybrid-team demo` runs it; choices the paper
# leaves open are in design/NOTES.md (N23-N25).
version: 1
name: paper-section-vi
duration: 170.0
seed: 2026
rates:
  control: 100.0              # Hz, lock-step control period 10 ms
  integration_step: 0.01      # s, RK4, one step per control period (N23)
  reference_lookahead: 20     # leader_reference publishes 20 steps ahead of /clock (N24)
lockstep: {mode: lockstep, timeout: 2.0, start_timeout: 120.0}
gains: {dir: design/gains, kind: hinf}
plant:
  model_mismatch: true        # the true plant: +-10 % masses/inertias, viscous friction
  divergence_bound: 1.0e4     # a state entry beyond it: the agent has diverged, frozen and reported (N25)
disturbance:
  variance: 0.1               # Gaussian, zero mean (Section VI)
  channels: velocity          # the velocity rows of (25)/(26) (N23)
  steps:                      # the sudden load of Figs. 11-13
    - {start: 60.0, end: 65.0, value: -0.2}
coupling:
  gain: 0.01                  # f(X) = 0.01 diag(X) (Section VI)
  channels: velocity          # N23
initial_error:
  leader: [0.3, -0.3, 0.1, 0.1, 0.0, 0.0]     # trailer x, y, phi_1, phi_0, v, dphi_0
  follower: [0.2, -0.2, 0.05]                 # x_R, y_R, phi_R
processes: {agents_per_process: 7, simulators: single, topics: per_team}   # one controller process per team (composition; N25); one array message per team and step (N27, N32)
gait: {position_gain: 0.5}   # followers walk at xdot_d - 0.5 (X_R - X_d) (N29; 0: the gait of N22)
formation:
  leader_path:
    type: sine
    length: 34.0
    amplitude: 1.0
    wavelength: 16.0
    speed: 0.15
    ramp_time: 5.0
  duration: 170.0
  offset_transition_time: 20.0   # slow enough that no leader reference reverses (N20/N25)
  detour_margin: 0.15
  obstacles:
    - {center: [9.2, -0.4], radius: 0.3}
  teams:
    - followers: &followers       # two columns behind the trailer -> a wider wedge at 80 s
        - {offset: {frame: leader, keyframes: [[0, [-0.8, 0.7]], [80, [-0.6, 1.2]]]}}
        - {offset: {frame: leader, keyframes: [[0, [-0.8, -0.7]], [80, [-0.6, -1.2]]]}}
        - {offset: {frame: leader, keyframes: [[0, [-1.6, 0.7]], [80, [-1.4, 1.3]]]}}
        - {offset: {frame: leader, keyframes: [[0, [-1.6, -0.7]], [80, [-1.4, -1.3]]]}}
        - {offset: {frame: leader, keyframes: [[0, [-2.4, 0.7]], [80, [-2.2, 1.2]]]}}
        - {offset: {frame: leader, keyframes: [[0, [-2.4, -0.7]], [80, [-2.2, -1.2]]]}}
    - leader_offset: [[0, [0.0, 5.0]], [80, [-0.5, 4.0]]]
      followers: *followers
    - leader_offset: [[0, [0.0, -5.0]], [80, [-0.5, -4.0]]]
      followers: *followers
