"""The node set of a scenario, described once: used by the ROS 2 launch files of this package
(launch/scenario.launch.py, `parameters=[spec.parameters]`) and by `hybrid-team launch`
(launcher.py, the same parameters as `--ros-args -p name:=value`). It lives here, in the package
that depends on every package it starts.

Light on purpose (the launch file imports it): the scenario module, no numerics beyond it."""
from __future__ import annotations

from dataclasses import dataclass, field

from hybrid_team_control.runtime.node_parameters import PARAMETERS as CONTROL_PARAMETERS
from hybrid_team_control.runtime.run_identity import check_run_id
from hybrid_team_control.runtime.scenario import Scenario

MODULES = {
    ("hybrid_team_sim", "plant_simulator"): "hybrid_team_sim.nodes.plant_simulator",
    ("hybrid_team_sim", "recorder"): "hybrid_team_sim.nodes.recorder",
    ("hybrid_team_sim", "visualizer"): "hybrid_team_sim.nodes.visualizer",
    ("hybrid_team_control", "leader_reference"): "hybrid_team_control.nodes.leader_reference",
    ("hybrid_team_control", "agent_controller"): "hybrid_team_control.nodes.agent_controller",
}


# The parameters each executable declares, with their typed defaults (what `ros2 param list`
# shows; the node files declare exactly these): this package's, then hybrid_team_control's.
# run_id: the node set's run (N40, run_identity.py)
PARAMETERS = {
    "plant_simulator": {"scenario": "", "agents": "", "expected_readers": "1", "injected_readers": 0, "run_id": 0},
    "recorder": {"output": "", "scenario": "", "agents": "", "teams": "", "topics": "", "run_id": 0},
    # rate: ticks per simulated second, 0 = the scenario's visualization.rate; readers: subscribers
    # every visualization topic must have before READY (1: a launched recorder)
    "visualizer": {"scenario": "", "rate": 0.0, "readers": 0, "run_id": 0},
    **CONTROL_PARAMETERS,
}


