# Offline design of the paper's configuration (Section VI): `hybrid-team design design/paper.yaml`.
# Error-state indices: leader e_0 (15) = [X_r0 (0-8); Xe (9-12); V~ (13-14)],
# follower e_j (36) = [X_rj (0-8); q~ (9-20); XR~ (21-23); V_h (24-35)].
# The paper's weights and rho are kept. The regions are the largest certified ones we measured
# (design/NOTES.md N20) that cover what the paper scenario (scenarios/paper.yaml) shows the closed
# loop; the paper's boxes (X~_e, V~_t in [-1,1], q~ in [-pi/2,pi/2], V_h in [-1,1]) are not
# certifiable (N18, N20, N21). TP model (N50): dense grids on the axes where A is nonlinear, HOSVD
# truncated at sv_tol; every vertex loop has its poles in a region valid for the 100 Hz ZOH (N49).
version: 1
reference_rate: 10.0            # A_r = -10 I, B_r = 10 I (Remark 1)
rho: 6.5                        # H-infinity attenuation level (76)
solver: auto                    # reduced LMIs with CVXOPT_KKT (structured KKT; bench/design.py)
margin: 1.0e-3                  # strict feasibility: LMI <= -margin I, W >= margin I
model_error: estimate           # Assumption IV.1 bounds from the nominal-vs-true difference (leader)
lemma_rows: matched             # Lemma 1 on the velocity rows only: 2 g g^T instead of 2I (N18)
cutting_planes: {n_init: 24, add_per_round: 64}   # all L vertices are still certified (numpy)
tp: {hull: cno, sv_tol: 3.0e-3}   # HOSVD: relative singular values <= sv_tol discarded (issue 15)
coupling:
  gain: 0.01                    # f_{j,k,i}(X_j) = gain diag(X_j) (Section VI)
  state_bound_leader: [20.0, 20.0, 4.2, 4.2, 1.5, 1.5]     # |X_0| over the region (coupling bound, N17)
  state_bound_follower_position: [20.0, 20.0, 3.7]        # |X_R|; q, V_h bounds from the region
