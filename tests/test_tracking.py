"""Tracking a stream of frames, and measuring many images in parallel."""

import math
from multiprocessing import shared_memory

import numpy as np
import pytest

from phasepose import Detector, Pose, Target
from phasepose.parallel import MeasurementPool, measure_many
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=200, white=3000, bit_depth=12, read_noise=5.0)


def moving(n, step_periods, size=512, start=(40000.0, 30000.0, 0.5)):
    x0, y0, t0 = start
    poses = [Pose(x0 + step_periods * 9.0 * i, y0 - 0.6 * step_periods * 9.0 * i,
                  t0 + 2e-4 * i, 0.9) for i in range(n)]
    return poses, [render(TARGET, p, (size, size), CAMERA, seed=i) for i, p in enumerate(poses)]


@pytest.mark.parametrize("refine, profile", [(False, False), (True, False), (False, True)])
def test_track_matches_cold_measurements(refine, profile):
    det = Detector(TARGET, refine=refine, profile=profile)
    poses, frames = moving(8, 0.11)
    prev = None
    for i, (p, img) in enumerate(zip(poses, frames, strict=True)):
        m = det.track(img, prev)
        cold = det.measure(img)
        assert m.valid and cold.valid
        assert m.tracked == (i > 0)
        # Same result as a cold measurement to 1e-4 pixel.
        assert abs(m.x - cold.x) / p.pixel_size < 1e-4
        assert abs(m.y - cold.y) / p.pixel_size < 1e-4
        # theta: within 5e-6 rad (the bias correction is carried from the previous frame)
        assert abs(math.remainder(m.theta - cold.theta, 2 * math.pi)) < 5e-6
        # And right.
        assert abs(m.x - p.x) < 0.01 and abs(m.y - p.y) < 0.01
        prev = m


def test_track_falls_back_on_a_large_step():
    det = Detector(TARGET, refine=False)
    poses, frames = moving(2, 0.4)  # 0.4 period between frames: beyond max_step
    first = det.measure(frames[0])
    m = det.track(frames[1], first)
    assert m.valid and not m.tracked
    assert abs(m.x - poses[1].x) < 0.01


def test_track_needs_a_valid_previous_frame():
    det = Detector(TARGET, refine=False)
    _, frames = moving(1, 0.0)
    blank = det.measure(np.zeros((512, 512)))
    m = det.track(frames[0], blank)
    assert m.valid and not m.tracked
    with pytest.raises(ValueError, match="max_step"):
        Detector(TARGET, max_step=0.7)


def test_measure_many_in_two_processes_matches_one():
    det = Detector(TARGET, refine=False)
    _, frames = moving(4, 0.3, size=384)
    # Integer, float64 (sent as float32) and float32 images, and a larger
    # one that makes its slot grow.
    frames = frames + [frames[0].astype(np.float64), frames[1].astype(np.float32),
                       moving(1, 0.0, size=512)[1][0]] + frames
    serial = measure_many(det, frames, jobs=1)
    with MeasurementPool(det, jobs=2) as pool:
        parallel = list(pool.map(frames))
        again = list(pool.map(frames[:3]))
    assert [m.x for m in serial] == [m.x for m in parallel]
    assert [m.x for m in serial[:3]] == [m.x for m in again]
    assert all(m.valid for m in parallel)
    with pytest.raises(ValueError, match="jobs"):
        MeasurementPool(det, jobs=0)


def test_pool_reports_a_bad_image_and_goes_on():
    det = Detector(TARGET, refine=False)
    _, frames = moving(2, 0.3, size=384)
    with MeasurementPool(det, jobs=2) as pool:
        with pytest.raises(ValueError, match="NaN"):
            list(pool.map([frames[0], np.full((64, 64), np.nan), frames[1]]))
        with pytest.raises(ValueError, match="2-D"):
            list(pool.map([np.zeros(5)]))
        with pytest.raises(RuntimeError, match="no pixels"):
            list(pool.map([frames[0], _NoPixels(), frames[1]]))
        # An error of any type met while collecting what was still in flight,
        # even a RuntimeError like a worker's death, is that image's: the
        # images after it are collected too, and the next map starts clean.
        with pytest.raises(ValueError, match="NaN"):
            list(pool.map([np.full((64, 64), np.nan), _NoPixels(), frames[1], frames[0]]))
        assert [m.x for m in pool.map(frames)] == [m.x for m in measure_many(det, frames, jobs=1)]
        # Abandoned part-way, then used again.
        first = next(iter(pool.map(frames)))
        assert [m.x for m in pool.map(frames)] == [first.x, det.measure(frames[1]).x]


class _NoPixels:
    """An image-like object whose pixels cannot be read (in a worker too)."""

    def __array__(self, *args, **kwargs):
        raise RuntimeError("no pixels here")


def test_pool_says_when_a_worker_dies_and_leaves_no_shared_memory():
    det = Detector(TARGET, refine=False)
    _, frames = moving(1, 0.3, size=384)
    pool = MeasurementPool(det, jobs=2)
    assert next(iter(pool.map(frames))).valid
    workers = pool._runner._workers
    names = [shm.name for w in workers for shm in w.slots if shm is not None]
    assert names
    workers[0].proc.kill()
    workers[0].proc.join()
    with pytest.raises(RuntimeError, match="worker 0 died"):
        list(pool.map(frames * 2))
    with pytest.raises(RuntimeError, match="died"):
        list(pool.map(frames))
    pool.close()
    for name in names:
        with pytest.raises(FileNotFoundError):
            shared_memory.SharedMemory(name=name)


def test_benchmark_runs_and_reports_every_figure():
    """The benchmark's machinery on small inputs (its times are not asserted)."""
    from phasepose.bench import run_benchmark

    lines = []
    results = run_benchmark(sizes=(256,), frames=2, passes=1, pool_size=256, pool_frames=4,
                            pool_rounds=1, out=lines.append)
    row = results[256]
    assert row["valid"] == 2 and row["max_error"] < 1e-3
    assert all(row[k] > 0 for k in ("fft", "fast", "default", "profile", "track", "memory"))
    assert results["pool"]["pool"] > 0 and "processes" in lines[-1]
    assert any(line.startswith("| 256 |") for line in lines)


def test_step_benchmark_runs_the_detector_chain():
    """benchmarks/bench_stages.py runs the detector's steps (its times are not asserted)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_stages.py"
    spec = importlib.util.spec_from_file_location("bench_stages", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    medians, fft = module.stage_times(256, n_images=2, passes=1)
    assert set(medians) == {"measure", *module.STEPS}
    assert fft > 0 and all(v > 0 for v in medians.values())
    for bad in (["12"], ["big"]):  # too small, not a number: a usage error, nothing run
        with pytest.raises(SystemExit) as exit_info:
            module.main(bad)
        assert exit_info.value.code == 2
