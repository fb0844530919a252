# Batched AgentCommand: the commands of one controller process for the agents of one team it hosts, at one step
# (processes.topics: per_team, on /team<i>/commands; design/NOTES.md N27). Each element is exactly the
# AgentCommand that processes.topics: per_agent publishes on /<agent_id>/... .
std_msgs/Header header      # stamp = simulated time of the step
AgentCommand[] commands
