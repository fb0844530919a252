# Batched AgentState: the plant simulator's states of one team's agents at one step
# (processes.topics: per_team, on /team<i>/states; design/NOTES.md N27). Each element is exactly the
# AgentState that processes.topics: per_agent publishes on /<agent_id>/... .
std_msgs/Header header      # stamp = simulated time of the step
AgentState[] states
