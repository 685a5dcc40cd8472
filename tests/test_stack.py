"""Stacks and streams in one call (phasepose.stack): batched frames, continuity, honesty."""

import math
import tracemalloc

import numpy as np
import pytest

from phasepose import Detector, Pose, Target
from phasepose.stack import ContinuityRule, code_agreement, measure_stack
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=200, white=3000, bit_depth=12, read_noise=5.0)
SIZE = 256
PIXEL = 1.35  # 6.7 pixels per period: the 12-bit code's 36 periods fit in 256 pixels


def slow(n, start=(40000.0, 30000.0, 0.4), step=0.04, jumps=None, size=SIZE, seed=0):
    """Poses moving by ``step`` of a period per frame, with ``jumps[i]`` periods
    (along x) added from frame ``i`` on; and their frames (12-bit camera)."""
    jumps = jumps or {}
    x0, y0, t0 = start
    poses, extra = [], 0.0
    for i in range(n):
        extra += jumps.get(i, 0.0)
        poses.append(Pose(x0 + (step * i + extra) * TARGET.period,
                          y0 - 0.5 * step * i * TARGET.period, t0 + 1e-4 * i, PIXEL))
    frames = np.stack([render(TARGET, p, (size, size), CAMERA, seed=seed + i)
                       for i, p in enumerate(poses)])
    return poses, frames


def right(m, pose):
    """Valid and within a tenth of a period of the truth."""
    return m.valid and max(abs(m.x - pose.x), abs(m.y - pose.y)) < 0.1 * TARGET.period


def test_a_stack_without_continuity_is_measured_as_frame_by_frame():
    _, frames = slow(7)
    frames[3] = 0  # a frame with no lattice: the same invalid result too
    det = Detector(TARGET)
    alone = [det.measure(f) for f in frames]
    for got in (list(measure_stack(det, frames, track=False, batch=3)),
                list(measure_stack(det, iter(list(frames)), track=False, batch=4))):
        assert len(got) == len(alone)
        for a, b in zip(got, alone, strict=True):
            assert a.valid == b.valid and a.reason == b.reason
            if a.valid:
                assert abs(a.x - b.x) / PIXEL < 1e-6 and abs(a.y - b.y) / PIXEL < 1e-6
                assert abs(a.theta - b.theta) < 1e-9
    assert sum(m.valid for m in alone) == 6


def test_a_slow_stack_is_tracked_and_right():
    poses, frames = slow(20)
    det = Detector(TARGET)
    got = list(det.measure_stack(frames, rule=ContinuityRule(reread_every=8)))
    assert all(right(m, p) for m, p in zip(got, poses, strict=True))
    # Decoded at frames 0, 8 and 16, tracked in between.
    assert [i for i, m in enumerate(got) if not m.tracked] == [0, 8, 16]
    cold = [det.measure(f) for f in frames]
    for m, c in zip(got, cold, strict=True):
        assert abs(m.x - c.x) / PIXEL < 2e-3 and abs(m.y - c.y) / PIXEL < 2e-3
        assert m.diagnostics["code_agreement"] > 0.5


@pytest.mark.parametrize("jump", [0.3, 0.5, 0.8, 1.0, 1.1, 3.0, 10.0, -6.0])
def test_a_sudden_jump_gives_no_wrong_position(jump):
    poses, frames = slow(10, jumps={5: jump})
    got = list(measure_stack(Detector(TARGET), frames))
    # Every frame valid and right: the jump is caught and the code read again
    # (a detector that refused the frames after the jump would fail here).
    assert sum(right(m, p) for m, p in zip(got, poses, strict=True)) == 10
    assert not got[5].tracked
    assert all(m.tracked for m in got[6:])


def test_a_frame_of_another_target_spliced_in_is_never_valid():
    poses, frames = slow(8)
    other = Target(bits=10, period=9.0)
    frames[4] = render(other, Pose(3000.0, 4000.0, 0.4, PIXEL), (SIZE, SIZE), CAMERA, seed=99)
    got = list(measure_stack(Detector(TARGET), frames))
    assert not got[4].valid
    assert sum(right(m, p) for i, (m, p) in enumerate(zip(got, poses, strict=True))
               if i != 4) == 7


