"""Tracking through a campaign's sequences (``measure --track``, phasepose.tracking).

Frame by frame (``continuity=False``, ``--no-continuity``), so that every
``tracked`` row is one of ``--track``'s (both at once: test_campaign_stream.py).

A slow stage motion (0.03 period per frame in x, 0.02 in y, 0.1 mrad per
frame) of a 12-bit 9 µm target, 320 x 320 pixels at 6.5 pixels per period
with blur and noise, is rendered once as 12-bit multi-page TIFF stacks in
which frames 10 to 17 are hidden but for a window of 90 pixels radius that
wanders about the centre (a passing occlusion): their lattice is found, but
the window holds about 9 coding lines per axis, fewer than the 13 a 12-bit
code needs, so their code cannot be read.  In two more stacks the target
also jumps along x in the middle of the occlusion (at frame 14), by 0.6
period and by a whole period.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import tifffile

from phasepose import DetectorConfig, Pose, Target
from phasepose import campaign as cp
from phasepose.cli import main
from phasepose.detector import Detector
from phasepose.io import write_image
from phasepose.simulator import Degradations, render
from phasepose.tracking import SequenceTracker, TrackingPolicy

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9", "--no-continuity"]
PERIOD = 9.0
N = 28
SIZE = (320, 320)
OCCLUDED = set(range(10, 18))
JUMP_AT = 14
CAMERA = dict(blur_sigma=0.8, black=150, white=3600, bit_depth=12, read_noise=3.0,
              shot_noise=20000)


def true_pose(i, jump=0.0):
    """The stage motion; ``jump`` periods along x from frame JUMP_AT on."""
    x = 5000.0 + 0.03 * PERIOD * i + (jump * PERIOD if i >= JUMP_AT else 0.0)
    return Pose(x, 7000.0 - 0.02 * PERIOD * i, 0.3 + 1e-4 * i, PERIOD / 6.5)


def occlude(image, i):
    """Black but for a window of radius 90 pixels near the centre."""
    v, u = np.mgrid[0:SIZE[0], 0:SIZE[1]]
    cu, cv = SIZE[1] / 2 + 40 * math.cos(i), SIZE[0] / 2 + 40 * math.sin(i)
    image[(u - cu) ** 2 + (v - cv) ** 2 > 90**2] = 0
    return image


def render_stack(path, jump=0.0):
    frames = [render(TARGET, true_pose(i, jump), SIZE, Degradations(**CAMERA), seed=i)
              for i in range(N)]
    frames = [occlude(im, i) if i in OCCLUDED else im for i, im in enumerate(frames)]
    tifffile.imwrite(path, np.array(frames), imagej=True,
                     metadata={"finterval": 0.05, "axes": "TYX"})
    return frames


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("tracking")
    out = {"root": root}
    for name, jump in (("smooth", 0.0), ("jump06", 0.6), ("jump1", 1.0)):
        out[name] = root / f"{name}.tif"
        frames = render_stack(out[name], jump)
        if name == "smooth":
            out["frames"] = frames
    return out


def settings():
    return Detector(TARGET)


def run(stack, track, **kw):
    rows = []
    summary = cp.run_campaign([stack], settings(), jobs=1, track=track, on_row=rows.append,
                              continuity=False, **kw)
    assert [r["frame"] for r in rows] == list(range(N))
    return rows, summary


def never_wrong(rows, jump=0.0):
    """Every valid row is within 0.01 period of the truth."""
    for r in rows:
        if r["valid"]:
            p = true_pose(r["frame"], jump)
            assert abs(r["x"] - p.x) < 0.01 * PERIOD, r
            assert abs(r["y"] - p.y) < 0.01 * PERIOD, r
            assert abs(math.remainder(r["theta"] - p.theta, 2 * math.pi)) < 1e-4, r


def tracked_frames(rows):
    return {r["frame"] for r in rows if r["tracked"]}


def test_occluded_frames_are_found_but_not_valid_without_tracking(data):
    rows, summary = run(data["smooth"], False)
    for r in rows:
        assert r["found"]
        assert r["valid"] == (r["frame"] not in OCCLUDED), r["reason"]
        assert not r["tracked"]
        if r["frame"] in OCCLUDED:
            assert "code bits read, 13 needed" in r["reason"]
    never_wrong(rows)
    assert summary.not_valid == len(OCCLUDED) and summary.tracked == 0


def test_track_measures_the_occluded_frames_from_the_cli(data, tmp_path, capsys):
    table = tmp_path / "t.csv"
    code = main(["measure", str(data["smooth"]), *TARGET_ARGS, "--csv", str(table), "--track",
                 "--jobs", "2"])
    assert code == 0
    rows = cp.read_table(table)
    assert [r["frame"] for r in rows] == list(range(N))
    assert all(r["valid"] for r in rows)
    assert tracked_frames(rows) == OCCLUDED
    never_wrong(rows)
    for r in rows:
        if r["tracked"]:
            assert r["reason"] is None and r["u_x"] > 0
            # Not decoded from this frame: no bits, no margins of its own.
            assert r["bit_errors_x"] is None and r["margin_y"] is None
        else:
            assert r["bit_errors_x"] is not None
    # The pool (positions sent back from the workers) gives the rows of one process.
    inline, summary = run(data["smooth"], True)
    assert inline == rows
    assert summary.tracked == len(OCCLUDED) and summary.exit_status == 0
    capsys.readouterr()
    assert main(["measure", str(data["smooth"]), *TARGET_ARGS, "--json", "--track",
                 "--jobs", "1"]) == 0
    printed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {r["frame"] for r in printed if r["tracked"]} == OCCLUDED
    assert main(["measure", str(data["smooth"]), *TARGET_ARGS, "--json", "--jobs", "1"]) == 1


def test_track_in_a_folder_of_images(data, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, im in enumerate(data["frames"]):
        write_image(folder / f"frame{i}.png", im)
    rows = []
    cp.run_campaign([folder], settings(), jobs=1, track=True, on_row=rows.append,
                    continuity=False)
    assert [Path(r["file"]).name for r in rows] == [f"frame{i}.png" for i in range(N)]
    assert {int(Path(r["file"]).stem[5:]) for r in rows if r["tracked"]} == OCCLUDED
    assert all(r["valid"] for r in rows)
    # The images of another folder do not follow on from these.
    other = tmp_path / "more"
    other.mkdir()
    for i in range(10, N):
        (folder / f"frame{i}.png").rename(other / f"frame{i}.png")
    rows = []
    cp.run_campaign([folder, other], settings(), jobs=1, track=True, on_row=rows.append,
                    continuity=False)
    assert [r["valid"] for r in rows] == [i not in OCCLUDED for i in range(N)]
    assert not any(r["tracked"] for r in rows)


@pytest.mark.parametrize("name,jump", [("jump06", 0.6), ("jump1", 1.0)])
def test_a_jump_during_the_occlusion_never_gives_a_wrong_position(data, name, jump):
    rows, _ = run(data[name], True)
    never_wrong(rows, jump)
    assert not rows[JUMP_AT]["valid"]
    # The run tracked before the jump is not confirmed by the code read after
    # the occlusion (a jump of 0.6 period stops it; after a whole period the
    # code disagrees with it): every occluded frame keeps its cold row.
    assert tracked_frames(rows) == set()
    assert all(r["valid"] for r in rows if r["frame"] not in OCCLUDED)
    for i in sorted(OCCLUDED)[:JUMP_AT - 10]:
        assert "not tracked:" in rows[i]["reason"]
    if jump == 1.0:
        assert "1.00 period from the extrapolation" in rows[10]["reason"]


def test_without_confirmation(data):
    # A jump of 0.6 period is refused by the phase step; the frames before it stay tracked.
    rows, _ = run(data["jump06"], TrackingPolicy(confirm=False))
    never_wrong(rows, 0.6)
    assert tracked_frames(rows) == set(range(10, JUMP_AT))
    assert "lattice phase does not follow on" in rows[JUMP_AT]["reason"]
    # A jump of a whole period looks like no jump at all to the phase: this
    # is what the confirmation by the code read afterwards is for.
    rows, _ = run(data["jump1"], TrackingPolicy(confirm=False))
    assert tracked_frames(rows) == OCCLUDED
    assert abs(rows[JUMP_AT]["x"] - true_pose(JUMP_AT, 1.0).x + PERIOD) < 0.01 * PERIOD


def test_a_blind_run_longer_than_max_run_is_not_kept(data):
    rows, _ = run(data["smooth"], TrackingPolicy(max_run=5))
    assert tracked_frames(rows) == set()
    assert "5 frames tracked in a row already" in rows[15]["reason"]
    assert "a run of 5 tracked frames ended on frame 15" in rows[10]["reason"]
    rows, _ = run(data["smooth"], TrackingPolicy(max_run=8))
    assert tracked_frames(rows) == OCCLUDED


def test_resume_starts_tracking_cold(data, tmp_path):
    path = tmp_path / "t.csv"
    seen = []

    def on_row(row):
        seen.append(row)
        if len(seen) == 12:  # frame 11, released with the run at frame 18
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign([data["smooth"]], settings(), tables=[cp.CsvTable(path)], jobs=1,
                        track=True, on_row=on_row, continuity=False)
    assert [r["frame"] for r in cp.read_table(path)] == list(range(12))
    summary = cp.run_campaign([data["smooth"]], settings(), tables=[cp.CsvTable(path)],
                              jobs=1, track=True, continuity=False)
    assert summary.skipped == 12 and summary.measured == N - 12
    rows = cp.read_table(path)
    assert [r["frame"] for r in rows] == list(range(N))
    # Frames 10 and 11 were tracked before the interruption; 12 to 17 have
    # no measured frames before them in this run.
    assert tracked_frames(rows) == {10, 11}
    assert [r["valid"] for r in rows[12:18]] == [False] * 6
    never_wrong(rows)


def test_frames_know_their_sequence(data, tmp_path):
    folder = tmp_path / "f"
    folder.mkdir()
    for i in range(3):
        write_image(folder / f"a{i}.png", data["frames"][i])
    tasks = list(cp.FrameSource([*cp.expand_inputs([folder]), str(data["smooth"])]))
    where = [(t.sequence, t.position) for t in tasks]
    assert where[:3] == [(str(folder), 0), (str(folder), 1), (str(folder), 2)]
    assert where[3:] == [(str(data["smooth"]), i) for i in range(N)]


def test_tracking_policy_checks_its_values():
    with pytest.raises(ValueError, match="max_speed"):
        TrackingPolicy(max_speed=0.6)
    with pytest.raises(ValueError, match="max_deviation"):
        TrackingPolicy(max_deviation=0)
    with pytest.raises(ValueError, match="max_run"):
        TrackingPolicy(max_run=0)


def test_track_on_a_dask_cluster(data, tmp_path):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        table = tmp_path / "dask.csv"
        assert main(["measure", str(data["smooth"]), *TARGET_ARGS, "--csv", str(table),
                     "--track", "--dask", cluster.scheduler_address]) == 0
    rows = cp.read_table(table)
    assert tracked_frames(rows) == OCCLUDED
    never_wrong(rows)


# -- the rule, on made-up measurements -------------------------------------------------------
class _ScriptedDetector:
    """Stands for a Detector whose ``track`` returns the pose the frame's "image" holds."""

    target = TARGET
    config = DetectorConfig()

    def track(self, image, previous):
        from phasepose import Measurement

        assert previous is not None and previous.valid
        if image == "fall back":
            return Measurement(True, False, reason="fell back")
        x, y, theta = image
        return Measurement(True, True, x=x, y=y, theta=theta, unit="µm", tracked=True)


