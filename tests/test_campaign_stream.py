"""Stacks and folders measured with continuity through the campaign and the CLI.

Slow-motion stacks (0.04 period per frame, 12-bit camera noise) of a 12-bit
target are rendered as 16-bit TIFF stacks and folders of PNG files, and
measured back by ``phasepose measure`` (continuity on, its default) and by
``run_campaign``: against the truth and against the frame-by-frame table
(``--no-continuity``).  The chunks are made small here (16 frames) so that a
stack of a few dozen frames is several chunks.
"""

import json

import numpy as np
import pytest
import tifffile

from phasepose import Detector, Pose, Target
from phasepose import campaign as cp
from phasepose.campaign import chunks
from phasepose.cli import main
from phasepose.io import write_image
from phasepose.simulator import Degradations, render

import campaign_hooks as hooks

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9"]
CAMERA = Degradations(black=200, white=3000, bit_depth=12, read_noise=5.0)
SIZE = 256
PIXEL = 1.35  # 6.7 pixels per period
N = 40


def poses(n=N, jumps=None, step=0.04):
    """Poses moving by ``step`` of a period per frame, with ``jumps[i]`` periods along x
    (and half as many along y) added from frame ``i`` on."""
    jumps = jumps or {}
    out, extra = [], 0.0
    for i in range(n):
        extra += jumps.get(i, 0.0)
        out.append(Pose(40000.0 + (step * i + extra) * TARGET.period,
                        30000.0 - (0.5 * step * i + 0.5 * extra) * TARGET.period,
                        0.4 + 1e-4 * i, PIXEL))
    return out


def frames_of(ps, seed=0):
    return np.stack([render(TARGET, p, (SIZE, SIZE), CAMERA, seed=seed + i).astype(np.uint16)
                     for i, p in enumerate(ps)])


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream")
    truth = poses()
    frames = frames_of(truth)
    stack = root / "stack.tif"
    tifffile.imwrite(stack, frames)
    folder = root / "frames"
    folder.mkdir()
    for i, im in enumerate(frames):
        write_image(folder / f"f{i}.png", im, bit_depth=16)
    return {"root": root, "stack": stack, "folder": folder, "truth": truth, "frames": frames}


@pytest.fixture(autouse=True)
def small_chunks(monkeypatch):
    # The frames are chunked in the command's process: its workers need not know.
    monkeypatch.setattr(chunks, "MAX_CHUNK", 16)
    monkeypatch.setattr(chunks, "FILE_CHUNK", 16)


def right(row, pose, tol=0.02):
    return row["valid"] and abs(row["x"] - pose.x) < tol and abs(row["y"] - pose.y) < tol


def measure(tmp_path, name, *inputs, flags=()):
    table = tmp_path / name
    code = main(["measure", *map(str, inputs), *TARGET_ARGS, "--csv", str(table), *flags])
    return code, cp.read_table(table)


def interrupt_after(n):
    """An ``on_row`` that interrupts the campaign (as Ctrl-C) at its ``n``-th row."""
    seen = []

    def on_row(row):
        seen.append(row)
        if len(seen) == n:
            raise KeyboardInterrupt

    return on_row


def compare_with_frame_by_frame(rows, cold):
    """Same frames, the same valid; positions within 2e-3 pixel of the cold rows
    (tracked rows), 1e-6 pixel (rows decoded)."""
    assert [(r["file"], r["frame"]) for r in rows] == [(r["file"], r["frame"]) for r in cold]
    assert [r["valid"] for r in rows] == [r["valid"] for r in cold]
    for r, c in zip(rows, cold, strict=True):
        if not r["valid"]:
            continue
        tol = 2e-3 if r["tracked"] or c["tracked"] else 1e-6
        assert abs(r["x"] - c["x"]) / PIXEL < tol and abs(r["y"] - c["y"]) / PIXEL < tol
        assert abs(r["theta"] - c["theta"]) < 1e-5


