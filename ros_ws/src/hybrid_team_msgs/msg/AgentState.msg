# State of one agent, published by the plant simulator (ground truth of the true plant).
uint8 ROLE_LEADER=0
uint8 ROLE_FOLLOWER=1
uint8 STATUS_INTEGRATED=0     # integrated over the last step with the agent's command of that step
uint8 STATUS_FROZEN=1         # diverged or failed: the simulator holds the last in-range state (N25 g)
uint8 STATUS_HELD=2           # integrated with the previous torque held: no command (lost controller, timeout, lossy link)
uint8 STATUS_FALLBACK=3       # integrated with the safe input: controller lost longer than failure.hold_steps (N39)

std_msgs/Header header      # stamp = simulated time; frame_id = "world"
uint32 run_id               # the node set's run (design/NOTES.md N40): messages of another run are dropped and counted; 0 = no run identity
string agent_id             # e.g. "team1/leader", "team1/follower3"
uint16 team                 # 1-based team index i
uint16 index                # 0 for the leader, j = 1..N_i for followers
uint8 role
uint64 step                 # lock-step control step this state opens
uint8 status                # how the agent reached this state: one of STATUS_* above
float64[] state             # X_0 in R^6 (23) or X_j in R^27 (24) [m, rad, m/s, rad/s]
