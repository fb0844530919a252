"""models/roles.py's sizes are the models' (one definition, checked against the source of truth)."""
from hybrid_team_control.models import biped, roles, tractor_trailer


def test_role_sizes_are_the_models():
    assert roles.STATE_SIZE == {"leader": tractor_trailer.N_STATE, "follower": biped.N_STATE}
    assert roles.TORQUE_SIZE == {"leader": tractor_trailer.N_U, "follower": biped.N_U}
    assert roles.ROLES == ("leader", "follower")
