"""Measurement campaigns: frame sources, resumable tables, runners and faults.

A small campaign (60 frames of 256 x 256 pixels, a slow simulated stage
motion with noise, 12-bit target at 6.5 pixels per period) is rendered once
into a folder of PNG files and a 12-bit multi-page TIFF stack; each test
measures some of it.
"""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tifffile

from phasepose import Pose, Target
from phasepose import campaign as cp
from phasepose.cli import main
from phasepose.detector import Detector
from phasepose.io import open_sequence, write_image
from phasepose.simulator import Degradations, render

import campaign_hooks as hooks

HOOKED_CLI = str(Path(hooks.__file__))

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9"]
N = 60
SIZE = (256, 256)
INTERVAL = 0.05  # seconds between frames of the stack


def true_motion(i):
    """A slow stage motion: a few micrometres along a curve, a small rotation."""
    t = i * INTERVAL
    return Pose(5000.0 + 2.0 * t + 0.5 * np.sin(t), 7000.0 - 1.5 * t, 0.3 + 2e-3 * t, 9 / 6.5)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaign")
    folder = root / "frames"
    folder.mkdir()
    deg = Degradations(blur_sigma=0.8, black=150, white=3600, bit_depth=12, read_noise=3.0,
                       shot_noise=20000)
    frames = [render(TARGET, true_motion(i), SIZE, deg, seed=i) for i in range(N)]
    for i, im in enumerate(frames):
        write_image(folder / f"frame{i}.png", im)
    stack = root / "stack.tif"
    tifffile.imwrite(stack, np.array(frames), imagej=True,
                     metadata={"finterval": INTERVAL, "axes": "TYX"})
    return {"root": root, "folder": folder, "stack": stack, "frames": frames}


def settings():
    return Detector(TARGET)


def cli(*argv):
    return subprocess.run([sys.executable, "-m", "phasepose.cli", *argv],
                          capture_output=True, text=True, timeout=120)


def check_against_truth(rows, indices):
    """Rows of frames ``indices`` of the motion give its true poses."""
    for r, i in zip(rows, indices, strict=True):
        pose = true_motion(i)
        assert r["valid"], r["reason"]
        assert abs(r["x"] - pose.x) < 0.02 and abs(r["y"] - pose.y) < 0.02
        assert abs(r["theta"] - pose.theta) < 1e-3
        if r["tracked"]:  # by continuity: no code read on this frame
            assert r["bit_errors_x"] is None and r["margin_x"] is None
        else:
            assert r["bit_errors_x"] == 0 and r["bit_errors_y"] == 0
            assert r["margin_x"] > 12 and r["margin_y"] > 12
        assert r["u_x"] > 0


def keys(rows):
    return [(r["file"], r["frame"]) for r in rows]


# -- inputs -------------------------------------------------------------------------
def test_expand_inputs_folders_globs_and_duplicates(data, tmp_path):
    folder = data["folder"]
    files = cp.expand_inputs([folder])
    assert len(files) == N
    assert [Path(f).name for f in files[:3]] == ["frame0.png", "frame1.png", "frame2.png"]
    assert Path(files[10]).name == "frame10.png"  # natural order
    again = cp.expand_inputs([folder, str(folder / "frame1*.png"), folder / "frame3.png"])
    assert again == files
    assert cp.expand_inputs([str(folder / "frame5?.png")]) == files[50:60]
    (tmp_path / "notes.txt").write_text("not a frame")
    with pytest.raises(ValueError, match="no image or video"):
        cp.expand_inputs([tmp_path])
    with pytest.raises(ValueError, match="matches"):
        cp.expand_inputs([str(tmp_path / "*.png")])
    assert cp.expand_inputs([tmp_path / "missing.png"]) == [str(tmp_path / "missing.png")]


