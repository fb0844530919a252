"""Top-view animation of a recorded run: `formation.mp4` when `ffmpeg` is on PATH (matplotlib's
FFMpegWriter), else an animated GIF `formation.gif` (matplotlib's PillowWriter, Pillow).

    write_animation(run, out_dir, ...) -> {"path", "format", "frames", "fps", "speedup", ...}
    foxglove_note(runs) -> Markdown lines: the topics and frames to add in Foxglove

Each robot is an oriented glyph at its recorded pose: a leader as its tractor (at P0 = P1 + d e_1,
heading phi_0) and trailer (at P1, heading phi_1) rectangles joined by the drawbar, a follower as an
arrowhead at X_R pointing along phi_R. Its reference (the controller's recorded X_r) is the same
glyph, faded: the ghost. Obstacles, the leaders' reference paths and the path each leader has
travelled so far are drawn too, with the simulated time.  Glyphs have the tractor_trailer.urdf /
biped.urdf sizes, enlarged by `glyph_scale` (auto: a leader spans ~4 % of the view, at most x3) so
that they read on a whole-run view; an agent the simulator froze turns grey.  Frames are taken every 1/fps s of simulated time (real-time playback);
a run longer than `max_frames` frames is subsampled evenly instead (faster playback, `speedup`).
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from .figures import TEAM_COLORS
from .metrics import diverged_at

DEFAULT_FPS = {"gif": 10, "mp4": 20}
DEFAULT_MAX_FRAMES = 200          # a 200 s run: 1 frame per simulated second, 20 s at 10 fps
SIZE_IN, DPI = (9.0, 4.8), 100    # 900 x 480 px (even sizes, as yuv420p H.264 wants)
_AXES_RECT = (0.07, 0.19, 0.91, 0.75)   # figure fraction: room for the title, tick labels and the legend below
GHOST_ALPHA = 0.3
FROZEN_COLOR = "0.8"              # an agent the simulator froze (diverged, N25)
# glyph outlines [m] in the body frame (x forward), sizes of the URDFs' boxes
_TRACTOR = np.array([[-0.05, -0.05], [0.08, -0.05], [0.11, -0.025], [0.11, 0.025], [0.08, 0.05],
                     [-0.05, 0.05]])                 # about P0; pointed front: the heading
_TRAILER = np.array([[-0.07, -0.05], [0.07, -0.05], [0.07, 0.05], [-0.07, 0.05]])   # about P1
_BIPED = np.array([[0.12, 0.0], [-0.08, 0.08], [-0.03, 0.0], [-0.08, -0.08]])        # about X_R


class AnimationSkipped(Exception):
    """The run has nothing to animate (the message says why)."""


def choose_format(fmt: str | None = None) -> str:
    """"mp4" when ffmpeg is on PATH, else "gif"; an explicit fmt is checked."""
    if fmt is None:
        return "mp4" if shutil.which("ffmpeg") else "gif"
    if fmt not in DEFAULT_FPS:
        raise ValueError(f"animation format '{fmt}': expected one of {', '.join(DEFAULT_FPS)}")
    if fmt == "mp4" and not shutil.which("ffmpeg"):
        raise ValueError("animation format mp4: no ffmpeg on PATH (use gif)")
    return fmt


def frame_times(t0: float, t1: float, fps: float, max_frames: int) -> np.ndarray:
    """Frame times: every 1/fps s from t0 (real-time playback), or, beyond max_frames frames,
    max_frames times spread evenly over [t0, t1]."""
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"animation fps must be a positive number, got {fps!r}")
    if int(max_frames) < 1:
        raise ValueError(f"animation max_frames must be >= 1, got {max_frames!r}")
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    if n <= int(max_frames):
        return t0 + np.arange(n) / fps
    return np.linspace(t0, t1, int(max_frames))


def _interp(tq, t, y):
    """y (N, k) at the times tq, NaN outside [t[0], t[-1]]; angles must be unwrapped already."""
    return np.column_stack([np.interp(tq, t, y[:, c], left=np.nan, right=np.nan) for c in range(y.shape[1])])


def _poses(agent, tq):
    """(actual, reference) poses at tq: leader [x1, y1, phi1, phi0], follower [x, y, phi]; either
    None when not recorded."""
    k = 4 if agent.role == "leader" else 3
    first = 0 if agent.role == "leader" else 12
    out = []
    for t, X, c0 in ((agent.state_t, agent.state, first), (agent.diag_t, agent.reference_state, 0)):
        t, X = np.asarray(t, dtype=float), np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[0] < 1 or X.shape[0] != t.size or X.shape[1] < c0 + k:
            out.append(None)
            continue
        order = np.argsort(t, kind="stable")
        Y = X[order, c0:c0 + k].copy()
        Y[:, 2:] = np.unwrap(Y[:, 2:], axis=0)
        out.append(_interp(tq, t[order], Y))
    return out


def _place(shape, x, y, phi, scale):
    c, s = math.cos(phi), math.sin(phi)
    return scale * shape @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def leader_glyph(pose, d: float, scale: float):
    """(tractor, trailer, drawbar) outlines of a leader pose [x1, y1, phi1, phi0]; the glyph is
    scaled about the trailer point P1 (so P0 is drawn scale*d ahead of it)."""
    x1, y1, f1, f0 = pose
    p0 = np.array([x1, y1]) + scale * d * np.array([math.cos(f1), math.sin(f1)])
    return (_place(_TRACTOR, p0[0], p0[1], f0, scale), _place(_TRAILER, x1, y1, f1, scale),
            np.array([[x1, y1], p0]))


def follower_glyph(pose, scale: float):
    return _place(_BIPED, pose[0], pose[1], pose[2], scale)


def _tracks(run, tq):
    tracks = []
    for aid, a in run.agents.items():
        actual, ref = _poses(a, tq)
        if actual is None:
            continue
        frozen = diverged_at(a)
        tracks.append({"id": aid, "team": a.team, "role": a.role, "actual": actual, "ref": ref,
                       "color": TEAM_COLORS[(a.team - 1) % len(TEAM_COLORS)],
                       "frozen_from": math.inf if frozen is None else frozen})
    if not tracks:
        raise AnimationSkipped("no recorded agent states")
    return tracks


def _bounds(parts):
    xy = np.vstack(parts) if parts else np.zeros((0, 2))
    xy = xy[np.isfinite(xy).all(axis=1)]
    return (xy.min(axis=0), xy.max(axis=0)) if xy.size else None


def _extent(tracks, obstacles):
    """The view: the references (else the states) and obstacles, widened by the recorded poses
    within a quarter of its size (+2 m) of it, so that an agent that ran away (frozen far off,
    N25) does not shrink everything else to dots."""
    refs = [tr["ref"][:, :2] for tr in tracks if tr["ref"] is not None]
    acts = [tr["actual"][:, :2] for tr in tracks]
    lo, hi = _bounds(refs) or _bounds(acts) or (np.zeros(2), np.ones(2))
    for (cx, cy), r in obstacles:
        lo, hi = np.minimum(lo, [cx - r, cy - r]), np.maximum(hi, [cx + r, cy + r])
    pad = 0.25 * float(max(hi - lo)) + 2.0
    near = [a[np.all((a >= lo - pad) & (a <= hi + pad), axis=1)] for a in acts]
    found = _bounds(near)
    if found is not None:
        lo, hi = np.minimum(lo, found[0]), np.maximum(hi, found[1])
    return lo, hi


def _auto_scale(lo, hi, d):
    """Glyph scale so that a leader (~d + 0.18 m long) spans ~4 % of the wider view side, within
    [1, 3] (at 3 a biped glyph is 0.6 m long: still apart at the paper's 0.7-0.8 m spacing)."""
    span = float(max(hi - lo))
    return float(np.clip(0.04 * span / (d + 0.18), 1.0, 3.0))


class _GifFrames(PillowWriter):
    """PillowWriter keeping each frame as an 8-bit palette image (the first frame's palette), so a
    long animation holds ~1 byte per pixel and frame in memory rather than 3."""

    def setup(self, fig, outfile, dpi=None):
        super().setup(fig, outfile, dpi=dpi)
        self._palette = None

    def grab_frame(self, **savefig_kwargs):
        super().grab_frame(**savefig_kwargs)
        frame = self._frames[-1]                          # a PIL image (RGB: the frames are opaque)
        if self._palette is None:
            self._palette = frame.quantize(colors=255, method=_MEDIANCUT)
        self._frames[-1] = frame.quantize(palette=self._palette, dither=_NO_DITHER)


_MEDIANCUT, _NO_DITHER = 0, 0                             # PIL.Image.Quantize.MEDIANCUT, Dither.NONE


def _writer(fmt: str, fps: float):
    if fmt == "mp4":
        return FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    return _GifFrames(fps=fps)


class _BlitCanvas(FigureCanvasAgg):
    """Agg canvas whose raw RGBA output (what the movie writers grab through savefig) is its buffer
    as it stands, without a redraw: each frame is blitted onto the static scene (`_Frames`)."""

    def print_raw(self, filename_or_obj, **_savefig_options):      # facecolor etc.: already drawn
        filename_or_obj.write(self.get_renderer().buffer_rgba())

    print_rgba = print_raw


class _Frames:
    """Blitting: the static scene is drawn once; per frame only the moving artists are drawn over
    its pixels (a full redraw of the scene per frame costs ~50x more)."""

    def __init__(self, fig, ax, moving):
        self.fig, self.ax, self.moving = fig, ax, moving
        FigureCanvasAgg.draw(fig.canvas)                   # the static scene (moving artists are animated)
        self.background = fig.canvas.copy_from_bbox(fig.bbox)

    def draw(self):
        self.fig.canvas.restore_region(self.background)
        for a in self.moving:
            if a.get_visible():
                self.ax.draw_artist(a)


def _legend(fig, tracks, scale):
    teams = sorted({tr["team"] for tr in tracks})
    handles = [Patch(color=TEAM_COLORS[(i - 1) % len(TEAM_COLORS)], label=f"team {i}") for i in teams]
    handles += [Patch(fc="0.6", ec="k", label="tractor-trailer"),
                Line2D([], [], marker=(3, 0, -90), ls="none", mfc="0.6", mec="k", ms=9, label="biped"),
                Patch(fc="0.6", alpha=GHOST_ALPHA * 2, ec="0.3", ls="--", label="reference (ghost)"),
                Line2D([], [], color="k", ls="--", lw=0.7, alpha=0.5, label="leader reference path")]
    if any(math.isfinite(tr["frozen_from"]) for tr in tracks):
        handles.append(Patch(fc=FROZEN_COLOR, ec="k", label="frozen (diverged)"))
    fig.legend(handles=handles, loc="lower center", fontsize=8, ncols=min(len(handles), 9),
               title=f"glyphs enlarged ×{scale:.1f}" if scale > 1.0 else None, title_fontsize=8)


def _scene(tracks, obstacles, lo, hi, scale, title):
    """The figure with every static element and one artist set per agent (updated per frame)."""
    fig = Figure(figsize=SIZE_IN, dpi=DPI)      # no layout engine: savefig must not redraw (_BlitCanvas)
    _BlitCanvas(fig)
    ax = fig.add_axes(_AXES_RECT)
    margin = 0.03 * float(max(hi - lo)) + 0.3 * scale
    ax.set_xlim(lo[0] - margin, hi[0] + margin)
    ax.set_ylim(lo[1] - margin, hi[1] + margin)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)
    for (cx, cy), r in obstacles:
        ax.add_patch(Circle((cx, cy), r, color="0.4", alpha=0.45, zorder=1))
    for tr in tracks:
        c = tr["color"]
        arts = {}
        if tr["role"] == "leader":
            if tr["ref"] is not None:
                ax.plot(tr["ref"][:, 0], tr["ref"][:, 1], color="k", ls="--", lw=0.7, alpha=0.5, zorder=1)
            arts["trail"] = ax.plot([], [], color=c, lw=1.0, alpha=0.8, zorder=2)[0]
            n_poly = 2
        else:
            n_poly = 1
        arts["ghost"] = [ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, fc=c, alpha=GHOST_ALPHA,
                                              ec=c, ls="--", lw=0.6, zorder=3)) for _ in range(n_poly)]
        arts["body"] = [ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, fc=c, ec="k", lw=0.6, zorder=5))
                        for _ in range(n_poly)]
        if tr["role"] == "leader":
            arts["bar"] = ax.plot([], [], color="k", lw=1.0, zorder=4)[0]
        tr["artists"] = arts
    stamp = fig.text(0.01, 0.985, "", ha="left", va="top", fontsize=11, family="monospace",
                     bbox={"fc": "white", "ec": "0.5", "alpha": 0.85})     # outside the data
    _legend(fig, tracks, scale)
    moving = [a for tr in tracks for v in tr["artists"].values() for a in (v if isinstance(v, list) else [v])]
    moving = sorted(moving, key=lambda a: a.get_zorder()) + [stamp]
    for a in moving:
        a.set_animated(True)             # left out of the full draw: blitted per frame
    return fig, ax, stamp, moving