def test_code_agreement_falls_one_line_off():
    from dataclasses import replace

    _, frames = slow(1)
    m = Detector(TARGET).measure(frames[0])
    state = m.track_state
    assert code_agreement(frames[0], m, TARGET) > 0.8
    for lines in (1, 2, 3, 6, 9):
        for axis in (state.frame.x_axis, state.frame.y_axis):
            c = list(state.c)
            c[axis] += 2 * math.pi * lines
            off = replace(m, track_state=replace(state, c=tuple(c)))
            assert not code_agreement(frames[0], off, TARGET) > 0.2


def test_streams_of_several_sizes_and_bad_input():
    det = Detector(TARGET, refine=False)
    poses, small = slow(3)
    _, large = slow(2, size=320)
    got = list(measure_stack(det, [*small, *large, small[0]], batch=8))
    assert len(got) == 6 and all(m.valid for m in got)
    assert got[3].image_shape == (320, 320) and not got[3].tracked
    with pytest.raises(ValueError, match="3-D array"):
        list(measure_stack(det, small[0]))
    with pytest.raises(ValueError, match="batch"):
        list(measure_stack(det, small, batch=0))
    with pytest.raises(ValueError, match="iterable"):
        list(measure_stack(det, 12))
    with pytest.raises(ValueError, match="2-D"):
        list(measure_stack(det, [small[0], np.zeros(5)]))
    with pytest.raises(ValueError, match="reread_every"):
        ContinuityRule(reread_every=0)
    with pytest.raises(ValueError, match="detector"):
        list(measure_stack(None, small))


def test_memory_is_a_few_times_the_batch():
    _, frames = slow(16)
    frames = frames.astype(np.uint16)
    det = Detector(TARGET)
    list(measure_stack(det, frames[:2], batch=2))  # warm caches
    tracemalloc.start()
    list(measure_stack(det, frames, batch=16))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 * frames.nbytes


@pytest.mark.parametrize("model", ["radial", "plane", "cubic"])
def test_the_batched_tracking_is_that_of_frame_by_frame_tracking(monkeypatch, model):
    from phasepose import stack

    poses, frames = slow(24, jumps={6: 0.3, 13: 1.0})
    frames[18] = 0  # a frame with no lattice: measured in full, not valid
    det = Detector(TARGET, phase_model=model)
    rule = ContinuityRule(reread_every=10)
    batched = list(measure_stack(det, frames, batch=8, rule=rule))
    monkeypatch.setattr(stack._Stream, "vectorised", False)
    alone = list(measure_stack(det, frames, batch=8, rule=rule))
    assert [m.tracked for m in batched] == [m.tracked for m in alone]
    assert [m.valid for m in batched] == [m.valid for m in alone]
    assert sum(m.tracked for m in batched) >= 15 and not batched[18].valid
    for a, b in zip(batched, alone, strict=True):
        if a.valid:
            assert abs(a.x - b.x) / PIXEL < 1e-6 and abs(a.y - b.y) / PIXEL < 1e-6
            assert abs(a.theta - b.theta) < 1e-9
            # The batched pose (whole arrays) is each frame's own, field by field.
            assert a.pixel_size == pytest.approx(b.pixel_size, rel=1e-9)
            assert a.period_px == pytest.approx(b.period_px, rel=1e-9)
            assert np.allclose(a.fine, b.fine, rtol=0, atol=1e-6 * PIXEL)
            for name in ("x", "y", "theta", "pixel_size"):
                assert getattr(a.uncertainty, name) == pytest.approx(
                    getattr(b.uncertainty, name), rel=1e-6)
            assert a.diagnostics["fit_rms"] == pytest.approx(b.diagnostics["fit_rms"],
                                                             rel=1e-6)
            assert np.allclose(a.track_state.c, b.track_state.c, rtol=0, atol=1e-9)
            assert np.allclose(a.track_state.freqs, b.track_state.freqs, rtol=1e-9, atol=0)
            assert a.diagnostics["code_agreement"] == pytest.approx(
                b.diagnostics["code_agreement"], abs=1e-9)
    assert sum(right(m, p) for m, p in zip(batched, poses, strict=True)) == 23
