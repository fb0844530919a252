"""A recorded agent's error signals on its diagnostics time grid (position, X~ of (31)-(37), heading,
velocity), and the agents coupled to it (Assumption III.A.3)."""
from __future__ import annotations

from typing import Mapping

import numpy as np
from hybrid_team_control.control.angles import wrap_angle

from .numerics import _interp, _t


LEADER_STATE, FOLLOWER_STATE = 6, 27
LEADER_ERR, FOLLOWER_ERR = 15, 36


def _sort(t, *arrays):
    t = _t(t)
    if t.size > 1 and np.any(np.diff(t) < 0):
        o = np.argsort(t, kind="stable")
        return (t[o],) + tuple(np.asarray(a)[o] if np.size(a) and len(a) == t.size else a for a in arrays)
    return (t,) + tuple(np.asarray(a) for a in arrays)


def _rows(a, width=None) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a.reshape(-1, 1) if a.size else a.reshape(0, 0)
    if width is not None and (a.ndim != 2 or a.shape[1] != width):
        return np.zeros((0, width))
    return a


def align(src_t, src_step, src, dst_t, dst_step=None) -> np.ndarray:
    """Rows of `src` for each destination sample: matched by lock-step index where every destination
    step has a source sample (diagnostics answer the state of the same step), else linearly
    interpolated in time."""
    src = np.asarray(src, dtype=float)
    src_t, dst_t = _t(src_t), _t(dst_t)
    if src_step is not None and dst_step is not None and np.size(src_step) == len(src) and \
            np.size(dst_step) == dst_t.size and np.size(src_step):
        ss, ds = np.asarray(src_step).ravel(), np.asarray(dst_step).ravel()
        order = np.argsort(ss, kind="stable")
        pos = np.searchsorted(ss[order], ds)
        pos = np.clip(pos, 0, ss.size - 1)
        if np.all(ss[order][pos] == ds):
            return src[order][pos]
    return _interp(dst_t, src_t, src)


def _leader_tilde_from_state(X, Xr) -> np.ndarray:
    """X~_0 = [T(X_r)(X_t - S3 X_r) (4); V_t - S4 X_r (2)] of (31)-(37), headings wrapped."""
    d = X[:, :4] - Xr[:, :4]
    d[:, 2:4] = wrap_angle(d[:, 2:4])
    c, s = np.cos(Xr[:, 2]), np.sin(Xr[:, 2])
    out = np.empty((X.shape[0], 6))
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2:4] = d[:, 2:4]
    out[:, 4:6] = X[:, 4:6] - Xr[:, 4:6]
    return out


def agent_signals(agent) -> dict:
    """Error signals of one agent on its diagnostics time grid.

    Source of each (recorded in "sources"):
      position  the controller's `position_error` (planar Euclidean distance of the tracked point to
                X_r[:2]); else ‖X[:2] − X_r[:2]‖ (leader, trailer point P1) / ‖X_R[:2] − X_r[:2]‖.
      X~        `tracking_error` (6 / 27); else ẽ[9:] of `error_state`; else (leader) from X and X_r.
      heading   leader φ̃1 = X~[2] (trailer, tracked), φ̃0 = X~[3]; follower φ̃ = X~[14] (XR~ φ).
      velocity  leader ṽ = X~[4], ω̃0 = X~[5] (Fig. 7); follower: the planar velocity error
                d/dt X_R − X_r[3:6], d/dt by finite differences of the recorded X_R (np.gradient on
                the recorded times), since the biped state has no planar velocity.
    """
    leader = agent.role == "leader"
    nx, ne = (LEADER_STATE, LEADER_ERR) if leader else (FOLLOWER_STATE, FOLLOWER_ERR)
    t, pe, Xr, E, U, Xt, step = _sort(agent.diag_t, agent.position_error, agent.reference_state,
                                      agent.error_state, agent.feedback, agent.tracking_error,
                                      agent.diag_step)
    Xr, E, U, Xt = _rows(Xr), _rows(E), _rows(U), _rows(Xt)
    st, S, sstep = _sort(agent.state_t, agent.state, agent.state_step)
    S = _rows(S, nx)
    have_state = S.shape[0] > 0 and st.size == S.shape[0]
    have_ref = Xr.shape[0] == t.size and t.size > 0 and Xr.shape[1] == 9
    sources = {}
    sig = {"t": t, "sources": sources, "reference_state": Xr if have_ref else None}
    X = align(st, sstep, S, t, step) if (have_state and t.size) else None
    sig["state_on_diag"] = X
    # position
    pe = np.asarray(pe, dtype=float).ravel()
    if pe.size == t.size and t.size:
        sig["position"] = pe
        sources["position"] = "diagnostics.position_error"
    elif X is not None and have_ref:
        cols = slice(0, 2) if leader else slice(12, 14)
        sig["position"] = np.linalg.norm(X[:, cols] - Xr[:, :2], axis=1)
        sources["position"] = "state and reference_state"
    else:
        sig["position"] = None
    # X~
    ntil = nx
    if Xt.shape == (t.size, ntil) and t.size:
        til, sources["tracking_error"] = Xt, "diagnostics.tracking_error"
    elif E.shape == (t.size, ne) and t.size:
        til, sources["tracking_error"] = E[:, 9:], "diagnostics.error_state[9:]"
    elif leader and X is not None and have_ref:
        til, sources["tracking_error"] = _leader_tilde_from_state(X, Xr), "state and reference_state"
    else:
        til = None
    sig["tracking_error"] = til
    sig["heading"], sig["velocity"] = {}, {}
    if leader:
        if til is not None:
            sig["heading"] = {"phi1": wrap_angle(til[:, 2]), "phi0": wrap_angle(til[:, 3])}
            sig["velocity"] = {"v": til[:, 4], "w0": til[:, 5]}
        sig["primary_heading"], sig["primary_velocity"] = "phi1", "v"
    else:
        if til is not None:
            sig["heading"] = {"phi": wrap_angle(til[:, 14])}
            sig["joint_redundant"] = til[:, 8:12]
        elif X is not None and have_ref:
            sig["heading"] = {"phi": wrap_angle(X[:, 14] - Xr[:, 2])}
            sources["heading"] = "state and reference_state"
        if have_state and have_ref and st.size >= 2:
            dXR = np.gradient(S[:, 12:15], st, axis=0)
            dXR = align(st, sstep, dXR, t, step)
            verr = dXR - Xr[:, 3:6]
            sig["velocity"] = {"planar": verr[:, :2], "yaw_rate": verr[:, 2]}
            sources["velocity"] = "finite differences of state X_R minus reference_state[3:6]"
        sig["primary_heading"], sig["primary_velocity"] = "phi", "planar"
    sig["error_state"] = E if E.shape == (t.size, ne) and t.size else None
    sig["feedback"] = U if U.shape[0] == t.size and t.size else None
    return sig


def coupled_agents(run, agent_id: str, graph: Mapping | None = None) -> list:
    """Agents whose states enter X̃₋ⱼ of agent_id: `graph[agent_id]` if given, else Assumption
    III.A.3 (Section VI): a leader couples with the other teams' leaders, a follower with the other
    followers of its team (n₋ₓ = n_L (N_T − 1), n_F (N_i − 1) of (45))."""
    if graph is not None:
        return [a for a in graph.get(agent_id, []) if a in run.agents]
    me = run.agents[agent_id]
    if me.role == "leader":
        return [a.agent_id for a in run.agents.values() if a.role == "leader" and a.agent_id != agent_id]
    return [a.agent_id for a in run.agents.values()
            if a.role == "follower" and a.team == me.team and a.agent_id != agent_id]

