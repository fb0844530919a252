"""The run a node belongs to (NOTES N40): every AgentState, AgentCommand, FormationReference,
ControllerDiagnostics and InjectedTerms carries `run_id`, the node set's run. A node drops and
counts what arrives from another run, so that a stray node of another node set on the same ROS
domain cannot feed it (the lock-step never waits on, nor takes, another run's command).

`hybrid-team launch` and the ROS 2 launch files draw one id per run (`new_run_id`) and give it to
every node as the parameter `run_id`. A node started alone without it (`run_id` 0):
- a controller binds to the run of the first identified message it accepts (so it can join a
  launched set);
- a simulator or reference broadcaster stamps 0 ("no run identity") and accepts every run;
- a 0 in a received message is accepted where `unidentified_ok` (a reference broadcaster started
  alone), refused otherwise once the node is bound.
"""
from __future__ import annotations

import secrets

RUN_ID_MAX = 2 ** 31 - 1          # fits the int64 ROS parameter and the uint32 message field


def new_run_id() -> int:
    """A fresh run id, 1 .. 2^31 - 1 (two runs collide with probability ~5e-10)."""
    return 1 + secrets.randbelow(RUN_ID_MAX)


def check_run_id(value) -> int:
    """The parameter `run_id` as an int in 0 .. 2^31 - 1 (0: not given), or ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"run_id {value!r}: expected an integer 0 to {RUN_ID_MAX}")
    if not 0 <= value <= RUN_ID_MAX:
        raise ValueError(f"run_id {value}: expected 0 (none) to {RUN_ID_MAX}")
    return value


class RunIdentity:
    """Which run's messages a node takes. `bind_on_first`: an unbound node (id 0) binds to the first
    non-zero run id it accepts (controllers); otherwise an unbound node accepts every run."""

    def __init__(self, run_id: int = 0, bind_on_first: bool = False):
        self.id = check_run_id(run_id)
        self.bind_on_first = bind_on_first
        self.foreign = 0                     # messages of another run, dropped
        self.foreign_runs = set()            # the run ids they carried (at most 16 kept)

    def accepts(self, run_id, unidentified_ok: bool = False) -> bool:
        """Whether a message stamped `run_id` belongs to this run; a refusal is counted."""
        run_id = int(run_id)
        if run_id == self.id:
            return True
        if self.id == 0:
            if self.bind_on_first and run_id:
                self.id = run_id
            return True
        if run_id == 0 and unidentified_ok:
            return True
        self.foreign += 1
        if len(self.foreign_runs) < 16:
            self.foreign_runs.add(run_id)
        return False

    def report(self) -> dict:
        return {"run_id": self.id, "foreign_run_messages": self.foreign,
                "foreign_run_ids": sorted(self.foreign_runs)}
