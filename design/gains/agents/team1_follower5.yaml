agent_id: team1/follower5
agent_type: follower
gains:
  hinf:
    file: ../follower_hinf.npz
    sha256: ed12499edf6c27161d75f78ce861a496e57f47a46587e88884618edf4994a6e9
  h2:
    file: ../follower_h2.npz
    sha256: 3933c4377fd08a06d619415082227a508c511eac1a30529c3ac6afc88f6118fc
