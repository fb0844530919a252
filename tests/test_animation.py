"""The report's animation (issue 17 item 3): formation.gif (or .mp4 where ffmpeg is on PATH) of a
recorded run, its frame count for the run length and frame rate, a first frame that is not blank,
glyphs at the recorded poses, the report's hook (default on, --no-animation) and the Foxglove note."""
import math
import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from hybrid_team_sim.recording.run_data import AgentSeries, RunData
from hybrid_team_sim.report import animation
from hybrid_team_sim.report.report import main as report_main
from hybrid_team_sim.report.report import write_report

TAB_BLUE = np.array([31, 119, 180])        # team 1 (figures.TEAM_COLORS[0])
OBSTACLE_YAML = "obstacles:\n  - {center: [1.0, 1.0], radius: 0.3}\n"


def small_run(T=3.0, hz=50.0, teams=2, followers=2, counts=None):
    """Leaders on a straight line at 0.3 m/s, followers behind them; every pose starts off its
    reference (the ghost) and converges."""
    t = np.arange(0.0, T + 1e-9, 1.0 / hz)
    decay = np.exp(-t)
    agents = {}
    for i in range(1, teams + 1):
        ref = np.zeros((t.size, 9))
        ref[:, 0], ref[:, 1] = 0.3 * t, 2.0 * (i - 1)
        X = np.zeros((t.size, 6))
        X[:, :2] = ref[:, :2] + 0.4 * decay[:, None]
        X[:, 2], X[:, 3] = 0.3 * decay, 0.6 * decay                # trailer and tractor headings
        agents[f"team{i}/leader"] = AgentSeries(f"team{i}/leader", i, 0, "leader", state_t=t, state=X,
                                                diag_t=t, reference_state=ref)
        for j in range(1, followers + 1):
            fr = np.zeros((t.size, 9))
            fr[:, 0], fr[:, 1] = ref[:, 0] - 0.8, ref[:, 1] + (0.7 if j % 2 else -0.7)
            F = np.zeros((t.size, 27))
            F[:, 12:14] = fr[:, :2] - 0.3 * decay[:, None]
            F[:, 14] = 0.5 * decay
            agents[f"team{i}/follower{j}"] = AgentSeries(f"team{i}/follower{j}", i, j, "follower", state_t=t,
                                                         state=F, diag_t=t, reference_state=fr)
    return RunData(path="small.mcap", agents=agents, reference_t=np.zeros(0), r01=np.zeros((0, 9)),
                   offsets={}, clock=t, metadata={"hybrid_team": {"scenario_yaml": OBSTACLE_YAML}},
                   message_counts=counts or {"/clock": t.size})


def gif_frames(path):
    with Image.open(path) as im:
        n, durations = im.n_frames, []
        for k in range(n):
            im.seek(k)
            durations.append(im.info.get("duration"))
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=float)
    return n, durations, first


def test_frame_times_real_time_then_subsampled():
    assert animation.frame_times(0.0, 3.0, 10, 200) == pytest.approx(np.arange(31) / 10)
    sub = animation.frame_times(0.0, 200.0, 10, 200)
    assert sub.size == 200 and sub[0] == 0.0 and sub[-1] == 200.0
    assert animation.frame_times(5.0, 5.0, 10, 200).tolist() == [5.0]
    with pytest.raises(ValueError, match="fps"):
        animation.frame_times(0.0, 1.0, 0, 10)
    with pytest.raises(ValueError, match="max_frames"):
        animation.frame_times(0.0, 1.0, 10, 0)