def ros_param_value(value) -> str:
    """`value` as the text after `-p name:=` that rcl (and transport.node.parse_ros_args) read
    back as the same typed value (both parse it as YAML): strings quoted, so '3' stays a string."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return "'" + str(value).replace("'", "''") + "'"


RESPAWNABLE = ("agent_controller", "leader_reference")


@dataclass(frozen=True)
class NodeSpec:
    name: str              # process / node name
    package: str
    executable: str
    namespace: str
    parameters: dict = field(default_factory=dict)   # declared parameter -> value (PARAMETERS)
    arguments: tuple = ()  # other command-line arguments (the launcher's --wait-for-start)

    def __post_init__(self):
        unknown = set(self.parameters) - set(PARAMETERS[self.executable])
        if unknown:
            raise ValueError(f"{self.executable}: undeclared parameters {sorted(unknown)}")

    @property
    def module(self) -> str:
        return MODULES[(self.package, self.executable)]

    @property
    def respawnable(self) -> bool:
        """Restarted when it dies, under processes.respawn (N39): the controllers and the reference
        broadcaster, which rejoin a running set; not the simulator (it is the run) nor the
        recorder (a new one would start a new file)."""
        return self.executable in RESPAWNABLE

    def ros_arguments(self) -> list:
        """`--ros-args -r __node:=NAME -r __ns:=NS -p name:=value ...`: what `ros2 launch` passes."""
        out = ["--ros-args", "-r", f"__node:={self.name}", "-r", f"__ns:={self.namespace}"]
        for k, v in self.parameters.items():
            out += ["-p", f"{k}:={ros_param_value(v)}"]
        return out


def controller_groups(sc: Scenario) -> list:
    """The agent ids of each controller process: `processes.agents_per_process` consecutive agents."""
    n, ids = sc.processes.agents_per_process, sc.agent_ids
    return [ids[s:s + n] for s in range(0, len(ids), n)]


def simulator_groups(sc: Scenario) -> list:
    """The teams of each simulator process with `processes.simulators: per_team`:
    `processes.teams_per_simulator` consecutive teams (1: one process per team)."""
    n, teams = sc.processes.teams_per_simulator, sc.teams
    return [teams[s:s + n] for s in range(0, len(teams), n)]


def simulator_count(sc: Scenario) -> int:
    """Plant-simulator processes of the node set: the /clock publishers a run has (N35)."""
    return len(simulator_groups(sc)) if sc.processes.per_team_simulators else 1


def state_readers(sc: Scenario, record: bool) -> str:
    """--expected-readers of the simulator(s): the subscribers each state topic must have before
    the start. Per agent: its controller (+ the recorder, + the visualizer when enabled). Per team
    (N27): every controller process hosting an agent of the team (+ the recorder, + the
    visualizer), as 'team=count,...'."""
    extra = (1 if record else 0) + (1 if sc.visualization.enabled else 0)
    if not sc.per_team_topics:
        return str(1 + extra)
    team = {a.agent_id: a.team for a in sc.agents}
    count = {i: extra for i in sc.teams}
    for group in controller_groups(sc):
        for i in {team[a] for a in group}:
            count[i] += 1
    return ",".join(f"{i}={c}" for i, c in count.items())


def node_set(sc: Scenario, scenario_file: str, record: str | None = None, gain_kind: str | None = None,
             wait_for_start: bool = True, run_id: int = 0) -> list:
    """Simulator(s) first, then recorder, the visualizer (visualization.enabled), leader_reference
    and the controllers (`processes.agents_per_process` agents per process; one per agent by
    default). `run_id` (run_identity.new_run_id(), one per run) is given to every node; 0 gives
    none (N40)."""
    run = {"run_id": check_run_id(run_id)} if run_id else {}
    sim = {"scenario": scenario_file, "expected_readers": state_readers(sc, bool(record)),
           "injected_readers": 1 if record else 0, **run}
    go = ("--wait-for-start",) if wait_for_start else ()
    out = []
    if sc.processes.per_team_simulators:
        for teams in simulator_groups(sc):
            ids = ",".join(a.agent_id for a in sc.agents if a.team in teams)
            name, ns = ((f"plant_simulator_team{teams[0]}", f"/team{teams[0]}") if len(teams) == 1 else
                        (f"plant_simulator_teams{teams[0]}_{teams[-1]}", "/"))
            out.append(NodeSpec(name, "hybrid_team_sim", "plant_simulator", ns, {**sim, "agents": ids}, go))
    else:
        out.append(NodeSpec("plant_simulator", "hybrid_team_sim", "plant_simulator", "/", sim, go))
    if record:
        which = ({"teams": ",".join(map(str, sc.teams))} if sc.per_team_topics
                 else {"agents": ",".join(sc.agent_ids)})
        out.append(NodeSpec("recorder", "hybrid_team_sim", "recorder", "/",
                            {"output": record, "scenario": scenario_file, **which, **run}))
    if sc.visualization.enabled:
        out.append(NodeSpec("visualizer", "hybrid_team_sim", "visualizer", "/",
                            {"scenario": scenario_file, "readers": 1 if record else 0, **run}))
    out.append(NodeSpec("leader_reference", "hybrid_team_control", "leader_reference", "/",
                        {"scenario": scenario_file, **run}))
    ctrl = {"scenario": scenario_file, "diagnostics_readers": 1 if record else 0, **run,
            **({"gain_kind": gain_kind} if gain_kind else {})}
    n = sc.processes.agents_per_process
    for g, group in enumerate(controller_groups(sc)):
        if n == 1:
            a = sc.agent(group[0])
            name, ns = f"agent_controller_{a.node_name}", f"/team{a.team}"
        else:
            name, ns = f"agent_controllers_{g}", "/"
        out.append(NodeSpec(name, "hybrid_team_control", "agent_controller", ns,
                            {**ctrl, "agents": ",".join(group)}))
    return out
