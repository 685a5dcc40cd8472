"""Fuzzing the CSV resume: a real table, cut and corrupted at random, then resumed.

A real campaign table of 6 frames is written once.  Each example truncates
it, overwrites some of its bytes or inserts some (line breaks, quotes,
commas, NULs and bytes that are not UTF-8 among them), then runs
``phasepose measure`` on the same frames into it.  The frames are measured
once, up front: the resume's measure function hands back those measurements
(``run_campaign(..., measure=)``), so that an example costs milliseconds.

Invariants: no traceback; at most one line on standard error; exit status 2
with one line and the file untouched, or a completed table; every frame in
it exactly once (resume never duplicates a row); every row that was intact
before is still there, byte for byte (nothing already written is lost),
unless the damage gave its frame to another row first.
"""

import contextlib
import io
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phasepose import Pose, Target
from phasepose import campaign as cp
from phasepose import tables
from phasepose.cli import main
from phasepose.detector import Detector
from phasepose.io import write_image
from phasepose.simulator import Degradations, render

import campaign_hooks as hooks

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9"]
N = 6
MEASURED = {}  # file -> its measurement, filled by the fixture


def _measured(detector, task, image):
    return MEASURED[task.file]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    deg = Degradations(black=150, white=3600, bit_depth=12, read_noise=3.0)
    det = Detector(TARGET)
    files = []
    for i in range(N):
        im = render(TARGET, Pose(5000.0 + 0.5 * i, 7000.0, 0.3, 9 / 6.5), (256, 256), deg,
                    seed=i)
        name = root / (f"frame{i}.png" if i != 2 else 'odd, "name"\nframe2.png')
        write_image(name, im)
        files.append(str(name))
        MEASURED[str(name)] = det.measure(im)
    table = root / "base.csv"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cp, "run_campaign", hooks.hooked(cp.run_campaign, _measured))
        assert main(["measure", *files, *TARGET_ARGS, "--csv", str(table), "--jobs", "1"]) == 0
    data = table.read_bytes()
    assert len(cp.read_table(table)) == N
    yield {"root": root, "files": files, "data": data}
    MEASURED.clear()


BYTES = st.one_of(st.sampled_from([b"\n", b'"', b",", b"\x00", b"\xff", b"\r", b"x", b"9",
                                   b"True", b"-"]), st.binary(min_size=1, max_size=3))


@st.composite
def damage(draw):
    kind = draw(st.sampled_from(["truncate", "overwrite", "insert", "both"]))
    return kind, draw(st.lists(st.tuples(st.floats(0, 1), BYTES), min_size=1, max_size=4)), \
        draw(st.floats(0, 1))


def _apply(data: bytes, spec) -> bytes:
    kind, edits, cut = spec
    if kind in ("overwrite", "insert", "both"):
        for where, b in edits:
            i = int(where * (len(data) - 1))
            if kind == "insert" or (kind == "both" and len(b) > 1):
                data = data[:i] + b + data[i:]
            else:
                data = data[:i] + b + data[i + len(b):]
    if kind in ("truncate", "both"):
        data = data[: int(cut * len(data))]
    return data


def _rows_of(data: bytes) -> list[bytes]:
    """The raw rows of a table (a quoted file name may hold a line break)."""
    if b"\n" not in data:
        return []
    body = data[data.index(b"\n") + 1:]
    out, pos = [], 0
    while pos < len(body):
        end = tables._record_end(body, pos)
        if end is None:
            break
        out.append(body[pos:end])
        pos = end
    return out


def _key_of(raw: bytes):
    try:
        row = tables._parse_record(raw, cp.COLUMNS, tables._KIND)
    except ValueError:
        return None
    return (row["file"], row["frame"])


_COUNTER = iter(range(10**9))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=damage())
def test_resume_of_a_cut_or_corrupted_table(base, spec):
    data = _apply(base["data"], spec)
    folder = Path(tempfile.mkdtemp(dir=base["root"], prefix=f"ex{next(_COUNTER)}-"))
    path = folder / "t.csv"
    path.write_bytes(data)
    err, out = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(out):
        mp.setattr(cp, "run_campaign", hooks.hooked(cp.run_campaign, _measured))
        code = main(["measure", *base["files"], *TARGET_ARGS, "--csv", str(path),
                     "--jobs", "1"])
    text = err.getvalue()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert "Traceback" not in text
    assert len(lines) <= 1, text
    if code == 2:
        assert len(lines) == 1 and path.read_bytes() == data
        shutil.rmtree(folder)
        return
    assert code in (0, 1), text
    after = path.read_bytes()
    rows = cp.read_table(path)
    got = [(r["file"], r["frame"]) for r in rows]
    assert len(got) == len(set(got))  # never a frame twice
    assert {(f, 0) for f in base["files"]} <= set(got)  # complete
    # Nothing written before is lost: each original row still intact in the damaged file
    # is in the resumed one, unless a damaged row before it holds its frame.
    original = set(_rows_of(base["data"]))
    damaged = _rows_of(data)
    kept = set(_rows_of(after))
    for i, raw in enumerate(damaged):
        if raw in original and raw not in kept:
            key = _key_of(raw)
            assert any(_key_of(other) == key for other in damaged[:i]), raw
    # A second resume changes nothing and says nothing.
    err2 = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err2), \
            contextlib.redirect_stdout(io.StringIO()):
        mp.setattr(cp, "run_campaign", hooks.hooked(cp.run_campaign, _measured))
        main(["measure", *base["files"], *TARGET_ARGS, "--csv", str(path), "--jobs", "1"])
    assert path.read_bytes() == after and err2.getvalue() == ""
    shutil.rmtree(folder)
