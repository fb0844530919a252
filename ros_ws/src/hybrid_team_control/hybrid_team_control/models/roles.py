"""The two agent roles and their sizes, defined once (light: the scenario loader and the launch file
import this without the models): a leader is the tractor-trailer, X_0 in R^6 (23), 2 wheel torques;
a follower the biped, X_j in R^27 (24), 12 joint torques (tests/test_roles.py checks them against
the models' N_STATE and N_U)."""
LEADER, FOLLOWER = "leader", "follower"
ROLES = (LEADER, FOLLOWER)
STATE_SIZE = {LEADER: 6, FOLLOWER: 27}
TORQUE_SIZE = {LEADER: 2, FOLLOWER: 12}