def test_stack_frames_times_and_12_bit_depth(data):
    with open_sequence(data["stack"]) as seq:
        assert seq.n_frames == N and seq.shape == SIZE
        first = list(seq.frames(57))
    assert [(i, round(t, 9)) for i, t, _ in first] == [(57, 2.85), (58, 2.9), (59, 2.95)]
    assert first[0][2].dtype == np.uint16 and 2000 < first[0][2].max() <= 4095
    assert np.array_equal(first[0][2], data["frames"][57])


# -- the campaign matches the true motion ------------------------------------------
def test_folder_in_a_pool_and_stack_inline_match_the_true_motion(data, tmp_path):
    table = cp.CsvTable(tmp_path / "folder.csv")
    summary = cp.run_campaign([data["folder"]], settings(), tables=[table], jobs=2)
    assert summary.measured == N and summary.valid == N and summary.exit_status == 0
    rows = cp.read_table(tmp_path / "folder.csv")
    check_against_truth(rows, range(N))
    mtimes = [os.stat(data["folder"] / f"frame{i}.png").st_mtime for i in range(N)]
    assert [r["time"] for r in rows] == mtimes

    seen = []
    summary = cp.run_campaign([data["stack"]], settings(), jobs=1, on_row=seen.append)
    assert summary.valid == N
    assert [r["frame"] for r in seen] == list(range(N))
    check_against_truth(seen, range(N))
    assert all(r["file"] == str(data["stack"]) for r in seen)
    assert [r["time"] for r in seen] == pytest.approx([i * INTERVAL for i in range(N)])
    # The same pixels give the same numbers, in a pool or not.
    for a, b in zip(rows, seen, strict=True):
        assert (a["x"], a["y"], a["theta"]) == (b["x"], b["y"], b["theta"])


def test_cli_json_one_object_per_frame(data, tmp_path, capsys):
    code = main(["measure", str(data["folder"] / "frame1*.png"), *TARGET_ARGS, "--json",
                 "--jobs", "1"])
    out, err = capsys.readouterr()
    assert code == 0 and err == ""
    objs = [json.loads(line) for line in out.splitlines()]
    assert [Path(o["file"]).name for o in objs] == ["frame1.png"] + [f"frame{i}.png"
                                                                     for i in range(10, 20)]
    for key in ("file", "found", "valid", "x", "y", "theta", "pixel_size", "unit", "reason",
                "frame", "time", "tracked"):
        assert key in objs[0]


