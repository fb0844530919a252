agent_id: team2/leader
agent_type: leader
gains:
  hinf:
    file: ../leader_hinf.npz
    sha256: da2a59b659d0833a2455c5c8bb7e1278ef5e666f3d684a9f82634cf922ab84a1
  h2:
    file: ../leader_h2.npz
    sha256: 61801b8a40091bf0348c1abde95c7a9bafe4f139747e03dd2d16c5dff704477d