def _feed(frames, policy=None):
    """Frames: (x, y, theta) in periods and rad for valid ones; ("hidden", what track finds)."""
    from phasepose import Measurement
    from phasepose.tables import measurement_row

    tracker = SequenceTracker(_ScriptedDetector(), policy)
    out = []
    for i, f in enumerate(frames):
        if f[0] == "hidden":
            pose = f[1] if f[1] == "fall back" else (f[1][0] * PERIOD, f[1][1] * PERIOD, f[1][2])
            m = Measurement(True, False, theta=0.3, unit="µm", reason="code hidden")
        else:
            pose = None
            m = Measurement(True, True, x=f[0] * PERIOD, y=f[1] * PERIOD, theta=f[2], unit="µm")
        task = cp.FrameTask("s.tif", i, image=pose, sequence="s.tif", position=i)
        out += tracker.feed(task, measurement_row("s.tif", i, None, m), m if m.valid else None)
    out += tracker.finish()
    assert [r["frame"] for r in out] == list(range(len(frames)))
    return out


@pytest.mark.parametrize("frames,why", [
    # Moving 0.15 period per frame before the hidden frame: too fast.
    ([(0, 0, 0.3), (0.15, 0, 0.3), ("hidden", (0.3, 0, 0.3))], "moved 0.15 period"),
    ([(0, 0, 0.3), (0, 0.1, 0.3), ("hidden", (0, 0.2, 0.3))], "moved 0.10 period"),
    # Turning 2 mrad per frame.
    ([(0, 0, 0.3), (0, 0, 0.302), ("hidden", (0, 0, 0.304))], "turned 2.0e-03 rad"),
    # Tracked 0.3 period away from the extrapolation (0.05 + 0.05).
    ([(0, 0, 0.3), (0.05, 0, 0.3), ("hidden", (0.1, -0.3, 0.3))], "0.30 period from the"),
    # The phase did not follow on (Detector.track fell back).
    ([(0, 0, 0.3), (0.05, 0, 0.3), ("hidden", "fall back")], "does not follow on"),
    # Only one valid frame before.
    ([("hidden", "fall back"), (0, 0, 0.3), ("hidden", (0, 0, 0.3))],
     "one valid frame before it"),
])
def test_the_rule_refuses(frames, why):
    rows = _feed(frames + [(0.2, 0, 0.3)])
    assert not rows[2]["valid"] and not rows[2]["tracked"]
    assert rows[2]["reason"].startswith("code hidden; not tracked: ") and why in rows[2]["reason"]


def test_the_rule_accepts_and_confirms():
    slow = [(0.0, 0.0, 0.3), (0.05, -0.02, 0.3)]
    hidden = [("hidden", (0.05 + 0.05 * k, -0.02 - 0.02 * k, 0.3)) for k in (1, 2, 3)]
    rows = _feed(slow + hidden + [(0.25, -0.10, 0.3)])
    assert [r["tracked"] for r in rows] == [False, False, True, True, True, False]
    assert all(r["valid"] for r in rows) and rows[3]["x"] == pytest.approx(0.15 * PERIOD)
    # The code read after the run is 0.3 period from its extrapolation: refused.
    rows = _feed(slow + hidden + [(0.25 + 0.3, -0.10, 0.3)])
    assert [r["valid"] for r in rows] == [True, True, False, False, False, True]
    assert "0.30 period from the extrapolation of the run of 3 tracked frames" \
        in rows[2]["reason"]
    # A run that ends with the frames is not kept, unless confirm is off.
    assert [r["valid"] for r in _feed(slow + hidden)] == [True, True, False, False, False]
    assert [r["tracked"] for r in _feed(slow + hidden, TrackingPolicy(confirm=False))] == \
        [False, False, True, True, True]
