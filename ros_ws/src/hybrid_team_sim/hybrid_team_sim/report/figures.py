"""PNG analogues of the paper's Figs. 5-13 from recorded runs (matplotlib, Agg canvas).

Each `plot_*` function draws one figure from `RunData` and returns the path it wrote; it raises
`FigureSkipped(reason)` when the run has no data for it (e.g. no follower, a window outside the
run).  `make_figures` draws the whole set, records every skipped figure with its reason, and never
fails on a short run: every time window is clipped to the recorded times.

    fig05  planar trajectories of all agents, formation snapshots, obstacles
    fig06  leader (team 3 or the last team) x, y, phi_1, phi_0 vs the reference
    fig07  leader velocity v, dphi_0 vs the reference
    fig08  follower 1 of that team x, y, phi vs the reference
    fig09  average joint-space error of the bipeds (redundant joints, first 10 s)
    fig10  wheel torques of that leader and joint torques of its follower 1 (first 10 s)
    fig11-13  H-infinity vs H2 overlays (leader pose, leader velocity, follower 1 pose)
    step   H-infinity vs H2 position errors around the step window
    formation  followers' error relative to their leader's actual pose (30), leaders' to team 1's (29)

Figures are drawn on matplotlib `Figure` objects with an Agg canvas (no pyplot, nothing global to
close). Lines longer than MAX_PLOT_POINTS samples are thinned for drawing only (per bucket the
samples of each series' minimum and maximum, see `_thin`), which keeps the envelope and peaks at
the figures' resolution; the metrics never see thinned data.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from .formation_error import formation_series, run_plan
from .metrics import agent_signals, wrap_angle

DPI = 110
TEAM_COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
               "tab:pink", "tab:olive", "tab:cyan", "tab:gray"]
LABEL_STYLE = {"hinf": ("tab:blue", "-", "H∞"), "h2": ("tab:red", "--", "H2")}
MAX_PLOT_POINTS = 6000     # per drawn line; longer series are thinned for drawing (see _thin)


class FigureSkipped(Exception):
    """The run has no data for this figure (the message says why)."""


# ----------------------------------------------------------------------------- helpers
def _new(nrows=1, ncols=1, size=(8.0, 5.0)):
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _thin(n: int, series, max_points: int):
    """Indices of the samples to draw of n samples (None: all of them). Beyond `max_points`, the
    samples are cut into buckets and each bucket keeps, for every series, the samples of its
    minimum and maximum (so the envelope, peaks and spikes survive at any figure resolution),
    plus the first and last sample and every non-finite sample with its neighbours (gaps stay
    where they were). For drawing only: the metrics always use every sample."""
    if n <= max_points:
        return None
    series = [np.asarray(y, dtype=float) for y in series]
    buckets = max(1, max_points // (2 * len(series)))
    size = -(-n // buckets)
    pad = buckets * size - n
    keep = [np.array([0, n - 1])]
    base = np.arange(buckets) * size
    for y in series:
        bad = ~np.isfinite(y)
        if bad.any():
            i = np.flatnonzero(bad)
            keep.append(np.clip(np.concatenate([i - 1, i, i + 1]), 0, n - 1))
        lo = np.concatenate([np.where(bad, np.inf, y), np.full(pad, np.inf)]).reshape(buckets, size)
        hi = np.concatenate([np.where(bad, -np.inf, y), np.full(pad, -np.inf)]).reshape(buckets, size)
        keep += [base + lo.argmin(axis=1), base + hi.argmax(axis=1)]
    idx = np.unique(np.concatenate(keep))
    return idx[idx < n]


def _line(ax, x, y, *args, **kw):
    """ax.plot of a series, thinned for drawing (see _thin) when longer than MAX_PLOT_POINTS."""
    x, y = np.asarray(x), np.asarray(y)
    idx = _thin(len(x), [y], MAX_PLOT_POINTS) if len(x) == len(y) else None
    if idx is not None:
        x, y = x[idx], y[idx]
    return ax.plot(x, y, *args, **kw)


def _path(ax, x, y, *args, **kw):
    """ax.plot of a planar path, thinned along the path (extremes of x and of y per bucket)."""
    x, y = np.asarray(x), np.asarray(y)
    idx = _thin(len(x), [x, y], MAX_PLOT_POINTS) if len(x) == len(y) else None
    if idx is not None:
        x, y = x[idx], y[idx]
    return ax.plot(x, y, *args, **kw)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def _label_style(label: str, k: int):
    if label in LABEL_STYLE:
        return LABEL_STYLE[label]
    return TEAM_COLORS[k % len(TEAM_COLORS)], ["-", "--", ":", "-."][k % 4], label


def focus_team(run) -> int:
    """Team 3 if recorded (the paper's Figs. 6-13), else the last team present."""
    teams = sorted({a.team for a in run.agents.values()})
    if not teams:
        raise FigureSkipped("no agents in the run")
    return 3 if 3 in teams else teams[-1]


def _agent(run, team: int, index: int):
    for a in run.agents.values():
        if a.team == team and a.index == index:
            return a
    return None


def _planar(agent):
    """(t, xy (N, 2), heading (N,)) of the tracked point: leader trailer P1 (X_0[:2], phi_1),
    follower X_R (X_j[12:15])."""
    t = np.asarray(agent.state_t, dtype=float)
    S = np.asarray(agent.state, dtype=float)
    if S.ndim != 2 or S.shape[0] == 0 or S.shape[0] != t.size:
        return None
    if agent.role == "leader" and S.shape[1] >= 3:
        return t, S[:, 0:2], S[:, 2]
    if agent.role == "follower" and S.shape[1] >= 15:
        return t, S[:, 12:14], S[:, 14]
    return None


def _window(t, t0, t1):
    t = np.asarray(t, dtype=float)
    return (t >= t0) & (t <= t1)


def _interp_xy(tq, t, xy):
    return np.array([np.interp(tq, t, xy[:, 0]), np.interp(tq, t, xy[:, 1])])


def _ref(agent):
    t = np.asarray(agent.diag_t, dtype=float)
    Xr = np.asarray(agent.reference_state, dtype=float)
    if Xr.ndim != 2 or Xr.shape[0] == 0 or Xr.shape[0] != t.size or Xr.shape[1] < 9:
        return None
    return t, Xr


def _run_range(run):
    ts = [np.asarray(a.state_t, dtype=float) for a in run.agents.values() if np.size(a.state_t)]
    ts += [np.asarray(a.diag_t, dtype=float) for a in run.agents.values() if np.size(a.diag_t)]
    if not ts:
        return None
    return float(min(t.min() for t in ts)), float(max(t.max() for t in ts))


# ----------------------------------------------------------------------------- Fig. 5
def plot_trajectories(run, path, snapshots: Iterable = (0.0, 80.0, 170.0), obstacles=None,
                      title: str | None = None) -> Path:
    """Fig. 5: planar paths of every agent (trailer point P1 for leaders, X_R for bipeds), the
    leaders' reference paths (dashed), formation snapshots at `snapshots` (clipped to the run; solid
    squares = tractor-trailers, hollow circles = bipeds, a thin line joining each team's agents) and
    circular obstacles [(center, radius), ...]."""
    rng = _run_range(run)
    series = {aid: _planar(a) for aid, a in run.agents.items()}
    series = {k: v for k, v in series.items() if v is not None}
    if not series or rng is None:
        raise FigureSkipped("no recorded agent states")
    fig, ax = _new(size=(9.0, 7.0))
    ax = ax[0, 0]
    teams = sorted({run.agents[k].team for k in series})
    for aid, (t, xy, _) in series.items():
        a = run.agents[aid]
        c = TEAM_COLORS[(a.team - 1) % len(TEAM_COLORS)]
        _path(ax, xy[:, 0], xy[:, 1], color=c, lw=1.6 if a.role == "leader" else 0.8,
              alpha=1.0 if a.role == "leader" else 0.7)
        if a.role == "leader":
            ref = _ref(a)
            if ref is not None:
                _path(ax, ref[1][:, 0], ref[1][:, 1], color="k", ls="--", lw=0.7, alpha=0.6)
    snaps = sorted({float(np.clip(s, rng[0], rng[1])) for s in (snapshots or ())})
    for s in snaps:
        for team in teams:
            c = TEAM_COLORS[(team - 1) % len(TEAM_COLORS)]
            pts = []
            for aid, (t, xy, _) in series.items():
                a = run.agents[aid]
                if a.team != team or s < t[0] or s > t[-1]:
                    continue
                p = _interp_xy(s, t, xy)
                pts.append((a.index, p))
                if a.role == "leader":
                    ax.plot(*p, marker="s", ms=8, color=c, mec="k", ls="none")
                else:
                    ax.plot(*p, marker="o", ms=6, mfc="none", mec=c, mew=1.4, ls="none")
            if len(pts) > 1:
                pts.sort(key=lambda x: x[0])
                arr = np.array([p for _, p in pts] + [pts[0][1]])
                ax.plot(arr[:, 0], arr[:, 1], color=c, lw=0.5, alpha=0.5)
        lead = [series[k] for k in series if run.agents[k].role == "leader"] or list(series.values())
        t, xy, _ = lead[0]
        p = _interp_xy(np.clip(s, t[0], t[-1]), t, xy)
        ax.annotate(f"{s:g} s", p, textcoords="offset points", xytext=(6, 10), fontsize=9)
    for center, radius in obstacles or ():
        ax.add_patch(Circle((float(center[0]), float(center[1])), float(radius), color="0.4", alpha=0.45))
    handles = [ax.plot([], [], color=TEAM_COLORS[(i - 1) % len(TEAM_COLORS)], lw=2)[0] for i in teams]
    labels = [f"team {i}" for i in teams]
    handles += [ax.plot([], [], "s", color="0.5", mec="k")[0], ax.plot([], [], "o", mfc="none", mec="0.3")[0],
                ax.plot([], [], "k--", lw=0.7)[0]]
    labels += ["tractor-trailer", "biped", "leader reference"]
    ax.legend(handles, labels, fontsize=8, loc="best")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_title(title or f"Formation trajectories, snapshots at {', '.join(f'{s:g}' for s in snaps)} s")
    return _save(fig, path)


# ----------------------------------------------------------------------------- Figs. 6-8
def _tracking(ax, t, y, tr, yr, name, unit, angle=False):
    if angle:
        y, yr = np.unwrap(y), np.unwrap(yr)
    _line(ax, t, y, color="tab:blue", lw=1.2, label="actual")
    _line(ax, tr, yr, color="k", ls="--", lw=1.0, label="reference X_r")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [{unit}]")
    ax.grid(alpha=0.3)


def _leader_or_skip(run, team):
    return _tracked_or_skip(run, team, 0)


def _follower_or_skip(run, team, follower):
    return _tracked_or_skip(run, team, follower)


def _tracked_or_skip(run, team, index):
    """Agent `index` (0 = leader) of `team` (None: the focus team), with recorded states and
    reference states, or FigureSkipped saying what is missing."""
    team = focus_team(run) if team is None else team
    a = _agent(run, team, index)
    if a is None:
        raise FigureSkipped(f"no leader in team {team}" if index == 0 else f"no follower {index} in team {team}")
    if _planar(a) is None:
        raise FigureSkipped(f"{a.agent_id}: no recorded states")
    if _ref(a) is None:
        raise FigureSkipped(f"{a.agent_id}: no recorded reference_state (diagnostics)")
    return a


def plot_leader_tracking(run, path, team: int | None = None) -> Path:
    """Fig. 6: leader x_1, y_1 (trailer point), phi_1 (trailer), phi_0 (tractor) vs X_r[0:4]."""
    a = _leader_or_skip(run, team)
    t, S = np.asarray(a.state_t, float), np.asarray(a.state, float)
    tr, Xr = _ref(a)
    fig, ax = _new(2, 2, size=(10.0, 6.5))
    names = [("x_1", "m", False), ("y_1", "m", False), ("φ_1 (trailer)", "rad", True), ("φ_0 (tractor)", "rad", True)]
    for k, (name, unit, ang) in enumerate(names):
        _tracking(ax[k // 2, k % 2], t, S[:, k], tr, Xr[:, k], name, unit, ang)
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(f"{a.agent_id}: pose tracking")
    return _save(fig, path)


def plot_leader_velocity(run, path, team: int | None = None) -> Path:
    """Fig. 7: leader input velocities v_0 and dphi_0 vs X_r[4:6]."""
    a = _leader_or_skip(run, team)
    t, S = np.asarray(a.state_t, float), np.asarray(a.state, float)
    if S.shape[1] < 6:
        raise FigureSkipped(f"{a.agent_id}: state has no velocities")
    tr, Xr = _ref(a)
    fig, ax = _new(1, 2, size=(10.0, 4.0))
    _tracking(ax[0, 0], t, S[:, 4], tr, Xr[:, 4], "v_0", "m/s")
    _tracking(ax[0, 1], t, S[:, 5], tr, Xr[:, 5], "dφ_0/dt", "rad/s")
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(f"{a.agent_id}: velocity tracking")
    return _save(fig, path)


def plot_follower_tracking(run, path, team: int | None = None, follower: int = 1) -> Path:
    """Fig. 8: follower x, y, phi (X_R) vs X_r[0:3]."""
    a = _follower_or_skip(run, team, follower)
    t, xy, phi = _planar(a)
    tr, Xr = _ref(a)
    fig, ax = _new(1, 3, size=(12.0, 4.0))
    _tracking(ax[0, 0], t, xy[:, 0], tr, Xr[:, 0], "x", "m")
    _tracking(ax[0, 1], t, xy[:, 1], tr, Xr[:, 1], "y", "m")
    _tracking(ax[0, 2], t, phi, tr, Xr[:, 2], "φ", "rad", True)
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(f"{a.agent_id}: pose tracking")
    return _save(fig, path)


# ----------------------------------------------------------------------------- Figs. 9-10
def plot_joint_error(run, path, t_max: float = 10.0) -> Path:
    """Fig. 9: the joint-space tracking error averaged over every biped for the first `t_max` s: the
    redundant-joint errors q~_9..12 = (S5 (q - q*))[8:12] of (39) (the joints kept so that the torso
    stays upright; the task joints follow the gait and have no joint-space reference), each averaged
    over the bipeds, and the mean of their norms."""
    sigs = []
    for a in run.followers():
        s = agent_signals(a)
        if s.get("joint_redundant") is not None and s["t"].size >= 2:
            sigs.append((s["t"], s["joint_redundant"]))
    if not sigs:
        raise FigureSkipped("no biped with a recorded tracking_error/error_state")
    t0 = min(t[0] for t, _ in sigs)
    t1 = min(t0 + t_max, max(t[-1] for t, _ in sigs))
    base = max(sigs, key=lambda s: s[0].size)[0]
    grid = base[_window(base, t0, t1)]
    if grid.size < 2:
        raise FigureSkipped(f"fewer than 2 samples in the first {t_max:g} s")
    stack, norms = [], []
    for t, q in sigs:
        m = (grid >= t[0]) & (grid <= t[-1])
        qi = np.full((grid.size, 4), np.nan)
        qi[m] = np.stack([np.interp(grid[m], t, q[:, k]) for k in range(4)], axis=1)
        stack.append(qi)
        norms.append(np.linalg.norm(qi, axis=1))
    mean = np.nanmean(np.stack(stack), axis=0)
    mnorm = np.nanmean(np.stack(norms), axis=0)
    fig, ax = _new(size=(9.0, 4.5))
    ax = ax[0, 0]
    for k in range(4):
        _line(ax, grid, mean[:, k], lw=1.0, label=f"q~_{9 + k}")
    _line(ax, grid, mnorm, color="k", lw=1.6, label="mean ‖q~_red‖")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("joint error [rad]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=5)
    ax.set_title(f"Average joint-space error of {len(sigs)} bipeds (first {grid[-1] - grid[0]:.3g} s)")
    return _save(fig, path)


def plot_torques(run, path, team: int | None = None, follower: int = 1, t_max: float = 10.0) -> Path:
    """Fig. 10: wheel torques of the leader and joint torques of follower 1 of `team` (first t_max s)."""
    team = focus_team(run) if team is None else team
    panels = []
    for idx, what in ((0, "wheel torques"), (follower, "joint torques")):
        a = _agent(run, team, idx)
        if a is None:
            continue
        t, U = np.asarray(a.command_t, float), np.asarray(a.torque, float)
        if U.ndim != 2 or U.shape[0] == 0 or U.shape[0] != t.size:
            continue
        m = _window(t, t[0], t[0] + t_max)
        if m.sum() >= 1:
            panels.append((a, what, t[m], U[m]))
    if not panels:
        raise FigureSkipped(f"no recorded commands of team {team}")
    fig, ax = _new(1, len(panels), size=(6.0 * len(panels), 4.2))
    for k, (a, what, t, U) in enumerate(panels):
        axk = ax[0, k]
        for c in range(U.shape[1]):
            _line(axk, t, U[:, c], lw=0.9, label=f"U{c + 1}")
        axk.set_xlabel("t [s]")
        axk.set_ylabel("torque [N·m]")
        axk.set_title(f"{a.agent_id}: {what}")
        axk.grid(alpha=0.3)
        axk.legend(fontsize=7, ncol=4 if U.shape[1] > 4 else 1)
    return _save(fig, path)


# ----------------------------------------------------------------------------- Figs. 11-13
def _comparison(runs: Mapping, path, index: int, columns, title, team=None, window=None) -> Path:
    if len(runs) < 2:
        raise FigureSkipped("needs two runs (H∞ and H2)")
    first = next(iter(runs.values()))
    team = focus_team(first) if team is None else team
    picked = {}
    for label, run in runs.items():
        a = _agent(run, team, index)
        if a is not None and _planar(a) is not None:
            picked[label] = a
    if len(picked) < 2:
        raise FigureSkipped(f"team {team} agent {index} not recorded in two runs")
    fig, ax = _new(1, len(columns), size=(4.2 * len(columns), 4.0))
    ref_drawn = False
    for k, (label, a) in enumerate(picked.items()):
        color, ls, name = _label_style(label, k)
        t, S = np.asarray(a.state_t, float), np.asarray(a.state, float)
        m = _window(t, *window) if window else np.ones(t.size, bool)
        for c, (col, yname, unit, ang) in enumerate(columns):
            if col >= S.shape[1]:
                continue
            y = np.unwrap(S[:, col]) if ang else S[:, col]
            _line(ax[0, c], t[m], y[m], color=color, ls=ls, lw=1.2, label=name)
            ax[0, c].set_xlabel("t [s]")
            ax[0, c].set_ylabel(f"{yname} [{unit}]")
            ax[0, c].grid(alpha=0.3)
        ref = _ref(a)
        if ref is not None and not ref_drawn:
            tr, Xr = ref
            mr = _window(tr, *window) if window else np.ones(tr.size, bool)
            for c, (col, _, _, ang) in enumerate(columns):
                rcol = col if a.role == "leader" else col - 12
                y = np.unwrap(Xr[:, rcol]) if ang else Xr[:, rcol]
                _line(ax[0, c], tr[mr], y[mr], color="k", ls=":", lw=1.0, label="reference")
            ref_drawn = True
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(title + (f", {window[0]:g}-{window[1]:g} s" if window else ""))
    return _save(fig, path)


def _clip_window(runs, window, margin):
    if window is None:
        return None
    rngs = [r for r in (_run_range(run) for run in runs.values()) if r is not None]
    if not rngs:
        raise FigureSkipped("no recorded data")
    lo, hi = max(r[0] for r in rngs), min(r[1] for r in rngs)
    w0, w1 = max(window[0] - margin, lo), min(window[1] + margin, hi)
    if w1 <= w0:
        raise FigureSkipped(f"window {window[0]:g}-{window[1]:g} s outside the runs ({lo:g}-{hi:g} s)")
    return w0, w1


def plot_comparison_leader(runs: Mapping, path, team=None, window=None, margin: float = 10.0) -> Path:
    """Fig. 11: leader x_1, y_1, phi_1, phi_0 of the H∞ and H2 runs (and the reference), around
    `window` ± margin (the whole run when window is None)."""
    w = _clip_window(runs, window, margin)
    cols = [(0, "x_1", "m", False), (1, "y_1", "m", False), (2, "φ_1", "rad", True), (3, "φ_0", "rad", True)]
    return _comparison(runs, path, 0, cols, "Leader pose, H∞ vs H2", team, w)


def plot_comparison_leader_velocity(runs: Mapping, path, team=None, window=None, margin: float = 10.0) -> Path:
    """Fig. 12: leader v_0 and dphi_0 of the H∞ and H2 runs around the step window."""
    w = _clip_window(runs, window, margin)
    cols = [(4, "v_0", "m/s", False), (5, "dφ_0/dt", "rad/s", False)]
    return _comparison(runs, path, 0, cols, "Leader velocity, H∞ vs H2", team, w)


def plot_comparison_follower(runs: Mapping, path, team=None, follower: int = 1, window=None,
                             margin: float = 10.0) -> Path:
    """Fig. 13: follower 1 x, y, phi of the H∞ and H2 runs around the step window."""
    w = _clip_window(runs, window, margin)
    cols = [(12, "x", "m", False), (13, "y", "m", False), (14, "φ", "rad", True)]
    return _comparison(runs, path, follower, cols, f"Follower {follower} pose, H∞ vs H2", team, w)


def plot_step_overlay(runs: Mapping, path, window=(60.0, 70.0), margin: float = 10.0, team=None,
                      follower: int = 1) -> Path:
    """H∞ vs H2 position errors (and the leader's speed error) of the leader and follower 1 of
    `team` around the step-load window, the window shaded."""
    if len(runs) < 2:
        raise FigureSkipped("needs two runs (H∞ and H2)")
    w = _clip_window(runs, window, margin)
    first = next(iter(runs.values()))
    team = focus_team(first) if team is None else team
    panels = [(0, "position", "leader position error [m]"), (0, "speed", "leader speed error ṽ [m/s]"),
              (follower, "position", f"follower {follower} position error [m]"),
              (follower, "heading", f"follower {follower} heading error [rad]")]
    fig, ax = _new(2, 2, size=(11.0, 7.0))
    drawn = 0
    for k, (label, run) in enumerate(runs.items()):
        color, ls, name = _label_style(label, k)
        for p, (idx, what, ylabel) in enumerate(panels):
            a = _agent(run, team, idx)
            axp = ax[p // 2, p % 2]
            axp.set_ylabel(ylabel)
            axp.set_xlabel("t [s]")
            axp.grid(alpha=0.3)
            if a is None:
                continue
            s = agent_signals(a)
            t = s["t"]
            if what == "position":
                y = s["position"]
            elif what == "speed":
                y = s["velocity"].get("v")
            else:
                y = s["heading"].get("phi")
                y = None if y is None else wrap_angle(y)
            if y is None or t.size == 0:
                continue
            m = _window(t, *w)
            if m.any():
                _line(axp, t[m], y[m], color=color, ls=ls, lw=1.2, label=name)
                drawn += 1
    if drawn == 0:
        raise FigureSkipped(f"no tracking errors of team {team} inside {w[0]:g}-{w[1]:g} s")
    for p in range(4):
        axp = ax[p // 2, p % 2]
        if window is not None:
            axp.axvspan(max(window[0], w[0]), min(window[1], w[1]), color="0.85", zorder=0)
        if axp.lines:
            axp.legend(fontsize=8)
    fig.suptitle(f"Team {team}: step load {window[0]:g}-{window[1]:g} s, H∞ vs H2")
    return _save(fig, path)


# ----------------------------------------------------------------------------- formation error
def plot_formation_error(run, path, team: int | None = None) -> Path:
    """The position error relative to the actual anchor (formation_error.py, (29)/(30)) vs time:
    the followers of `team` against their leader, and every leader against team 1's, each beside
    its tracking error ‖X − X_r‖ (dotted)."""
    team = focus_team(run) if team is None else team
    plan, why = run_plan(run)
    groups = [[a for a in run.followers() if a.team == team], [a for a in run.leaders() if a.team != 1]]
    titles = [f"team {team} followers vs their leader's actual pose (30)", "leaders vs team 1's actual leader (29)"]
    fig, ax = _new(1, 2, size=(12.0, 4.5))
    drawn = 0
    for axk, agents, title in zip(ax[0], groups, titles):
        for k, a in enumerate(agents):
            s = formation_series(run, a, plan, why)
            if not s.get("available"):
                continue
            c = TEAM_COLORS[k % len(TEAM_COLORS)]
            name = a.agent_id.split("/")[-1] if a.role == "follower" else a.agent_id
            _line(axk, s["t"], np.linalg.norm(s["error"], axis=1), color=c, lw=1.2, label=name)
            sig = agent_signals(a)
            if sig["position"] is not None:
                _line(axk, sig["t"], sig["position"], color=c, ls=":", lw=0.9)
            drawn += 1
        axk.set_xlabel("t [s]")
        axk.set_ylabel("position error [m]")
        axk.set_title(title, fontsize=10)
        axk.grid(alpha=0.3)
        if axk.lines:
            axk.legend(fontsize=7, ncol=2, title="solid: vs actual anchor, dotted: tracking", title_fontsize=7)
    if drawn == 0:
        raise FigureSkipped("no agent with a formation error (no recorded anchor states or plan)")
    fig.suptitle("Formation as the robots see it")
    return _save(fig, path)


# ----------------------------------------------------------------------------- the set
def _pick_pair(runs: Mapping):
    labels = list(runs)
    if "hinf" in runs and "h2" in runs:
        return {"hinf": runs["hinf"], "h2": runs["h2"]}
    return {labels[0]: runs[labels[0]], labels[1]: runs[labels[1]]} if len(labels) >= 2 else {}


def make_figures(runs: Mapping, out_dir, snapshots=(0.0, 80.0, 170.0), obstacles=None,
                 step_window=(60.0, 70.0), early_s: float = 10.0, team: int | None = None,
                 progress=None, only: Iterable | None = None) -> dict:
    """All figures into out_dir: {"figures": {name: {"path", "caption", "label"}}, "skipped": {name:
    reason}}.  Per-run figures are suffixed with the run label; comparison figures need two runs
    (hinf and h2 if present, else the first two).  `only`: draw just the figures whose name starts
    with one of these prefixes (e.g. ["fig05", "step"]); None: all."""
    out_dir = Path(out_dir)
    figs, skipped = {}, {}
    only = None if only is None else tuple(str(o) for o in only)

    def attempt(name, caption, label, fn, *args, **kw):
        if only is not None and not name.startswith(only):
            return
        try:
            p = fn(*args, **kw)
            figs[name] = {"path": str(p), "caption": caption, "label": label}
            if progress:
                progress(f"wrote {p}")
        except FigureSkipped as exc:
            skipped[name] = str(exc)
            if progress:
                progress(f"skipped {name}: {exc}")

    for label, run in runs.items():
        try:
            tm = focus_team(run) if team is None else team
        except FigureSkipped as exc:
            skipped[f"{label}: all"] = str(exc)
            continue
        obst = obstacles
        suffix = f"_{label}"
        attempt(f"fig05_trajectories{suffix}", f"Fig. 5 analogue ({label}): planar formation trajectories",
                label, plot_trajectories, run, out_dir / f"fig05_trajectories{suffix}.png", snapshots, obst)
        attempt(f"fig06_leader_tracking{suffix}", f"Fig. 6 analogue ({label}): team {tm} leader pose",
                label, plot_leader_tracking, run, out_dir / f"fig06_leader_tracking{suffix}.png", tm)
        attempt(f"fig07_leader_velocity{suffix}", f"Fig. 7 analogue ({label}): team {tm} leader velocities",
                label, plot_leader_velocity, run, out_dir / f"fig07_leader_velocity{suffix}.png", tm)
        attempt(f"fig08_follower_tracking{suffix}", f"Fig. 8 analogue ({label}): team {tm} follower 1 pose",
                label, plot_follower_tracking, run, out_dir / f"fig08_follower_tracking{suffix}.png", tm)
        attempt(f"fig09_joint_error{suffix}", f"Fig. 9 analogue ({label}): average biped joint-space error",
                label, plot_joint_error, run, out_dir / f"fig09_joint_error{suffix}.png", early_s)
        attempt(f"fig10_torques{suffix}", f"Fig. 10 analogue ({label}): team {tm} torques",
                label, plot_torques, run, out_dir / f"fig10_torques{suffix}.png", tm, 1, early_s)
        attempt(f"formation_error{suffix}", f"Formation relative to the actual leaders ({label}), team {tm}",
                label, plot_formation_error, run, out_dir / f"formation_error{suffix}.png", tm)
    pair = _pick_pair(runs)
    if pair:
        names = " vs ".join(pair)
        tm = team
        attempt("fig11_leader_comparison", f"Fig. 11 analogue: leader pose, {names}", names,
                plot_comparison_leader, pair, out_dir / "fig11_leader_comparison.png", tm, step_window)
        attempt("fig12_leader_velocity_comparison", f"Fig. 12 analogue: leader velocity, {names}", names,
                plot_comparison_leader_velocity, pair, out_dir / "fig12_leader_velocity_comparison.png", tm,
                step_window)
        attempt("fig13_follower_comparison", f"Fig. 13 analogue: follower 1 pose, {names}", names,
                plot_comparison_follower, pair, out_dir / "fig13_follower_comparison.png", tm, 1, step_window)
        if step_window is not None:
            attempt("step_error_comparison", f"Tracking errors around the step window, {names}", names,
                    plot_step_overlay, pair, out_dir / "step_error_comparison.png", step_window, 10.0, tm)
    else:
        skipped["comparison"] = "one run only: the H∞-vs-H2 figures need two"
    return {"figures": figs, "skipped": skipped}