agents:
  leader:
    model: tractor_trailer       # package parameter file (nominal; the true plant for Delta F)
    coupled_agents: 2            # N_T - 1 other leaders
    weights:                     # Q~_0 = diag(0_9, Q1, Q2), R_0
      Q1: [5.0e-3, 5.0e-3, 1.0e-3, 1.0e-3]      # 5e-3 diag(I2, 0.2 I2)
      Q2: [1.0e-3, 1.0e-3]
      R: [1.0e-3, 1.0e-3]
    # TP grid (65): affine axes (v_d, xe, ye, v~: measured) 2 points, the trigonometric ones 9 points,
    # HOSVD rank 2 of 9 kept (sv_tol 3e-3) -> L = 2^7 = 128 (issue 15)
    scheduling:
      # hitch angle of the reference: the paper path (sine, R_min 4.3 m) needs |delta_d| <= 0.05;
      # +-0.15 (turn radius 1.3 m) is certified, +-0.2 only without the gain bound (N20)
      - {name: "delta_d = phi_d0 - phi_d1", index: 3, minus_index: 2, range: [-0.15, 0.15], points: 9}
      # cruise speed 0.2 m/s; below 0.1 m/s (with v~ -0.05: actual speed 0.05) is not certifiable (N18)
      - {name: "v_d0", index: 4, range: [0.1, 0.3], points: 2}
      - {name: "xe", index: 9, range: [-1.0, 1.0], points: 2}        # trailer position errors up to 1 m
      - {name: "ye", index: 10, range: [-1.0, 1.0], points: 2}
      - {name: "phi~1", index: 11, range: [-0.3, 0.3], points: 9}    # heading errors of a few tenths
      - {name: "phi~0", index: 12, range: [-0.3, 0.3], points: 9}
      - {name: "v~", index: 13, range: [-0.05, 0.05], points: 2}     # speed error (no reversing)
    region:                      # further coordinates that vary (approximation error, Delta F)
      - {name: "phi_d1", index: 2, range: [-3.14159, 3.14159]}      # any heading (T makes A invariant)
      - {name: "dphi_d0", index: 5, range: [-0.3, 0.3]}             # paper path: |omega_d| <= 0.05
      - {name: "dphi_d1", index: 6, range: [-0.3, 0.3]}
      - {name: "dv_d0", index: 7, range: [-0.1, 0.1]}               # speed ramps: |dv_d| <= 0.075
      - {name: "ddphi_d0", index: 8, range: [-0.1, 0.1]}
      - {name: "w~", index: 14, range: [-0.1, 0.1]}                 # yaw-rate error
    # Delta f~ vanishes at rest (friction, H(V) are zero at V = 0) and depends on the velocities and
    # the feed-forward accelerations only: Delta F acts on [v_d, omega_d, dv_d, ddphi_d, v~, w~] (N20)
    model_error_coordinates: [4, 5, 7, 8, 13, 14]
    # Re(lambda) < -0.03 and |lambda + 50| < 49.97 (|lambda| < 1/h for the 100 Hz zero-order hold, N49)
    pole_region: {min_decay: 0.03, sample_time: 0.01}
    # W block-diagonal between X_r and the errors: K has no X_r columns, so no reference-speed bias (N52)
    decouple_reference: true
  follower:
    model: biped
    coupled_agents: 5            # N_i - 1 other followers of the team
    # Delta f~(0) != 0 (gravity of the +-10 % masses) and Delta eps = 2.3 > 1/sqrt(2): no Assumption
    # IV.1 bound exists, (76) is infeasible with `estimate` (N20); nominal design
    model_error: zero
    weights:                     # Q~_j = diag(0_9, Qbar1 (on q~), Q2 (on XR~), 0_12), R_j
      Q1: [0, 0, 0, 0, 0, 0, 0, 0, 1.0e-5, 1.0e-5, 1.0e-5, 1.0e-5]   # Qbar1 = M^T 1e-5 I4 M
      Q2: [1.0e-6, 1.0e-6, 1.0e-6]
      R: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]
    # hip pitch / knee: 5 points, HOSVD rank 2 of 5 (sv_tol 1e-2); v_leg x, dphi_d affine -> L = 128
    scheduling:
      # around q* (N9, N15); the gait reaches 0.4-0.5 rad in hip pitch/knee (N22): a +-0.5 box is
      # certified at its vertices but not off them (N20), so it is not claimed
      - {name: "hip pitch L (q~5)", index: 13, range: [-0.2, 0.2], points: 5, sv_tol: 1.0e-2}
      - {name: "hip pitch R (q~6)", index: 14, range: [-0.2, 0.2], points: 5, sv_tol: 1.0e-2}
      - {name: "knee L (q~7)", index: 15, range: [-0.3, 0.3], points: 5, sv_tol: 1.0e-2}
      - {name: "knee R (q~8)", index: 16, range: [-0.3, 0.3], points: 5, sv_tol: 1.0e-2}
      # stance sweep (-0.3 m/s) to the gait's swing-foot peak (~1.1-1.5 m/s at 0.2-0.3 m/s, from the
      # GaitParams of N22)
      - {name: "v_leg x L", index: 24, range: [-0.3, 1.5], points: 2}
      - {name: "v_leg x R", index: 28, range: [-0.3, 1.5], points: 2}
      # frame rate of XR~ (N19): unscheduled it breaks the certificate off the vertices (N20)
      - {name: "dphi_d", index: 5, range: [-0.3, 0.3], points: 2}
    region:
      - {name: "dx_d", index: 3, range: [-0.3, 0.3]}       # reference velocity, world frame
      - {name: "dy_d", index: 4, range: [-0.3, 0.3]}
      - {name: "hip yaw L (q~1)", index: 9, range: [-0.1, 0.1]}   # +-0.2 with hip pitch/roll at their
      - {name: "hip yaw R (q~2)", index: 10, range: [-0.1, 0.1]}  # bounds leaves the certified set (N20)
      - {name: "hip roll L (q~3)", index: 11, range: [-0.1, 0.1]}
      - {name: "hip roll R (q~4)", index: 12, range: [-0.1, 0.1]}
      - {name: "phi_d", index: 2, range: [-3.14159, 3.14159]}
      - {name: "ankle L (q~9..12)", index: 17, range: [-0.2, 0.2]}
      - {name: "ankle R", index: 18, range: [-0.2, 0.2]}
      - {name: "XR~ x", index: 21, range: [-1.0, 1.0]}     # planar error up to 1 m
      - {name: "XR~ y", index: 22, range: [-1.0, 1.0]}
      - {name: "XR~ phi", index: 23, range: [-0.3, 0.3]}   # heading error
      - {name: "v_leg y L", index: 25, range: [-0.3, 0.3]}
      - {name: "v_leg z L", index: 26, range: [-0.4, 0.4]} # swing lift (A does not depend on it)
      - {name: "w_leg L", index: 27, range: [-0.2, 0.2]}
      - {name: "v_leg y R", index: 29, range: [-0.3, 0.3]}
      - {name: "v_leg z R", index: 30, range: [-0.4, 0.4]}
      - {name: "w_leg R", index: 31, range: [-0.2, 0.2]}
      # the ankle rates: A does not depend on them at all (measured to 1e-10, N52), so their box only
      # sets the coupling bound; +-8 covers the gait (up to 6.6 rad/s measured)
      - {name: "qdot ankle 1", index: 32, range: [-8.0, 8.0]}
      - {name: "qdot ankle 2", index: 33, range: [-8.0, 8.0]}
      - {name: "qdot ankle 3", index: 34, range: [-8.0, 8.0]}
      - {name: "qdot ankle 4", index: 35, range: [-8.0, 8.0]}
    # the 8 task joints (hip yaw/roll/pitch, knee) are scheduling parameters, not LMI states: with
    # them (76) is infeasible for every rho (3 uncontrollable neutral modes, N21)
    lmi_exclude: [9, 10, 11, 12, 13, 14, 15, 16]
    # Re(lambda) < -0.03 and |lambda + 50| < 49.97 (|lambda| < 1/h for the 100 Hz zero-order hold, N49)
    pole_region: {min_decay: 0.03, sample_time: 0.01}
    # H2 only: W <= 1000 I, a floor on the gains; without it the H2 optimum leaves the position errors with
    # weak feedback and every follower falls under the 60 s load (N51)
    w_max: {h2: 1000.0}
    # H-inf keeps the gain bound (W >= 1/(min R * 100) I): with the pole region alone ||K|| = 213 and
    # the bipeds fall when the reference stops for 2.6 s (tests/test_closed_loop.py), with it they do not (N52)
    max_gain: {hinf: 100.0}