def test_glyphs_sit_at_the_recorded_poses_and_point_along_the_headings():
    d, s = 0.2, 2.0
    x1, y1, f1, f0 = 1.0, -2.0, 0.4, 0.9
    tractor, trailer, bar = animation.leader_glyph((x1, y1, f1, f0), d, s)
    p0 = np.array([x1, y1]) + s * d * np.array([math.cos(f1), math.sin(f1)])
    assert np.allclose(bar, [[x1, y1], p0])
    assert trailer.mean(axis=0) == pytest.approx([x1, y1])              # centred on P1
    front = tractor[np.argsort(tractor @ [math.cos(f0), math.sin(f0)])[-2:]].mean(axis=0)
    assert front == pytest.approx(p0 + 0.11 * s * np.array([math.cos(f0), math.sin(f0)]))   # nose ahead of P0
    arrow = animation.follower_glyph((3.0, 4.0, -1.0), s)
    tip = arrow[0] - [3.0, 4.0]
    assert math.atan2(tip[1], tip[0]) == pytest.approx(-1.0) and np.linalg.norm(tip) == pytest.approx(0.12 * s)


def test_gif_has_the_frames_of_the_run_and_a_drawn_first_frame(tmp_path, capsys):
    run = small_run(T=3.0)
    info = animation.write_animation(run, tmp_path, fmt="gif", fps=10, obstacles=[((1.0, 1.0), 0.3)],
                                     label="small", progress=print)
    path = tmp_path / "formation.gif"
    assert info["path"] == str(path) and path.stat().st_size == info["bytes"] > 10_000
    n, durations, first = gif_frames(path)
    assert n == info["frames"] == 31                                    # 3 s at 10 fps, both ends
    assert set(durations) == {100}                                      # ms: real-time playback
    assert first.std() > 20.0, first.std()                              # not a blank frame
    blue = np.all(np.abs(first - TAB_BLUE) < 30, axis=2).sum()
    assert blue > 100, blue                                             # team 1's glyphs are drawn
    out = capsys.readouterr().out
    assert "animation: frame 31/31" in out


def test_a_200_s_run_is_subsampled_to_max_frames_and_stays_small(tmp_path):
    run = small_run(T=200.0, hz=10.0)
    info = animation.write_animation(run, tmp_path, fmt="gif")
    n, durations, _ = gif_frames(info["path"])
    assert n == info["frames"] == animation.DEFAULT_MAX_FRAMES == 200
    assert set(durations) == {1000 // animation.DEFAULT_FPS["gif"]}
    assert info["speedup"] == pytest.approx(200.0 / 199 * 10)
    assert info["bytes"] < 3_000_000, info["bytes"]


def test_a_frozen_agent_turns_grey_and_a_runaway_one_does_not_shrink_the_view(tmp_path):
    run = small_run(T=2.0)
    held, away = run.agents["team1/follower1"], run.agents["team1/follower2"]
    for a, late in ((held, None), (away, 1e4)):
        a.state_status = (a.state_t >= 1.0).astype(np.int64)            # AgentState.STATUS_FROZEN = 1
        k = int(np.argmax(a.state_status))
        a.state[k:] = a.state[k] if late is None else late               # held, or blown up (N25)
    tq = animation.frame_times(0.0, 2.0, 10, 200)
    lo, hi = animation._extent(animation._tracks(run, tq), [])
    assert np.all(hi - lo < 10.0), (lo, hi)
    info = animation.write_animation(run, tmp_path, fmt="gif")
    grey = []
    with Image.open(info["path"]) as im:
        for k in (0, im.n_frames - 1):
            im.seek(k)
            axes = np.asarray(im.convert("RGB"))[35:400]      # below the time stamp, above the legend (grey patch)
            grey.append(np.all(axes == 204, axis=2).sum())                  # FROZEN_COLOR 0.8
    assert grey[1] - grey[0] > 15, grey                                  # the held follower's glyph, grey


def test_format_follows_ffmpeg_on_path(monkeypatch):
    monkeypatch.setattr(animation.shutil, "which", lambda name: None)
    assert animation.choose_format() == "gif"
    with pytest.raises(ValueError, match="no ffmpeg"):
        animation.choose_format("mp4")
    with pytest.raises(ValueError, match="expected one of"):
        animation.choose_format("avi")
    monkeypatch.setattr(animation.shutil, "which", lambda name: "/usr/bin/" + name)
    assert animation.choose_format() == "mp4"


def mp4_frames(path) -> int:
    """Decoded video frames of an MP4: ffprobe's count, else what `ffmpeg -f null` decoded."""
    if shutil.which("ffprobe"):
        out = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                              "stream=nb_read_frames", "-of", "csv=p=0", str(path)],
                             capture_output=True, text=True, check=True, timeout=60).stdout
        return int(out.strip())
    err = subprocess.run(["ffmpeg", "-nostdin", "-i", str(path), "-map", "0:v:0", "-f", "null", "-"],
                         capture_output=True, text=True, check=True, timeout=60).stderr
    return int(re.findall(r"frame=\s*(\d+)", err)[-1])


