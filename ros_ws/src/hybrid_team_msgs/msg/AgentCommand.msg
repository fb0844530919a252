# Actuator torques U = tau_inv + tau_fb of one agent (46)/(47).
std_msgs/Header header
uint32 run_id               # the node set's run (design/NOTES.md N40): messages of another run are dropped and counted; 0 = no run identity
string agent_id
uint64 step                 # the step of the AgentState this command answers
float64[] torque            # 2 wheel torques (leader) or 12 joint torques (follower) [N m]
