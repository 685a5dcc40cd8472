"""Process, table and campaign faults (issue 15): each case run for real, as a user meets it.

A small campaign (12 frames of 256 x 256 pixels of a 12-bit target, 6.5
pixels per period) is rendered once into a folder of PNG files and an
ImageJ TIFF stack with a frame interval of 0.05 s.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import tifffile

from phasepose import Pose, Target
from phasepose import campaign as cp
from phasepose.cli import main
from phasepose.detector import Detector
from phasepose.io import write_image
from phasepose.runners import WorkerStartupError, default_jobs
from phasepose.simulator import Degradations, render

import campaign_hooks as hooks

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9"]
N = 12
SIZE = (256, 256)
HOOKED_CLI = str(Path(hooks.__file__))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    folder = root / "frames"
    folder.mkdir()
    deg = Degradations(blur_sigma=0.8, black=150, white=3600, bit_depth=12, read_noise=3.0,
                       shot_noise=20000)
    frames = [render(TARGET, Pose(5000.0 + 0.3 * i, 7000.0 - 0.2 * i, 0.3, 9 / 6.5), SIZE,
                     deg, seed=i) for i in range(N)]
    for i, im in enumerate(frames):
        write_image(folder / f"frame{i}.png", im)
    stack = root / "stack.tif"
    tifffile.imwrite(stack, np.array(frames), imagej=True,
                     metadata={"finterval": 0.05, "axes": "TYX"})
    return {"root": root, "folder": folder, "stack": stack, "frames": frames}


def keys(rows):
    return [(r["file"], r["frame"]) for r in rows]


def lines(text: str) -> list[str]:
    return [ln for ln in text.strip().splitlines() if ln.strip()]


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_hooked(argv, hook="slow", cwd=None):
    """`phasepose` with a slow (or dying) measure function, in its own session."""
    env = dict(os.environ, PHASEPOSE_HOOK=hook)
    return subprocess.Popen([sys.executable, HOOKED_CLI, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=cwd,
                            start_new_session=True, preexec_fn=_default_sigint)


def wait_rows(proc, table: Path, rows: int, timeout=60):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if table.exists() and table.read_bytes().count(b"\n") > rows:
            return
        time.sleep(0.01)
    raise AssertionError(f"the run ended (or stalled) before {table} had {rows} rows")


# -- (2) a worker that cannot start --------------------------------------------------------
DOCS_EXAMPLE = """\
from phasepose import Detector, Target, run_campaign
from phasepose import tables