# -- resuming -------------------------------------------------------------------------
def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_and_interrupt(argv, table, sig, min_rows, env):
    """Start `phasepose measure` in its own process group, send ``sig`` to the
    whole group (as Ctrl-C does) once ``table`` holds ``min_rows`` rows."""
    # A test runner started in the background may ignore SIGINT, and its children
    # would inherit that: give the command the default disposition, as a terminal does.
    proc = subprocess.Popen([sys.executable, HOOKED_CLI, *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, start_new_session=True, preexec_fn=_default_sigint)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if table.exists() and table.read_bytes().count(b"\n") > min_rows:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    os.killpg(proc.pid, sig)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_run_resumes_without_loss_or_duplicates(data, tmp_path, sig):
    table = tmp_path / "out.csv"
    argv = ["measure", str(data["stack"]), str(data["folder"]), *TARGET_ARGS,
            "--csv", str(table), "--jobs", "2"]
    env = dict(os.environ, PHASEPOSE_HOOK="slow")  # every frame 0.05 s slower
    code, out, err = run_and_interrupt(argv, table, sig, 20, env)
    rows = cp.read_table(table)
    assert len(set(keys(rows))) == len(rows) >= 20
    assert len(rows) < 2 * N
    if sig == signal.SIGINT:
        assert code == 130
        assert err.strip().splitlines() == [err.strip()] and "rerun" in err
        assert "Traceback" not in err
        assert not table.read_bytes().endswith(b",") and table.read_bytes().endswith(b"\n")
    else:
        assert code == -signal.SIGKILL
        # A power cut can also leave half a row behind: the resume drops it.
        with open(table, "ab") as fh:
            fh.write(f"{data['stack']},True,Tr".encode())
    done_before = keys(rows)
    result = cli(*argv)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""  # piped: no progress bar, nothing extra
    rows = cp.read_table(table)
    expected = [(str(data["stack"]), i) for i in range(N)] + \
        [(str(data["folder"] / f"frame{i}.png"), 0) for i in range(N)]
    assert keys(rows) == expected  # complete, each frame once, in frame order
    assert keys(rows)[:len(done_before)] == done_before  # what was written is kept
    check_against_truth(rows[:N], range(N))
    # Once complete, a rerun measures nothing and says all is well.
    size = table.stat().st_size
    assert cli(*argv).returncode == 0 and table.stat().st_size == size


def test_partial_last_row_is_dropped_on_reopen(tmp_path):
    path = tmp_path / "t.csv"
    t = cp.CsvTable(path)
    for i in range(3):
        t.append(cp.fault_row("a.tif", i, None, "test", "µm"))
    t.close()
    with open(path, "ab") as fh:
        fh.write(b"a.tif,False,False,,,,,\xc2")  # cut in the middle of a row
    t = cp.CsvTable(path)
    assert sorted(t.done) == [("a.tif", 0), ("a.tif", 1), ("a.tif", 2)]
    t.append(cp.fault_row("a.tif", 3, None, "test", "µm"))
    t.append(cp.fault_row("a.tif", 1, None, "duplicate", "µm"))  # already there: ignored
    t.close()
    assert [r["frame"] for r in cp.read_table(path)] == [0, 1, 2, 3]
    cut_header = tmp_path / "h.csv"
    cut_header.write_bytes(cp.COLUMNS[0].encode() + b",fou")  # a crash at creation
    assert cp.CsvTable(cut_header).done == {}
    assert cut_header.read_text().splitlines() == [",".join(cp.COLUMNS)]
    path.write_text("some,other,table\n1,2,3\n")
    with pytest.raises(cp.TableError, match="not a phasepose campaign table"):
        cp.CsvTable(path)


def interrupt_after(n):
    """``(seen, on_row)``: an ``on_row`` that keeps the rows and interrupts at the n-th."""
    seen = []

    def on_row(row):
        seen.append(row)
        if len(seen) == n:
            raise KeyboardInterrupt

    return seen, on_row


def test_interrupt_in_process_writes_every_row_measured(data, tmp_path):
    path = tmp_path / "t.csv"
    seen, on_row = interrupt_after(7)
    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign([data["stack"]], settings(), tables=[cp.CsvTable(path)], jobs=1,
                        on_row=on_row)
    assert keys(cp.read_table(path)) == keys(seen)


# -- faults -----------------------------------------------------------------------------
def test_truncated_and_missing_frames_in_a_folder(data, tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(4):
        shutil.copy(data["folder"] / f"frame{i}.png", folder)
    cut = (folder / "frame2.png").read_bytes()
    (folder / "frame2.png").write_bytes(cut[: len(cut) // 2])
    table = tmp_path / "t.csv"
    code = main(["measure", str(folder), str(tmp_path / "gone.png"), *TARGET_ARGS,
                 "--csv", str(table), "--jobs", "2"])
    _, err = capsys.readouterr()
    assert code == 2
    assert len(err.strip().splitlines()) == 2 and "frame2.png" in err and "gone.png" in err
    rows = {Path(r["file"]).name: r for r in cp.read_table(table)}
    assert list(rows) == ["frame0.png", "frame1.png", "frame2.png", "frame3.png", "gone.png"]
    assert rows["frame2.png"]["reason"].startswith("unreadable:")
    assert "truncated" in rows["frame2.png"]["reason"]
    assert rows["gone.png"]["reason"].startswith("unreadable:")
    assert all(rows[f"frame{i}.png"]["valid"] for i in (0, 1, 3))


def test_frame_of_another_size_and_truncated_stack(data, tmp_path):
    frames = list(data["frames"][:5])
    frames[2] = frames[2][:200, :240]
    stack = tmp_path / "odd.tif"
    with tifffile.TiffWriter(stack) as tw:
        for im in frames:
            tw.write(im, contiguous=False)
    rows = []
    summary = cp.run_campaign([stack], settings(), jobs=1, on_row=rows.append)
    assert [r["frame"] for r in rows] == [0, 1, 2, 3, 4]
    assert rows[2]["reason"] == "wrong size: frame 2 is 240x200 pixels, the first frame of " \
        "odd.tif is 256x256"
    assert [r["valid"] for r in rows] == [True, True, False, True, True]
    assert summary.exit_status == 1
    # Cut in the middle of its last frame's pixels: that frame is unreadable.
    cut = tmp_path / "cut.tif"
    data_bytes = data["stack"].read_bytes()
    cut.write_bytes(data_bytes[: len(data_bytes) - SIZE[0] * SIZE[1]])
    rows = []
    summary = cp.run_campaign([cut], settings(), jobs=1, on_row=rows.append)
    assert summary.valid == N - 1 and summary.unreadable == 1
    assert rows[-1]["frame"] == N - 1 and rows[-1]["reason"].startswith("unreadable:")


def test_a_worker_that_dies_gives_its_frame_a_row_and_the_run_goes_on(data, tmp_path):
    table = tmp_path / "t.csv"
    summary = cp.run_campaign([data["stack"]], settings(), tables=[cp.CsvTable(table)],
                              jobs=2, measure=hooks.die_on("stack.tif", 5))
    rows = cp.read_table(table)
    assert keys(rows) == [(str(data["stack"]), i) for i in range(N)]
    assert rows[5]["reason"].startswith("worker died:") and not rows[5]["valid"]
    others = rows[:5] + rows[6:]
    check_against_truth(others, [i for i in range(N) if i != 5])
    assert summary.not_valid == 1 and summary.exit_status == 1


def test_full_disk_keeps_what_was_written(data, tmp_path, monkeypatch, capsys):
    table = tmp_path / "t.csv"
    real_write = cp.CsvTable._write
    calls = {"n": 0}

    def write(self, view):
        calls["n"] += 1
        if calls["n"] >= 4:  # header, two batches, then the disk is full mid-row
            real_write(self, view[: len(view) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(self, view)

    monkeypatch.setattr(cp.CsvTable, "_write", write)
    monkeypatch.setattr(cp, "run_campaign", _with_small_batches(cp.run_campaign))
    code = main(["measure", str(data["stack"]), *TARGET_ARGS, "--csv", str(table),
                 "--jobs", "1"])
    _, err = capsys.readouterr()
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "No space left on device" in err
    assert "rerun" in err and "Traceback" not in err
    rows = cp.read_table(table)
    assert keys(rows) == [(str(data["stack"]), i) for i in range(10)]  # two batches of 5
    assert table.read_bytes().endswith(b"\n")
    monkeypatch.setattr(cp.CsvTable, "_write", real_write)
    code = main(["measure", str(data["stack"]), *TARGET_ARGS, "--csv", str(table),
                 "--jobs", "1"])
    assert code == 0
    assert keys(cp.read_table(table)) == [(str(data["stack"]), i) for i in range(N)]


def _with_small_batches(run):
    def wrapped(*args, **kw):
        kw.update(sync_rows=5, sync_interval=1e9)
        return run(*args, **kw)
    return wrapped


# -- Parquet ------------------------------------------------------------------------------
def test_parquet_table_resumes_from_its_journal(data, tmp_path):
    pytest.importorskip("pyarrow")
    path = tmp_path / "t.parquet"
    seen, on_row = interrupt_after(12)
    table = cp.ParquetTable(path)
    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign([data["stack"]], settings(), tables=[table], jobs=1, on_row=on_row)
    assert path.exists() and not table.journal_path.exists()
    assert keys(cp.read_table(path)) == keys(seen)
    # A crash leaves rows in the journal only, some of them already merged.
    journal = cp.CsvTable(table.journal_path)
    for r in seen[10:] + [cp.fault_row(str(data["stack"]), 12, 0.6, "test", "µm")]:
        journal.append(r)
    journal.close()
    summary = cp.run_campaign([data["stack"]], settings(), tables=[cp.ParquetTable(path)],
                              jobs=1)
    assert summary.skipped == 13 and summary.measured == N - 13
    rows = cp.read_table(path)
    assert keys(rows) == [(str(data["stack"]), i) for i in range(N)]
    assert rows[12]["reason"] == "test"
    check_against_truth(rows[:12] + rows[13:], [i for i in range(N) if i != 12])
    import pyarrow.parquet as pq

    schema = pq.read_schema(path)
    assert str(schema.field("x").type) == "double" and str(schema.field("frame").type) == "int64"


def test_csv_and_parquet_together_from_the_cli(data, tmp_path, capsys):
    pytest.importorskip("pyarrow")
    files = [str(data["folder"] / f"frame{i}.png") for i in range(4)]
    c, p = tmp_path / "t.csv", tmp_path / "t.parquet"
    assert main(["measure", *files, *TARGET_ARGS, "--csv", str(c), "--parquet", str(p),
                 "--jobs", "1"]) == 0
    assert cp.read_table(c) == cp.read_table(p)
    assert main(["measure", *files, *TARGET_ARGS, "--json", "--parquet", str(p)]) == 2


# -- Dask ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dask_cluster():
    pytest.importorskip("distributed")
    import dask
    from distributed import LocalCluster

    # Without retries, the scheduler gives up at once on a frame that kills its worker.
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
    with cluster:
        yield cluster


def test_dask_cluster_gives_the_same_table_as_the_local_pool(data, tmp_path, dask_cluster):
    files = [str(data["folder"] / f"frame{i}.png") for i in range(0, N, 3)]
    args = ["measure", str(data["stack"]), *files, *TARGET_ARGS]
    local, remote = tmp_path / "local.csv", tmp_path / "dask.csv"
    assert main([*args, "--csv", str(local), "--jobs", "2"]) == 0
    assert main([*args, "--csv", str(remote), "--dask", dask_cluster.scheduler_address]) == 0
    assert remote.read_bytes() == local.read_bytes()
    check_against_truth(cp.read_table(remote)[:N], range(N))


def test_dask_worker_death_and_resume(data, tmp_path, dask_cluster, monkeypatch):
    # The frame "doomed.png" kills whichever worker measures it.
    monkeypatch.setattr(cp, "run_campaign", hooks.hooked(cp.run_campaign,
                                                         hooks.die_on("doomed.png", 0)))
    shutil.copy(data["folder"] / "frame3.png", tmp_path / "doomed.png")
    for i in range(6):
        shutil.copy(data["folder"] / f"frame{i}.png", tmp_path / f"f{i}.png")
    files = [str(tmp_path / f"f{i}.png") for i in range(3)] + [str(tmp_path / "doomed.png")] \
        + [str(tmp_path / f"f{i}.png") for i in range(3, 6)]
    table = tmp_path / "t.csv"
    argv = ["measure", *files, *TARGET_ARGS, "--csv", str(table),
            "--dask", dask_cluster.scheduler_address]
    assert main(argv) == 1
    rows = cp.read_table(table)
    assert keys(rows) == [(f, 0) for f in files]
    assert rows[3]["reason"].startswith("worker died:")
    assert all(r["valid"] for i, r in enumerate(rows) if i != 3)
    # A rerun measures nothing again and adds nothing.
    size = table.stat().st_size
    assert main(argv) == 1 and table.stat().st_size == size


def test_dask_scheduler_that_cannot_be_reached(data, capsys):
    pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = main(["measure", str(data["folder"] / "frame0.png"), *TARGET_ARGS,
                     "--dask", "tcp://127.0.0.1:1"])
    _, err = capsys.readouterr()
    assert code == 2 and "cannot reach the Dask scheduler" in err
    assert len(err.strip().splitlines()) == 1


# -- videos ----------------------------------------------------------------------------------
def test_video_frames_and_times(data, tmp_path):
    av = pytest.importorskip("av")
    path = tmp_path / "clip.mkv"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("ffv1", rate=20)
        stream.width, stream.height = SIZE[1], SIZE[0]
        stream.pix_fmt = "gray16le"
        for im in data["frames"][:8]:
            frame = av.VideoFrame.from_ndarray((im * 16).astype(np.uint16), format="gray16le")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    rows = []
    summary = cp.run_campaign([path], settings(), jobs=1, on_row=rows.append)
    assert summary.valid == 8
    check_against_truth(rows, range(8))
    assert [r["time"] for r in rows] == pytest.approx([i / 20 for i in range(8)])
    with open_sequence(path) as seq:
        _, _, image = next(seq.frames(3))
    assert np.array_equal(image, data["frames"][3] * 16)


# -- progress ---------------------------------------------------------------------------------
class _Terminal:
    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_bar_on_a_terminal_only(data, capsys):
    from phasepose.runners import progress_bar

    term = _Terminal()
    bar = progress_bar(100, desc="phasepose", unit="frame", initial=10, stream=term)
    bar.update(30)
    bar.set_postfix_str("2 not valid")
    line = term.text.split("\r")[-1]
    assert "40/100" in line and "frame/s" in line and "2 not valid" in line
    bar.close()
    piped = progress_bar(100, desc="phasepose", unit="frame", stream=open(os.devnull, "w"))
    assert piped.disable
    # The campaign's bar, asked for while standard error is not a terminal: nothing drawn.
    cp.run_campaign([data["folder"] / "frame0.png"], settings(), jobs=1, progress=True)
    assert capsys.readouterr().err == ""


# -- settings of a resumed table ---------------------------------------------------------------
@pytest.mark.parametrize("ext", ["csv", "parquet"])
def test_resume_with_other_settings_is_refused(data, tmp_path, capsys, ext):
    if ext == "parquet":
        pytest.importorskip("pyarrow")
    files = [str(data["folder"] / f"frame{i}.png") for i in range(2)]
    table = tmp_path / f"t.{ext}"
    argv = ["measure", *files, *TARGET_ARGS, f"--{ext}", str(table), "--jobs", "1"]
    assert main(argv) == 0
    settings = json.loads((tmp_path / f"t.{ext}.settings.json").read_text(encoding="utf-8"))
    assert settings["detector"]["polarity"] == "bright"
    assert settings["detector"]["profile"] is False
    before = table.read_bytes()
    capsys.readouterr()
    # Another polarity, or the profile step, would mix two kinds of rows: refused.
    for extra, name in ((["--polarity", "dark"], "polarity"), (["--profile"], "profile"),
                        (["--min-margin", "15"], "policy"), (["--no-refine"], "refine"),
                        (["--period", "8"], "target"), (["--focal-px", "2500"], "camera")):
        assert main(argv + extra) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and name in err and "--overwrite" in err
        assert table.read_bytes() == before
    # The same options resume (nothing to add); --overwrite starts again.
    assert main(argv) == 0 and table.read_bytes() == before
    assert main(argv + ["--profile", "--overwrite"]) == 0
    settings = json.loads((tmp_path / f"t.{ext}.settings.json").read_text(encoding="utf-8"))
    assert settings["detector"]["profile"] is True
    # A table measured with a camera, resumed without one: the camera is named too (a
    # setting recorded on one side only).
    assert main(argv + ["--focal-px", "2500", "--overwrite"]) in (0, 1)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "(camera differ" in err
