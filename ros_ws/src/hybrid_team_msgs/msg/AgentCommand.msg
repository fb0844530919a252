# Actuator torques U = tau_inv + tau_fb of one agent (46)/(47).
std_msgs/Header header
string agent_id
uint64 step                 # the step of the AgentState this command answers
float64[] torque            # 2 wheel torques (leader) or 12 joint torques (follower) [N m]
