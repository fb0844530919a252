# Batched InjectedTerms: ground truth the plant simulator injected into one team's agents during one step
# (processes.topics: per_team, on /team<i>/injected; design/NOTES.md N27). Each element is exactly the
# InjectedTerms that processes.topics: per_agent publishes on /<agent_id>/... .
std_msgs/Header header      # stamp = simulated time of the step
InjectedTerms[] injected