def _set_glyph(polys, outlines, visible):
    for poly, xy in zip(polys, outlines):
        if visible:
            poly.set_xy(xy)
        poly.set_visible(visible)


def _draw_frame(tracks, k, t, d, scale):
    """Move every agent's artists to frame k at time t (hidden where the agent has no sample;
    grey from the time the simulator froze it)."""
    for tr in tracks:
        arts = tr["artists"]
        for poly in arts["body"]:
            poly.set_facecolor(FROZEN_COLOR if t >= tr["frozen_from"] else tr["color"])
        for key, series in (("body", tr["actual"]), ("ghost", tr["ref"])):
            pose = None if series is None else series[k]
            ok = pose is not None and bool(np.isfinite(pose).all())
            if tr["role"] == "leader":
                glyph = leader_glyph(pose, d, scale) if ok else (None, None, None)
                _set_glyph(arts[key], glyph[:2], ok)
                if key == "body":
                    arts["bar"].set_data(*(glyph[2].T if ok else ([], [])))
            else:
                _set_glyph(arts[key], [follower_glyph(pose, scale) if ok else None], ok)
        if tr["role"] == "leader":
            past = tr["actual"][:k + 1, :2]
            past = past[np.isfinite(past).all(axis=1)]
            arts["trail"].set_data(past[:, 0], past[:, 1])


