"""The follower gait's parameters (design/NOTES.md N22, N29): a light module (no numerics), read by
the scenario loader and the launch files without importing the gait itself (design/gait.py)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping


@dataclass(frozen=True)
class GaitParams:
    """Gait parameters (SI units); the defaults are the ones measured in design/NOTES.md N22."""
    step_period: float = 0.4          # T_s: time between touchdowns [s] (cycle 2 T_s)
    swing_height: float = 0.02        # h: ankle lift at mid-swing [m] (4 x the stance switch width)
    max_step_length: float = 0.12     # |2 Delta| limit, body-frame foot travel per step [m]
    max_turn_step: float = 0.3        # |2 Delta_psi| limit, foot yaw travel per step [rad]
    double_support: float = 0.2       # d: fraction of T_s with both feet down
    lift_fraction: float = 0.15       # a: part of the swing at each end without horizontal motion
    swing_gain: float = 20.0          # k_sw: swing-foot feedback on x, y, yaw [1/s]
    height_gain: float = 20.0         # k_z: ankle-height feedback (swing and stance) [1/s]
    redundant_gain: float = 2.0       # k_red: qtilde_red -> 0 [1/s]
    feedback_ramp: float = 0.2        # width of the swing feedback window's ramps (fraction of p)
    fd_step: float = 1e-6             # central-difference step of dV_hd/dt [s]
    position_gain: float = 0.5        # k_x: commanded body velocity xdot_d - k_x (X_R - X_d) [1/s] (N29)

    def __post_init__(self):
        def check(name, ok):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
                raise ValueError(f"gait.{name}: invalid value {v!r}")
        for name in ("step_period", "max_step_length", "max_turn_step", "fd_step"):
            check(name, lambda v: v > 0)
        for name in ("swing_height", "swing_gain", "height_gain", "redundant_gain", "position_gain"):
            check(name, lambda v: v >= 0)
        check("double_support", lambda v: 0 <= v < 1)
        check("lift_fraction", lambda v: 0 <= v < 0.5)
        check("feedback_ramp", lambda v: 0 < v <= 0.5)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None, where: str = "gait") -> "GaitParams":
        cfg = {} if cfg is None else cfg
        if not isinstance(cfg, Mapping):
            raise ValueError(f"{where}: expected a mapping")
        known = {f.name for f in fields(cls)}
        for k in cfg:
            if k not in known:
                raise ValueError(f"{where}.{k}: unknown key (allowed: {sorted(known)})")
        values = {}
        for k, v in cfg.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{where}.{k}: expected a number, got {v!r}")
            values[k] = float(v)
        try:
            return cls(**values)
        except ValueError as exc:             # "gait.<name>: invalid value ...", named under `where`
            msg = str(exc)
            raise ValueError(f"{where}.{msg[len('gait.'):]}" if msg.startswith("gait.") else msg) from None

    def as_dict(self) -> dict:
        return asdict(self)