def test_the_cli_measures_a_stack_with_continuity_by_default(data, tmp_path):
    code, rows = measure(tmp_path, "run.csv", data["stack"], flags=["--jobs", "2"])
    assert code == 0
    assert all(right(r, p) for r, p in zip(rows, data["truth"], strict=True))
    # Each chunk of 16 frames starts with a full measurement; the others are tracked.
    assert [r["frame"] for r in rows if not r["tracked"]] == [0, 16, 32]
    tracked = [r for r in rows if r["tracked"]]
    assert all(r["bit_errors_x"] is None and r["margin_x"] is None for r in tracked)
    settings = json.loads((tmp_path / "run.csv.settings.json").read_text())
    assert settings["continuity"] is True
    code, cold = measure(tmp_path, "cold.csv", data["stack"], flags=["--no-continuity"])
    assert code == 0 and not any(r["tracked"] for r in cold)
    compare_with_frame_by_frame(rows, cold)
    assert json.loads((tmp_path / "cold.csv.settings.json").read_text())["continuity"] is False
    # One process or two: the same chunks, the same table, byte for byte.
    code, _ = measure(tmp_path, "one.csv", data["stack"], flags=["--jobs", "1"])
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "run.csv").read_bytes()
    # A table measured one way is not resumed the other.
    assert main(["measure", str(data["stack"]), *TARGET_ARGS, "--csv",
                 str(tmp_path / "cold.csv")]) == 2


def test_a_custom_continuity_rule_is_recorded_and_checked_on_resume(data, tmp_path):
    from phasepose.stack import ContinuityRule

    table = tmp_path / "rule.csv"
    rule = ContinuityRule(reread_every=8)
    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign([data["stack"]], Detector(TARGET), tables=[cp.CsvTable(table)],
                        jobs=1, rule=rule, on_row=interrupt_after(10))
    settings = json.loads((tmp_path / "rule.csv.settings.json").read_text())
    assert settings["continuity_rule"]["reread_every"] == 8
    # Resumed with the default rule: the two halves would not be measured alike.
    with pytest.raises(cp.TableError, match="continuity_rule"):
        cp.run_campaign([data["stack"]], Detector(TARGET), tables=[cp.CsvTable(table)], jobs=1)
    summary = cp.run_campaign([data["stack"]], Detector(TARGET), tables=[cp.CsvTable(table)],
                              jobs=1, rule=rule)
    assert summary.skipped == 10 and summary.measured == N - 10
    rows = cp.read_table(table)
    assert all(right(r, p) for r, p in zip(rows, data["truth"], strict=True))
    # A full measurement at least every 8 frames of each chunk.
    full = [r["frame"] for r in rows if not r["tracked"]]
    assert all(b - a <= 8 for a, b in zip(full, full[1:], strict=False))
    # The default rule is not written: tables from before the rule was recorded resume.
    code, _ = measure(tmp_path, "default.csv", data["stack"], flags=["--jobs", "1"])
    assert code == 0
    assert "continuity_rule" not in json.loads(
        (tmp_path / "default.csv.settings.json").read_text())


