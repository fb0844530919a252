"""`hybrid-team`: the one user-facing command.

Subcommands that run a node set or read a bag delegate to their modules' `main(argv)`.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


NODE_EXECUTABLES = """node executables (ros2 run <package> <executable>, or directly from the venv):
  hybrid_team_control  agent_controller   one per agent: PDC law (69) + computed torque (46)-(51)
  hybrid_team_control  leader_reference   broadcasts r_{0,1}(t) and the offsets d(t) (29)/(30)
  hybrid_team_sim      plant_simulator    integrates every agent's true plant (25)/(26)
  hybrid_team_sim      recorder           writes every topic to MCAP (ros2 profile)
  hybrid_team_sim      replay             republishes a recorded MCAP
  hybrid_team_sim      visualizer         /tf, joint states, robot descriptions, markers (Foxglove, RViz)
"""


def _cmd_model_demo(args) -> int:
    from . import model_demo
    print("[model-demo] computed-torque feed-forward on nominal vs true plants (no feedback, no DDS)")
    summary = model_demo.run(args.out, duration=args.duration, plot=not args.no_plot)
    print(json.dumps(summary, indent=2))
    print(f"[model-demo] wrote {Path(args.out) / 'model_demo.json'}")
    return 0


def _cmd_design(args) -> int:
    from hybrid_team_control.design.pipeline import run_design
    summary = run_design(args.config, args.out, agent_types=args.agent, kinds=tuple(args.kind or ("hinf", "h2")))
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_verify_gains(args) -> int:
    from hybrid_team_control.artifact import load_artifact
    from hybrid_team_control.design.pipeline import verify_artifact

    from .report.coverage import format_region          # the region the certificate covers (N46)
    ok = True
    for path in args.files:
        rep = verify_artifact(path)
        label = "(76)" if rep["kind"] == "hinf" else "(78)"
        print(f"{path}: {rep['agent_type']} {rep['kind']}, {len(rep['max_eig'])} vertices")
        print(f"  vertex  max eigenvalue of the {label} block")
        for k, lam in enumerate(rep["max_eig"]):
            print(f"  {k:6d}  {lam:+.6e}")
        print(f"  min eigenvalue of W: {rep['min_eig_W']:+.6e}")
        print(f"  K_k = Y_k W^-1 reproduced: {rep['gains_match']}")
        pc = rep.get("position_correction")
        if pc:
            print(f"  with the gait's position correction k_x = {pc['gain']:g} 1/s (N29): max eigenvalue over "
                  f"the vertices {max(pc['max_eig']):+.6e}")
        reg = rep.get("pole_region")
        if reg:
            if reg["max_eig"] is not None:
                print(f"  pole region {reg['region']} (N49): max eigenvalue of its blocks over the vertices "
                      f"{max(reg['max_eig']):+.6e}")
            smp = reg.get("sampled")
            if smp:
                print(f"  zero-order hold at {1 / smp['sample_time']:g} Hz, {smp['n']} points of the LPV model: max "
                      f"spectral radius {smp['max_spectral_radius']:.6f} (decay image {smp['decay_image']:.6f}), "
                      f"max ||Phi + Gamma K||_P {smp['max_P_norm']:.6f}")
        print(f"  certificate: {'VALID' if rep['ok'] else 'NOT VALID'}")
        print("  " + format_region(load_artifact(path), str(path)).replace("\n", "\n  "))
        ok &= rep["ok"]
    return 0 if ok else 1


def _cmd_export_urdf(args) -> int:
    from hybrid_team_control.models.biped import Biped
    from hybrid_team_control.models.params import load_biped
    path = Biped(load_biped(args.params)).write_urdf(args.output)
    print(f"wrote {path}")
    return 0


def _module_main(module: str, argv: list) -> int:
    import importlib
    return importlib.import_module(module).main(argv)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hybrid-team",
        description="Robust H-infinity decentralized formation tracking of hybrid teams "
                    "(tractor-trailer leaders, 12-joint biped followers) over ROS 2 / Cyclone DDS.",
        epilog=NODE_EXECUTABLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="the main job: the paper's scenario over DDS (H-inf and H2), MCAP + metrics + report",
                       add_help=False)
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _module_main("hybrid_team_sim.demo", a.args))
    p = sub.add_parser("model-demo", help="the plant models under computed-torque feed-forward (no DDS)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds [10]")
    p.add_argument("--out", default="out/model_demo", help="output directory [out/model_demo]")
    p.add_argument("--no-plot", action="store_true", help="skip the figures")
    p.set_defaults(run=_cmd_model_demo)

    p = sub.add_parser("design", help="offline TP-model transformation + LMI synthesis -> design/gains")
    p.add_argument("config", nargs="?", default="design/paper.yaml", help="design YAML [design/paper.yaml]")
    p.add_argument("--out", default="design/gains", help="output directory [design/gains]")
    p.add_argument("--agent", action="append", choices=["leader", "follower"],
                   help="design only this agent type (repeatable; default: all in the file)")
    p.add_argument("--kind", action="append", choices=["hinf", "h2"], help="H-infinity and/or H2 (default both)")
    p.set_defaults(run=_cmd_design)
    p = sub.add_parser("verify-gains", help="re-evaluate stored LMI certificates from the stored arrays")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.set_defaults(run=_cmd_verify_gains)
    p = sub.add_parser("launch", help="run a scenario's node set as processes over DDS (--record OUT.mcap)",
                       add_help=False)
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _module_main("hybrid_team_sim.launcher", a.args))
    p = sub.add_parser("replay", help="republish a recorded MCAP on its topics at recorded timing (like ros2 bag play)",
                       add_help=False)
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _module_main("hybrid_team_sim.nodes.replay", a.args))
    p = sub.add_parser("view", help="a Foxglove WebSocket server (ws://localhost:8765) serving a running or "
                       "replayed run's topics", add_help=False)
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _module_main("hybrid_team_sim.foxglove_bridge", a.args))
    p = sub.add_parser("report", help="metrics JSON, figures and report.md from recorded MCAP(s)", add_help=False)
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _module_main("hybrid_team_sim.report.report", a.args))

    p = sub.add_parser("export-urdf", help="write the biped URDF built from the Table 2 parameters")
    p.add_argument("output", help="path of the .urdf to write")
    p.add_argument("--params", default=None, help="biped parameter YAML (default: shipped Table 2)")
    p.set_defaults(run=_cmd_export_urdf)
    return parser


PASS_THROUGH = {"demo": "hybrid_team_sim.demo", "launch": "hybrid_team_sim.launcher",
                "replay": "hybrid_team_sim.nodes.replay", "report": "hybrid_team_sim.report.report",
                "view": "hybrid_team_sim.foxglove_bridge"}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PASS_THROUGH:      # these parse their own options (`--help` included)
        try:
            return _module_main(PASS_THROUGH[argv[0]], argv[1:])
        except ValueError as exc:
            print(f"hybrid-team {argv[0]}: error: {exc}", file=sys.stderr)
            return 2
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ValueError as exc:          # bad input files: one clear line, no traceback
        print(f"hybrid-team {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
