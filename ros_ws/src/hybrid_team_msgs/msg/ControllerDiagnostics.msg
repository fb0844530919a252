# Per-step diagnostics of one agent controller.
std_msgs/Header header
uint32 run_id               # the node set's run (design/NOTES.md N40): messages of another run are dropped and counted; 0 = no run identity
string agent_id
uint64 step                 # the step of the AgentState this answers
float64[] tracking_error    # X~ of (31)/(38): the plant-state part of e, in the error coordinates [m, rad, m/s, rad/s]
float64 position_error      # Euclidean planar position error [m]
float64[] reference_state   # X_r of (27)/(28), integrated by the controller
float64[] error_state       # e~ of (43)/(44), the LPV state the PDC law (69) acts on
float64[] feedback          # u of (69)
float64 compute_time_us     # wall time of the control step [us]
float64 compute_cpu_us      # CPU time of the controller thread during the step (without preemption) [us]
uint32 dropped_inputs       # malformed or stale messages dropped so far
uint32 lost_inputs          # states that never arrived (gaps in the step sequence) so far
uint32 stale_reference_steps   # control steps computed with the latest earlier reference (its sample for t_k missing after the wait, N24) so far
