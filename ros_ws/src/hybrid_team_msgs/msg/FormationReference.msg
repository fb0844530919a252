# Broadcast by leader_reference: team 1 leader's ideal trajectory sample r_{0,1}(t) (27),
# and every agent's current offset (29)/(30).
std_msgs/Header header
uint32 run_id               # the node set's run (design/NOTES.md N40): messages of another run are dropped and counted; 0 = no run identity
float64[] r01               # r_{0,1}(t) in R^9
AgentOffset[] offsets
