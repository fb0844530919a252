# Ground truth of what the plant simulator injected into one agent during a step.
std_msgs/Header header
uint32 run_id               # the node set's run (design/NOTES.md N40): messages of another run are dropped and counted; 0 = no run identity
string agent_id
uint64 step
float64[] disturbance       # v of (25)/(26) (state-derivative channel)
float64[] coupling          # sum_k f_{j,k,i}(X_j) X_k of (25)/(26)