def test_a_video_is_measured_with_continuity_in_chunks(data, tmp_path):
    av = pytest.importorskip("av")
    path = tmp_path / "clip.mkv"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("ffv1", rate=100)
        stream.width, stream.height = SIZE, SIZE
        stream.pix_fmt = "gray16le"
        for im in data["frames"]:
            for packet in stream.encode(av.VideoFrame.from_ndarray(im, format="gray16le")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    code, rows = measure(tmp_path, "video.csv", path, flags=["--jobs", "2"])
    assert code == 0
    assert [r["frame"] for r in rows] == list(range(N))
    assert all(right(r, p) for r, p in zip(rows, data["truth"], strict=True))
    assert [r["frame"] for r in rows if not r["tracked"]] == [0, 16, 32]
    assert [r["time"] for r in rows] == pytest.approx([i / 100 for i in range(N)])
    code, cold = measure(tmp_path, "video-cold.csv", path, flags=["--no-continuity"])
    assert code == 0
    compare_with_frame_by_frame(rows, cold)


def test_a_folder_of_images_is_a_sequence_too(data, tmp_path):
    code, rows = measure(tmp_path, "folder.csv", data["folder"], flags=["--jobs", "2"])
    assert code == 0
    assert [r["frame"] for r in rows] == [0] * N
    assert all(right(r, p) for r, p in zip(rows, data["truth"], strict=True))
    assert [i for i, r in enumerate(rows) if not r["tracked"]] == [0, 16, 32]
    _, stack_rows = measure(tmp_path, "stack.csv", data["stack"], flags=["--jobs", "1"])
    for r, s in zip(rows, stack_rows, strict=True):  # the same numbers as the stack's
        assert (r["x"], r["y"], r["theta"], r["tracked"]) == \
            (s["x"], s["y"], s["theta"], s["tracked"])


def test_an_interrupted_run_resumes_with_a_full_measurement(data, tmp_path):
    whole = []
    cp.run_campaign([data["stack"]], Detector(TARGET), jobs=1, on_row=whole.append)
    table = tmp_path / "t.csv"
    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign([data["stack"]], Detector(TARGET), tables=[cp.CsvTable(table)],
                        jobs=1, on_row=interrupt_after(21))
    assert len(cp.read_table(table)) == 21
    summary = cp.run_campaign([data["stack"]], Detector(TARGET),
                              tables=[cp.CsvTable(table)], jobs=1)
    assert summary.skipped == 21 and summary.measured == N - 21
    rows = cp.read_table(table)
    assert [r["frame"] for r in rows] == list(range(N))
    # Frame 21 starts a chunk (measured in full); frame 32 starts the next, as before.
    assert [r["frame"] for r in rows if not r["tracked"]] == [0, 16, 21, 32]
    assert rows[:21] == whole[:21] and rows[32:] == whole[32:]
    compare_with_frame_by_frame(rows, whole)
    assert all(right(r, p) for r, p in zip(rows, data["truth"], strict=True))


@pytest.mark.parametrize("jump", [0.3, 0.5, 1.0, 10.0])
def test_a_sudden_jump_in_a_stack_gives_no_wrong_position(tmp_path, jump):
    truth = poses(24, jumps={7: jump})
    stack = tmp_path / "jump.tif"
    tifffile.imwrite(stack, frames_of(truth, seed=100))
    code, rows = measure(tmp_path, "jump.csv", stack, flags=["--jobs", "1"])
    assert code == 0
    # Every frame valid and right: the jump is seen and the code read again there.
    assert all(right(r, p) for r, p in zip(rows, truth, strict=True))
    assert not rows[7]["tracked"] and all(r["tracked"] for r in rows[8:16])


def test_a_frame_of_another_target_spliced_in_is_never_valid(tmp_path):
    truth = poses(20)
    frames = frames_of(truth, seed=200)
    other = Target(bits=10, period=9.0)
    frames[9] = render(other, Pose(3000.0, 4000.0, 0.4, PIXEL), (SIZE, SIZE), CAMERA,
                       seed=99).astype(np.uint16)
    stack = tmp_path / "spliced.tif"
    tifffile.imwrite(stack, frames)
    code, rows = measure(tmp_path, "spliced.csv", stack, flags=["--jobs", "2"])
    assert code == 1 and not rows[9]["valid"]
    assert all(right(r, p) for i, (r, p) in enumerate(zip(rows, truth, strict=True))
               if i != 9)
    assert not rows[10]["tracked"]  # nothing to track from: measured in full


def test_faults_inside_a_chunk_break_the_stream(data, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(12):
        write_image(folder / f"f{i:02d}.png", data["frames"][i], bit_depth=16)
    (folder / "f05.png").write_bytes(b"not a png")
    rows = []
    summary = cp.run_campaign([folder], Detector(TARGET), jobs=1, on_row=rows.append)
    assert summary.unreadable == 1 and rows[5]["reason"].startswith("unreadable:")
    assert [i for i, r in enumerate(rows) if not r["tracked"]] == [0, 5, 6]
    assert all(right(r, p) for i, (r, p) in enumerate(zip(rows, data["truth"], strict=False))
               if i != 5)


def test_a_worker_that_dies_in_a_chunk_gives_its_frames_a_row(data, tmp_path):
    table = tmp_path / "t.csv"
    summary = cp.run_campaign([data["stack"]], hooks.DieInStack(TARGET, data["frames"][20].sum()),
                              tables=[cp.CsvTable(table)], jobs=2)
    rows = cp.read_table(table)
    assert [r["frame"] for r in rows] == list(range(N))
    died = [r["frame"] for r in rows if (r["reason"] or "").startswith("worker died:")]
    assert died == list(range(16, 32))  # the chunk of frame 20
    assert "chunk (16 frames from" in rows[16]["reason"]
    others = [r for r in rows if r["frame"] not in died]
    assert all(right(r, data["truth"][r["frame"]]) for r in others)
    assert summary.not_valid == 16


def test_continuity_with_track_through_an_occlusion(data, tmp_path):
    frames = data["frames"][:24].copy()
    v, u = np.mgrid[:SIZE, :SIZE]
    for i in range(10, 13):  # all hidden but a window of about 8 coding lines per axis
        frames[i][(u - 128) ** 2 + (v - 128) ** 2 > 60**2] = 200
    stack = tmp_path / "occluded.tif"
    tifffile.imwrite(stack, frames)
    rows = []
    cp.run_campaign([stack], Detector(TARGET), jobs=1, track=True, on_row=rows.append)
    cold = []
    cp.run_campaign([stack], Detector(TARGET), jobs=1, track=True, continuity=False,
                    on_row=cold.append)
    assert [r["valid"] for r in rows] == [r["valid"] for r in cold]
    assert all(right(r, p) for r, p in zip(rows, data["truth"], strict=False) if r["valid"])
    assert sum(r["valid"] for r in rows) >= 21


def test_memory_of_a_campaign_is_a_few_chunks(data, tmp_path):
    import tracemalloc

    cp.run_campaign([data["stack"]], Detector(TARGET), jobs=1)  # warm caches
    tracemalloc.start()
    cp.run_campaign([data["stack"]], Detector(TARGET), jobs=1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    chunk = 16 * SIZE * SIZE * 2
    assert peak < 8 * chunk, f"{peak / chunk:.1f} chunks"


def test_chunk_lengths():
    assert chunks.chunk_length(None) == chunks.FILE_CHUNK
    assert chunks.chunk_length(1 << 30) == chunks.MIN_CHUNK
    assert chunks.chunk_length(1) == chunks.MAX_CHUNK


def test_the_workers_read_a_stacks_frames_from_its_block_of_pixels(data, tmp_path):
    from phasepose.campaign.sources import FrameSource
    from phasepose.io import ImageReadError

    tasks = list(FrameSource([str(data["stack"])], blocks=True))
    assert len(tasks) == N and all(t.image is None and t.block is not None for t in tasks)
    pairs = [(t, None) for t in tasks]
    chunk, block = next(chunks.chunked(pairs))
    assert isinstance(block, chunks.FileBlock) and len(chunk) == len(block) == 16
    assert np.array_equal(block.load(), data["frames"][:16])
    # Without blocks, the frames are read here, the same pixels.
    read = list(FrameSource([str(data["stack"])]))
    assert all(t.block is None for t in read)
    assert np.array_equal(np.stack([t.image for t in read]), data["frames"])
    # A big-endian stack: read in native order, the same values.
    big = tmp_path / "big.tif"
    tifffile.imwrite(big, data["frames"][:5].astype(">u2"), byteorder=">",
                     photometric="minisblack")
    tasks = list(FrameSource([str(big)], blocks=True))
    assert all(t.block is not None for t in tasks)
    _, block = next(chunks.chunked([(t, None) for t in tasks]))
    got = block.load()
    assert got.dtype.isnative and np.array_equal(got, data["frames"][:5])
    # The file cut short after the chunk was made: its frames get rows that say so.
    cut = tmp_path / "cut.tif"
    cut.write_bytes(data["stack"].read_bytes())
    chunk, block = next(chunks.chunked([(t, None)
                                        for t in FrameSource([str(cut)], blocks=True)]))
    with open(cut, "r+b") as fh:
        fh.truncate(block.offset + 1000)
    with pytest.raises(ImageReadError, match="truncated"):
        block.load()
    rows = chunks.measure_chunk(chunks.ChunkWork(cp.FrameWork(Detector(TARGET))), chunk, block)
    assert len(rows) == 16
    assert all(r["reason"].startswith("unreadable:") and not r["valid"] for r, _ in rows)
