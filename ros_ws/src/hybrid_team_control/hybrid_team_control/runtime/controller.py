"""The per-agent controller of Section V.C as a pure class: local information only.

Each control step k: the reference input r(t_k) from the broadcast r_{0,1}(t_k) and the agent's own
offset d(t_k) ((29)/(30)); the reference model state X_r integrated locally ((27)/(28), exact ZOH);
the error state e of (43)/(44); the PDC feedback u = sum_k h_k K_k e (69); the torque
U = tau_inv + tau_fb of the control split (46)-(51). A controller that joins a running formation
(mid-run start, or no state for `rejoin.after_gap`) catches up along a bounded Δ(t) added to r
(control/rejoin.py, N41) instead of starting at the formation's steady state.
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..control.error_system import FollowerErrorSystem, LeaderErrorSystem
from ..control.gait import Gait
from ..control.pdc import PDCLaw
from ..control.rejoin import CatchUp, RejoinPolicy
from ..control import reference_kernels as rk
from ..control.reference import N_R, ReferenceModel
from ..models.biped import Biped
from ..models.params import load_biped, load_tractor_trailer
from ..models.roles import STATE_SIZE
from ..models.tractor_trailer import TractorTrailer


class BadInput(ValueError):
    """A message that cannot be used (wrong size, NaN/Inf, unknown agent): dropped and counted."""


def finite_vector(name: str, value, size: int) -> np.ndarray:
    if (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,)
            and math.isfinite(value @ value)):
        return value                       # decoded messages: the common case, checked in one product
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (size,):
        raise BadInput(f"{name}: expected {size} values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise BadInput(f"{name}: contains NaN or Inf")
    return a


@dataclass
class ReferenceSample:
    t: float
    r01: np.ndarray           # r_{0,1}(t), leader layout (9)
    offset: np.ndarray        # this agent's offset d(t) in its own layout (9)


class ReferenceBuffer:
    """Samples of the broadcast reference by time; exact lookup, else the latest earlier (stale)."""

    def __init__(self, capacity: int = 256):
        self.capacity = capacity
        self._by_t: OrderedDict = OrderedDict()

    def add(self, s: ReferenceSample) -> None:
        """Keep the samples sorted by time (they arrive in order; a late one is sorted in)."""
        key = round(s.t, 9)
        by_t = self._by_t
        newest = next(reversed(by_t)) if by_t else None
        by_t[key] = s
        if newest is not None and key < newest:
            self._by_t = by_t = OrderedDict(sorted(by_t.items()))
        while len(by_t) > self.capacity:
            by_t.popitem(last=False)

    def __len__(self) -> int:
        return len(self._by_t)

    def exact(self, t: float):
        return self._by_t.get(round(t, 9))

    def latest_before(self, t: float):
        best = None
        for k, s in self._by_t.items():
            if k <= t + 1e-9 and (best is None or k > best.t):
                best = s
        if best is None and self._by_t:            # nothing earlier: the earliest we have
            best = min(self._by_t.values(), key=lambda s: s.t)
        return best

    def prune_before(self, t: float) -> None:
        """Drop the samples before t, except the newest of them: the one a controller falls back
        on (stale) while the broadcast is interrupted."""
        by_t, limit = self._by_t, t - 1e-9
        while len(by_t) >= 2:               # sorted by time (add): the oldest first
            keys = iter(by_t)
            next(keys)
            if next(keys) >= limit:         # the second oldest is not before t: keep the oldest
                break
            by_t.popitem(last=False)


@dataclass
class ControlOutput:
    step: int
    t: float
    torque: np.ndarray
    tracking_error: np.ndarray
    position_error: float
    reference_state: np.ndarray
    error_state: np.ndarray
    feedback: np.ndarray
    compute_time_us: float    # wall time of the step
    compute_cpu_us: float     # thread CPU time of the step (what the step costs, preemption excluded)


class AgentController:
    """One agent's controller (leader: tractor-trailer, follower: biped)."""

    def __init__(self, agent_id: str, role: str, gains: PDCLaw, error_system, reference_model: ReferenceModel,
                 hitch_length: float, control_period: float, rejoin: RejoinPolicy | None = None):
        if role not in STATE_SIZE:
            raise ValueError(f"{agent_id}: role must be 'leader' or 'follower', got {role!r}")
        if gains.agent_type != role:
            raise ValueError(f"{agent_id}: gain file {gains.path} is for a {gains.agent_type}, not a {role}")
        if gains.n != error_system.n:
            raise ValueError(f"{agent_id}: gain file {gains.path} has error size {gains.n}, "
                             f"the {role} error system {error_system.n}")
        self.agent_id, self.role = agent_id, role
        self.gains, self.es, self.ref_model = gains, error_system, reference_model
        self.hitch_length = float(hitch_length)
        self.dt = float(control_period)
        self.refs = ReferenceBuffer()
        self.X_r = None               # reference model state (27)/(28)
        self.t_last = None
        self.r_last = None
        self.dropped = 0
        self.lost = 0                 # states never received: gaps in the step sequence
        self.last_step = None
        self.stale_steps = 0
        self.last_error = ""
        self.rejoin = rejoin or RejoinPolicy()
        self.catch_up = None          # CatchUp while joining a running formation (N41)
        self.rejoins = 0

    @classmethod
    def create(cls, agent_id: str, role: str, gains_path, control_period: float, gait_params=None,
               rejoin: RejoinPolicy | None = None):
        """Build from the package's nominal model and a gain artifact (refused if stale): the
        reference model runs at the rate the gains were designed for (artifact.DesignContract); a
        follower walks with `gait_params` (GaitParams; default its defaults); `rejoin`: how it
        catches up when it joins a running formation (N41)."""
        if role == "leader":
            model = TractorTrailer(load_tractor_trailer())
            es = LeaderErrorSystem(model)
            hitch = model.params.d
        else:
            model = Biped(load_biped())
            es = FollowerErrorSystem(model, gait=Gait(model, params=gait_params))   # stepping gait (N22, N29)
            hitch = TractorTrailer(load_tractor_trailer()).params.d
        gains = PDCLaw(gains_path, expected_model_hash=model.model_hash)
        reference_rate = gains.contract.reference_rate
        es.A_r, es.B_r = -reference_rate * np.eye(N_R), reference_rate * np.eye(N_R)
        return cls(agent_id, role, gains, es, ReferenceModel(rate=reference_rate), hitch, control_period, rejoin)

    # ------------------------------------------------------------------ inputs
    def drop(self, reason: str) -> None:
        self.dropped += 1
        self.last_error = reason

    def on_reference(self, t: float, r01, offsets: dict) -> bool:
        """A FormationReference sample; offsets: agent id -> 9-vector. Bad -> dropped (False)."""
        try:
            if not math.isfinite(t):
                raise BadInput("reference stamp is not finite")
            r01 = finite_vector("r01", r01, N_R)
            if self.agent_id not in offsets:
                raise BadInput(f"reference has no offset for {self.agent_id}")
            off = finite_vector(f"offset[{self.agent_id}]", offsets[self.agent_id], N_R)
        except BadInput as exc:
            self.drop(str(exc))
            return False
        self.refs.add(ReferenceSample(float(t), r01, off))
        return True

    def validate_state(self, X):
        try:
            return finite_vector(f"{self.agent_id} state", X, STATE_SIZE[self.role])
        except BadInput as exc:
            self.drop(str(exc))
            return None

    # ------------------------------------------------------------------ the control step
    def step(self, step: int, t: float, X, allow_stale: bool = False) -> ControlOutput | None:
        """One control step at the state X(t_k); None if the reference for t_k is missing and
        stale references are not allowed (the caller waits), or the state is bad (dropped)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        X = self.validate_state(X)
        if X is None:
            return None
        if self.last_step is not None and step > self.last_step + 1:
            self.lost += step - self.last_step - 1          # states lost on the link
        s = self.refs.exact(t)
        stale = s is None
        if stale:
            if not allow_stale or len(self.refs) == 0:
                return None
            s = self.refs.latest_before(t)
            self.stale_steps += 1
        # r: (29) r_{0,i} = r_{0,1} + d_{0,i}, (30) r_{j,i} = trailer point of r_{0,i} + d_{j,i}; X_r
        # (27)/(28): the ZOH step from the last step, or the steady state at the start (Remark 1);
        # one compiled call (design/reference_kernels.py). Joining a running formation (a start
        # after step 0, or a gap of rejoin.after_gap): r + Δ(t), from the measured pose (N41)
        rm, r, X_r = self.ref_model, np.empty(N_R), np.empty(N_R)
        S = rm.steady_state_gain
        gap = self.t_last is not None and t - self.t_last > self.rejoin.after_gap
        if self.X_r is None or self.t_last is None or not (t > self.t_last) or gap:
            restart, (Ad, Bd), X_prev, r_prev = True, (S, S), r, r        # (Ad, Bd, X_prev, r_prev unused)
        else:
            restart, (Ad, Bd), X_prev, r_prev = False, rm.zoh(t - self.t_last), self.X_r, self.r_last
        rk.reference_step(s.r01, s.offset, self.role == "follower", self.hitch_length, restart,
                          Ad, Bd, S, X_prev, r_prev, X_r, r)
        if restart:
            self.catch_up = CatchUp(self.role == "follower", X, r, t, self.rejoin) if step > 0 else None
            self.rejoins += step > 0
        if self.catch_up is not None:
            if self.catch_up.done(t):
                self.catch_up = None
            else:
                r += self.catch_up.offset(t, r)
                if restart:
                    X_r[:] = S @ r                   # the steady state of r + Δ: the measured pose
        self.X_r, self.t_last, self.r_last = X_r, t, r
        self.last_step = max(step, self.last_step if self.last_step is not None else step)
        if self.role == "follower" and self.gains.single:      # compiled path, one PDC gain (N18)
            e, _, u, U = self.es.control_step(X, self.X_r, t, self.gains.K0)
        elif self.role == "follower":      # gait (N22): feedback on V_h - V_hd, V_hd(t) from the gait
            e = self.es.error_state(X, self.X_r)
            u = self.gains(self.es.feedback_state(e, t))
            U = self.es.torque(e, u, t)
        elif self.gains.single:            # compiled path, one PDC gain
            e, u, U = self.es.control_step(X, self.X_r, self.gains.K0)
        else:
            e = self.es.error_state(X, self.X_r)
            u = self.gains(e)
            U = self.es.torque(e, u)
        self.refs.prune_before(t)
        if self.role == "leader":
            track, pos = e[9:15], float(np.hypot(e[9], e[10]))
        else:
            track, pos = e[9:36], float(np.hypot(e[21], e[22]))
        return ControlOutput(int(step), float(t), U, track, pos, X_r, e, u,
                             (time.perf_counter() - t0) * 1e6,
                             (time.thread_time() - c0) * 1e6)
