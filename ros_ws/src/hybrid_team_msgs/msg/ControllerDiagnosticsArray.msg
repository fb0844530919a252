# Batched ControllerDiagnostics: the per-step diagnostics of one controller process for the agents of one team it hosts
# (processes.topics: per_team, on /team<i>/diagnostics; design/NOTES.md N27). Each element is exactly the
# ControllerDiagnostics that processes.topics: per_agent publishes on /<agent_id>/... .
std_msgs/Header header      # stamp = simulated time of the step
ControllerDiagnostics[] diagnostics