def _run_range(run):
    ts = [np.asarray(a.state_t, dtype=float) for a in run.agents.values() if np.size(a.state_t)]
    if not ts:
        raise AnimationSkipped("no recorded agent states")
    return float(min(t.min() for t in ts)), float(max(t.max() for t in ts))


def write_animation(run, out_dir, name: str = "formation", fps: float | None = None,
                    max_frames: int = DEFAULT_MAX_FRAMES, obstacles=None, fmt: str | None = None,
                    glyph_scale: float | None = None, hitch_length: float | None = None,
                    label: str | None = None, progress=None) -> dict:
    """Write `<name>.mp4` (ffmpeg on PATH) or `<name>.gif` of `run` (RunData) into out_dir.

    obstacles: [(center, radius)]; hitch_length: the tractor-trailer d (None: the nominal
    parameters); progress(msg): called as frames are written.  Returns {"path", "format",
    "label", "frames", "fps", "t_start_s", "t_end_s", "speedup", "glyph_scale", "bytes"}.  Raises
    AnimationSkipped when the run has no agent states, ValueError on bad options."""
    fmt = choose_format(fmt)
    fps = float(DEFAULT_FPS[fmt] if fps is None else fps)
    t0, t1 = _run_range(run)
    tq = frame_times(t0, t1, fps, max_frames)
    if hitch_length is None:
        from hybrid_team_control.models.params import load_tractor_trailer
        hitch_length = load_tractor_trailer().d
    d = float(hitch_length)
    obstacles = [((float(c[0]), float(c[1])), float(r)) for c, r in (obstacles or ())]
    tracks = _tracks(run, tq)
    lo, hi = _extent(tracks, obstacles)
    scale = float(glyph_scale) if glyph_scale is not None else _auto_scale(lo, hi, d)
    dt = (tq[1] - tq[0]) if tq.size > 1 else 1.0
    digits = max(1, math.ceil(-math.log10(dt) - 1e-9)) if dt < 1 else 1
    speed = float(dt * fps)
    title = (f"{label + ': ' if label else ''}top view, {len(tracks)} agents"
             + (f", playback ×{speed:.3g}" if speed > 1 + 1e-9 else ""))
    fig, ax, stamp, moving = _scene(tracks, obstacles, lo, hi, scale, title)
    frames = _Frames(fig, ax, moving)
    path = Path(out_dir) / f"{name}.{fmt}"
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = _writer(fmt, fps)
    every = max(1, tq.size // 10)
    with writer.saving(fig, str(path), DPI):
        for k, t in enumerate(tq):
            _draw_frame(tracks, k, t, d, scale)
            stamp.set_text(f"t = {t:.{digits}f} s")
            frames.draw()
            writer.grab_frame()
            if progress and ((k + 1) % every == 0 or k + 1 == tq.size):
                progress(f"animation: frame {k + 1}/{tq.size} (t = {t:.1f} s)")
    return {"path": str(path), "format": fmt, "label": label or "", "frames": int(tq.size), "fps": fps,
            "t_start_s": t0, "t_end_s": t1, "speedup": speed, "glyph_scale": scale,
            "bytes": path.stat().st_size}


def report_animation(runs, out_dir, rcfg, obstacles=None, hitch_length=None, progress=None) -> dict | None:
    """The report's animation (report config keys animation, animation_fps, animation_max_frames):
    `formation.<mp4|gif>` of the first run; None when turned off, {"skipped": reason} when the run
    has nothing to draw."""
    if not rcfg.get("animation", True) or not runs:
        return None
    label, run = next(iter(runs.items()))
    try:
        return write_animation(run, out_dir, fps=rcfg.get("animation_fps"), obstacles=obstacles,
                               max_frames=rcfg.get("animation_max_frames") or DEFAULT_MAX_FRAMES,
                               hitch_length=hitch_length, label=label, progress=progress)
    except AnimationSkipped as exc:
        if progress:
            progress(f"skipped the animation: {exc}")
        return {"skipped": str(exc)}


# ----------------------------------------------------------------------------- report.md
VIS_TOPICS = ("/tf", "/formation/markers")


def _has_visualization(run) -> bool:
    counts = getattr(run, "message_counts", None) or {}
    return any(t in counts for t in VIS_TOPICS) or any(t.endswith("/joint_states") for t in counts)


def foxglove_note(runs, animation: dict | None = None, md_dir=None) -> list:
    """Markdown lines: the animation (if written) and how to watch the recordings in Foxglove."""
    out = []
    if animation and animation.get("path"):
        rel = Path(animation["path"]).name if md_dir is None else \
            Path(animation["path"]).resolve().relative_to(Path(md_dir).resolve())
        link = f"![Formation animation]({rel})" if animation["format"] == "gif" else f"[{rel}]({rel})"
        out += ["## Animation", "", f"Top view of `{animation['label']}`: {animation['frames']} frames at "
                f"{animation['fps']:g} fps, {animation['t_start_s']:.1f}–{animation['t_end_s']:.1f} s of "
                f"simulated time (playback ×{animation['speedup']:.3g}); robots as glyphs ×"
                f"{animation['glyph_scale']:.1f}, faded: their reference X_r.", "", link, ""]
    elif animation and animation.get("skipped"):
        out += ["## Animation", "", f"Not written: {animation['skipped']}.", ""]
    out += ["## Open in Foxglove", "",
            "Open the MCAP in Foxglove (open local file). It stores the ros2msg schemas of its topics, so "
            "Foxglove decodes this project's own messages (agent states, commands, diagnostics, "
            "`/formation/reference`) for Plot and Raw Messages panels; a 3D panel has nothing to draw "
            "from those types.",
            "",
            "A recording made while the visualization node ran also holds the standard topics; add them "
            "to a 3D panel with display frame `world`:",
            "",
            "- `/tf`: frames `teamI/leader/base_link` (tractor), `teamI/leader/trailer_link` (trailer), "
            "`teamI/followerJ/base_link` (biped torso), all under `world`;",
            "- `/teamI/leader/joint_states` (the hitch angle) and `/teamI/followerJ/joint_states` "
            "(the 12 joints), which animate the URDFs installed as "
            "`share/hybrid_team_control/urdf/tractor_trailer.urdf` and `biped.urdf`;",
            "- `/formation/markers`: reference positions, the planned path, obstacles, a line per team.",
            "", "| recording | standard visualization topics |", "|---|---|"]
    for label, run in runs.items():
        has = _has_visualization(run)
        out.append(f"| {label}: `{run.path}` | " + ("yes" if has else
                   "none (recorded without the visualization node)") + " |")
    return out + [""]