@pytest.mark.skipif(not shutil.which("ffmpeg"), reason="no ffmpeg on PATH (the GIF is written instead)")
def test_mp4_has_the_frames_of_the_run(tmp_path):
    info = animation.write_animation(small_run(T=2.0), tmp_path, fps=20)
    assert info["format"] == "mp4" and info["path"].endswith("formation.mp4") and info["frames"] == 41
    assert mp4_frames(info["path"]) == 41


def test_nothing_to_animate_is_said():
    run = small_run(T=1.0)
    for a in run.agents.values():
        a.state_t, a.state = np.zeros(0), np.zeros((0, 0))
    with pytest.raises(animation.AnimationSkipped, match="no recorded agent states"):
        animation.write_animation(run, "/nonexistent-never-written")
    assert animation.report_animation({"x": run}, "/nonexistent", {"animation": True}) == \
        {"skipped": "no recorded agent states"}


def test_report_writes_the_animation_and_the_foxglove_note(tmp_path):
    runs = {"hinf": small_run(T=4.0), "h2": small_run(T=4.0, counts={"/tf": 10, "/formation/markers": 1})}
    res = write_report(runs, tmp_path, config={"json_next_to_bag": False, "snapshots": [0, 2], "figures": ["fig05"]},
                       progress=None)
    anim, ext = res["animation"], animation.choose_format()           # gif here unless ffmpeg is on PATH
    assert anim["format"] == ext and anim["label"] == "hinf"
    assert anim["frames"] == 4 * animation.DEFAULT_FPS[ext] + 1 and anim["fps"] == animation.DEFAULT_FPS[ext]
    assert (tmp_path / f"formation.{ext}").is_file() and not list(tmp_path.glob("formation*.png"))
    md = (tmp_path / "report.md").read_text()
    assert ("![Formation animation](formation.gif)" if ext == "gif" else "[formation.mp4](formation.mp4)") in md
    assert "## Open in Foxglove" in md
    for name in ("/tf", "/formation/markers", "/teamI/leader/joint_states", "/teamI/followerJ/joint_states",
                 "`world`", "teamI/leader/base_link", "teamI/leader/trailer_link", "teamI/followerJ/base_link",
                 "tractor_trailer.urdf"):
        assert name in md, name
    assert "| hinf: `small.mcap` | none (recorded without the visualization node) |" in md
    assert "| h2: `small.mcap` | yes |" in md
    assert md.index("## Open in Foxglove") < md.index("## How the metrics were computed")


def test_report_command_animates_by_default_and_not_with_no_animation(tmp_path, capsys):
    pytest.importorskip("hybrid_team_sim.recording.mcap_writer")
    from test_metrics import synthetic_run, write_mcap
    bag = tmp_path / "run.mcap"
    write_mcap(synthetic_run(T=6.0, dt=0.5, teams=1, followers=1), bag)
    common = [str(bag), "--labels", "hinf", "--figures", "fig05", "--no-bag-json"]
    assert report_main(common + ["--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    ext = animation.choose_format()
    n = 6 * animation.DEFAULT_FPS[ext] + 1
    assert (tmp_path / "a" / f"formation.{ext}").is_file() and f"[report]   animation: frame {n}/{n}" in out
    assert report_main(common + ["--out", str(tmp_path / "b"), "--no-animation"]) == 0
    assert not list((tmp_path / "b").glob("formation.*"))
    md = (tmp_path / "b" / "report.md").read_text()
    assert "## Animation" not in md and "## Open in Foxglove" in md