detector = Detector(Target(bits=12, period=9.0))
table = tables.CsvTable("run.csv")
summary = run_campaign(["frames/"], detector, tables=[table], jobs=2)
print(summary.measured, summary.skipped, summary.valid, summary.exit_status)
"""


def test_a_script_without_main_guard_fails_once_and_poisons_nothing(data, tmp_path):
    shutil.copytree(data["folder"], tmp_path / "frames")
    (tmp_path / "snippet.py").write_text(DOCS_EXAMPLE)
    r = subprocess.run([sys.executable, "snippet.py"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 1
    err = lines(r.stderr)
    # One error (the script's own traceback ends on it), not one per worker or frame.
    assert sum("WorkerStartupError: " in ln for ln in err) == 1, r.stderr
    assert "__main__" in err[-1] and "WorkerStartupError: " in err[-1]
    assert "could not start" in err[-1]
    assert "worker died" not in r.stderr and "bootstrapping phase" not in r.stderr
    assert cp.read_table(tmp_path / "run.csv") == []  # no frame marked as measured
    # The same example with the guard (as docs/CAMPAIGNS.md now gives it) measures all.
    guarded = "def main():\n" + textwrap.indent(DOCS_EXAMPLE, "    ") + \
        '\n\nif __name__ == "__main__":\n    main()\n'
    (tmp_path / "snippet.py").write_text(guarded)
    r = subprocess.run([sys.executable, "snippet.py"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(N), "0", str(N), "0"]
    assert len(cp.read_table(tmp_path / "run.csv")) == N


def test_the_docs_example_through_standard_input_says_why_it_cannot_run(data, tmp_path):
    shutil.copytree(data["folder"], tmp_path / "frames")
    r = subprocess.run([sys.executable, "-"], input=DOCS_EXAMPLE, cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    last = lines(r.stderr)[-1]
    assert r.returncode == 1 and "WorkerStartupError" in last and "<stdin> is not a file" in last
    assert "worker died" not in r.stderr
    assert cp.read_table(tmp_path / "run.csv") == []


def test_the_docs_example_has_the_guard():
    docs = (Path(__file__).resolve().parents[1] / "docs" / "CAMPAIGNS.md").read_text()
    python = docs[docs.index("## Python"):]
    block = python[python.index("```python"):python.index("```", python.index("```python") + 3)]
    assert 'if __name__ == "__main__":' in block and "run_campaign(" in block


class _CannotBeRebuilt:
    """A measure function that pickles, but cannot be rebuilt in a worker process."""

    def __reduce__(self):
        return (_refuse, ())

    def __call__(self, detector, task, image):
        return detector.measure(image)


def _refuse():
    raise RuntimeError("this measure function cannot be rebuilt here")


def test_worker_start_up_failure_is_told_apart_from_frame_failures(data, tmp_path, capsys,
                                                                  monkeypatch):
    table = tmp_path / "t.csv"
    files = [str(data["folder"] / f"frame{i}.png") for i in range(4)]
    with pytest.raises(WorkerStartupError, match="could not start.*cannot be rebuilt"):
        cp.run_campaign(files, Detector(TARGET), tables=[cp.CsvTable(table)], jobs=2,
                        measure=_CannotBeRebuilt())
    assert cp.read_table(table) == []
    # From the command: one line, exit 2; then a rerun measures every frame.
    monkeypatch.setattr(cp, "run_campaign", hooks.hooked(cp.run_campaign, _CannotBeRebuilt()))
    code = main(["measure", *files, *TARGET_ARGS, "--csv", str(table), "--jobs", "2"])
    err = capsys.readouterr().err
    assert code == 2 and len(lines(err)) == 1 and "could not start" in err
    monkeypatch.undo()
    assert main(["measure", *files, *TARGET_ARGS, "--csv", str(table), "--jobs", "2"]) == 0
    assert keys(cp.read_table(table)) == [(f, 0) for f in files]


# -- (4) one writer per table ------------------------------------------------------------
def test_a_second_writer_is_refused_in_one_line(data, tmp_path, capsys):
    table = tmp_path / "t.csv"
    first = cp.CsvTable(table)
    with pytest.raises(cp.TableError, match="another phasepose run"):
        cp.CsvTable(table)
    code = main(["measure", str(data["folder"] / "frame0.png"), *TARGET_ARGS,
                 "--csv", str(table), "--jobs", "1"])
    err = capsys.readouterr().err
    assert code == 2 and len(lines(err)) == 1 and "another phasepose run" in err
    first.close()
    assert main(["measure", str(data["folder"] / "frame0.png"), *TARGET_ARGS,
                 "--csv", str(table), "--jobs", "1"]) == 0


def test_two_measure_commands_into_one_table(data, tmp_path):
    table = tmp_path / "t.csv"
    argv = ["measure", str(data["stack"]), *TARGET_ARGS, "--csv", str(table), "--jobs", "1"]
    proc = start_hooked(argv, hook="slow:0.5")  # 6 s: the second command meets it running
    wait_rows(proc, table, 2)
    second = subprocess.run([sys.executable, "-m", "phasepose.cli", *argv],
                            capture_output=True, text=True, timeout=120)
    assert second.returncode == 2 and len(lines(second.stderr)) == 1
    assert "another phasepose run" in second.stderr
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert keys(cp.read_table(table)) == [(str(data["stack"]), i) for i in range(N)]


# -- (5) a killed command leaves no process behind ----------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_sigkill_of_measure_leaves_no_worker_nor_resource_tracker(data, tmp_path):
    table = tmp_path / "t.csv"
    proc = start_hooked(["measure", str(data["stack"]), *TARGET_ARGS, "--csv", str(table),
                         "--jobs", "2"], hook="slow:0.5")
    wait_rows(proc, table, 3)
    children = _children(proc.pid)
    names = [Path(f"/proc/{c}/cmdline").read_bytes() for c in children]
    assert len(children) >= 3, names  # two workers and the resource tracker
    assert any(b"resource_tracker" in n for n in names), names
    proc.kill()  # SIGKILL of the command alone, as `kill -9 PID` does
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(_alive(c) for c in children):
        time.sleep(0.1)
    left = [c for c in children if _alive(c)]
    for c in left:
        os.kill(c, signal.SIGKILL)
    assert not left, "processes outlived the command"


# -- (8) damaged rows -------------------------------------------------------------------------
def _table_of(data, tmp_path, n=N):
    table = tmp_path / "t.csv"
    files = [str(data["folder"] / f"frame{i}.png") for i in range(n)]
    cp.run_campaign(files, Detector(TARGET), tables=[cp.CsvTable(table)], jobs=1)
    return table, files


def test_a_damaged_row_is_named_and_dropped_alone(data, tmp_path, capsys):
    table, files = _table_of(data, tmp_path)
    text = table.read_text().splitlines(keepends=True)
    cells = text[4].split(",")
    cells[3] = "12.3.4"  # x of the frame on line 5 (frame3.png): not a number
    text[4] = ",".join(cells)
    table.write_text("".join(text))
    dropped = []
    rows = cp.read_table(table, on_drop=dropped.append)
    assert len(rows) == N - 1  # the rows after the damaged one are kept
    assert len(dropped) == 1 and "line 5: x is not a finite number" in dropped[0]
    # Resume: one line says what was dropped, its frame is measured again, nothing else.
    argv = ["measure", *files, *TARGET_ARGS, "--csv", str(table), "--jobs", "1"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert len(lines(err)) == 1 and "1 damaged row dropped" in err and "line 5" in err
    rows = cp.read_table(table)
    assert sorted(keys(rows)) == sorted((f, 0) for f in files)
    assert keys(rows)[-1] == (files[3], 0)
    assert main(argv) == 0 and capsys.readouterr().err == ""


def test_parquet_merge_keeps_its_journal_when_rows_cannot_be_read(data, tmp_path):
    pytest.importorskip("pyarrow")
    path = tmp_path / "t.parquet"
    det = Detector(TARGET)
    files = [str(data["folder"] / f"frame{i}.png") for i in range(4)]
    table = cp.ParquetTable(path)
    rows = [cp.measurement_row(f, 0, None, det.measure(data["frames"][i]))
            for i, f in enumerate(files)]
    for r in rows:
        table.append(r)
    table.sync()
    # The journal is damaged while the run goes on (a bad disk block, another program).
    journal = table.journal_path.read_text().splitlines(keepends=True)
    journal[2] = journal[2].replace("True", "Trve", 1)
    table.journal_path.write_text("".join(journal))
    table.close()
    assert table.journal_path.exists()  # not deleted: its damaged row is not lost for good
    assert table.dropped and "kept" in table.dropped[-1]
    assert sorted(keys(cp.read_table(path))) == sorted((f, 0) for f in files if f != files[1])
    # The next run measures that frame again, merges and removes the journal.
    cp.run_campaign(files, det, tables=[cp.ParquetTable(path)], jobs=1)
    assert not table.journal_path.exists()
    assert sorted(keys(cp.read_table(path))) == sorted((f, 0) for f in files)


def test_plot_of_a_parquet_table_after_a_crash_reads_its_journal(data, tmp_path, capsys):
    pytest.importorskip("pyarrow")
    pytest.importorskip("matplotlib")
    path = tmp_path / "t.parquet"
    det = Detector(TARGET)
    journal = cp.CsvTable(tmp_path / "t.parquet.partial.csv")  # what a crash leaves
    for i in range(3):
        journal.append(cp.measurement_row(f"f{i}.png", 0, float(i), det.measure(
            data["frames"][i])))
    journal.close()
    assert not path.exists()
    assert [r["file"] for r in cp.read_table(path)] == ["f0.png", "f1.png", "f2.png"]
    assert main(["plot", str(path), "-o", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 0


# -- (9) smaller ones -----------------------------------------------------------------------
def test_a_file_name_with_a_newline_resumes(data, tmp_path, capsys):
    odd = tmp_path / "two\nlines, \"quoted\".png"
    shutil.copy(data["folder"] / "frame0.png", odd)
    other = tmp_path / "plain.png"
    shutil.copy(data["folder"] / "frame1.png", other)
    table = tmp_path / "t.csv"
    argv = ["measure", str(odd), str(other), *TARGET_ARGS, "--csv", str(table), "--jobs", "1"]
    assert main(argv) == 0
    size = table.stat().st_size
    assert main(argv) == 0 and table.stat().st_size == size
    assert capsys.readouterr().err == ""
    assert keys(cp.read_table(table)) == [(str(odd), 0), (str(other), 0)]
    # Resumed, the table holds both frames: nothing is cut and measured again.
    summary = cp.run_campaign([odd, other], Detector(TARGET), tables=[cp.CsvTable(table)],
                              jobs=1)
    assert (summary.skipped, summary.measured) == (2, 0)


def test_dask_address_that_is_not_one(data):
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "phasepose.cli", "measure",
                        str(data["folder"] / "frame0.png"), *TARGET_ARGS,
                        "--dask", "notanaddress"], capture_output=True, text=True, timeout=120)
    assert time.monotonic() - t0 < 20
    assert r.returncode == 2 and len(lines(r.stderr)) == 1, r.stderr
    assert "notanaddress" in r.stderr and "Traceback" not in r.stderr


def test_parquet_interrupted_counts_its_rows_once(data, tmp_path):
    pytest.importorskip("pyarrow")
    path = tmp_path / "t.parquet"
    # 0.3 s a frame: the run outlasts the journal's sync interval (1 s) even on a
    # loaded machine, so that rows are in the journal before the signal.
    proc = start_hooked(["measure", str(data["stack"]), *TARGET_ARGS, "--parquet", str(path),
                         "--jobs", "1"], hook="slow:0.3")
    wait_rows(proc, tmp_path / "t.parquet.partial.csv", 3)
    os.killpg(proc.pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and len(lines(err)) == 1, err
    said = int(err.split("interrupted; ")[1].split(" rows")[0])
    assert said == len(cp.read_table(path)) > 0


def test_more_jobs_than_cores_warns_in_one_line(data, tmp_path, capsys):
    jobs = default_jobs() + 1
    files = [str(data["folder"] / f"frame{i}.png") for i in range(3)]
    code = main(["measure", *files, *TARGET_ARGS, "--csv", str(tmp_path / "t.csv"),
                 "--jobs", str(jobs)])
    err = capsys.readouterr().err
    assert code == 0
    assert len(lines(err)) == 1 and f"--jobs {jobs}" in err and "share" in err
    main(["measure", *files, *TARGET_ARGS, "--csv", str(tmp_path / "u.csv"), "--jobs", "1"])
    assert capsys.readouterr().err == ""


def test_a_folder_does_not_give_the_pictures_inspect_wrote(data, tmp_path):
    for i in range(2):
        shutil.copy(data["folder"] / f"frame{i}.png", tmp_path)
    for suffix in ("png", "svg", "pdf"):
        shutil.copy(data["folder"] / "frame0.png", tmp_path / f"frame0-inspect.{suffix}")
    names = [Path(p).name for p in cp.expand_inputs([tmp_path])]
    assert names == ["frame0.png", "frame1.png"]
    assert [Path(p).name for p in cp.expand_inputs([str(tmp_path / "*.png")])] == names
    named = str(tmp_path / "frame0-inspect.png")  # named on its own, it is a frame
    assert cp.expand_inputs([named]) == [named]


def test_stack_frames_print_with_their_index_and_short_times(data, capsys):
    assert main(["measure", str(data["stack"]), *TARGET_ARGS, "--jobs", "1"]) == 0
    out = lines(capsys.readouterr().out)
    assert out[0].startswith(f"{data['stack']}[0]: x = ") and len(out) == N
    assert main(["measure", str(data["folder"] / "frame0.png"), *TARGET_ARGS]) == 0
    assert capsys.readouterr().out.startswith(f"{data['folder'] / 'frame0.png'}: x = ")
    assert main(["measure", str(data["stack"]), *TARGET_ARGS, "--json", "--jobs", "1"]) == 0
    text = capsys.readouterr().out.splitlines()
    assert '"time": 0.15,' in text[3] and json.loads(text[3])["time"] == 0.15


def test_measure_help_says_what_it_does_its_exit_codes_and_where_the_docs_are(capsys):
    with pytest.raises(SystemExit):
        main(["measure", "--help"])
    out = capsys.readouterr().out
    assert "Measure the pose" in out and "exit status" in out
    for code in ("0 ", "1 ", "2 ", "130"):
        assert f"  {code}" in out
    assert "docs/CAMPAIGNS.md" in out
