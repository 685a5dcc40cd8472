"""What the experiments share: the target, the scenes, the camera, random poses, the right answer.

Every experiment looks at the paper's 12-bit target of period 9 µm in
square images, in one of the named :data:`SCENES` (``--scene``):

``paper`` (the default)
    The paper's own field of view (Section III-B4: "around 40 lines and
    columns spread over 1024 x 1024 pixels"): 40 periods across the image,
    25.6 pixels per period at 1024 pixels, about 13 coding lines per axis.
``real-sampling``
    The sampling of the paper's real image (``../shared/data``): 14.7 pixels
    per period at 1024 pixels, 69.7 periods across, about 23 coding lines
    per axis, nearly twice the paper's redundancy.

Both keep their field of view at other ``--size`` values, which change the
sampling (12.8 and 7.35 pixels per period at 512).  The occluding discs are
the paper's in both (Section IV-E: radii 20 to 75 pixels per 1024 pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..pose import Pose
from ..simulator import Degradations
from ..target import Target

__all__ = ["TARGET", "Scene", "SCENES", "DEFAULT_SCENE", "scene", "PIXELS_PER_PERIOD", "NOMINAL",
           "LOW_LIGHT", "pixel_size", "trial_rng", "random_pose", "position_error_px", "is_right",
           "pose_fields", "measurement_fields", "measurement_row", "camera"]

#: The paper's target: 12 bits, period 9 µm (11 x 11 cm).
TARGET = Target(bits=12, period=9.0, unit="µm", description="12-bit, 9 µm (paper Section IV)")


@dataclass(frozen=True)
class Scene:
    """A field of view of the experiments.

    Attributes
    ----------
    name : str
        Name given to ``--scene``.
    pixels_per_period : float
        Pixels per period of the target at 1024 pixels across (the field of
        view is ``1024 / pixels_per_period`` periods at every size).
    occlusion_radius : (float, float)
        Radii of the occluding discs, pixels per 1024 pixels of the image.
    description : str
        One line for the summaries.
    """

    name: str
    pixels_per_period: float
    occlusion_radius: tuple[float, float] = (20.0, 75.0)
    description: str = ""

    @property
    def periods_across(self) -> float:
        """Periods of the target across the image."""
        return 1024.0 / self.pixels_per_period

    def period_px(self, size: int) -> float:
        """Pixels per period in images of ``size`` pixels."""
        return self.pixels_per_period * size / 1024.0

    def caption(self, size: int) -> str:
        """``scene NAME (P periods across, X px per period)`` for the summaries."""
        return (f"scene {self.name} ({self.periods_across:.1f} periods across, "
                f"{self.period_px(size):.2f} px per period)")


#: The named scenes; the first is the default of the occlusion, defocus and
#: noise-light experiments.
SCENES = {
    "paper": Scene("paper", 1024.0 / 40.0,
                   description="the paper's field of view: 40 periods across the image"),
    "real-sampling": Scene("real-sampling", 14.7,
                           description="the sampling of the paper's real image: "
                                       "69.7 periods across"),
}
DEFAULT_SCENE = "paper"
#: Pixels per period at 1024 pixels in the default scene.
PIXELS_PER_PERIOD = SCENES[DEFAULT_SCENE].pixels_per_period


def scene(name: str | Scene | None = None) -> Scene:
    """The scene called ``name`` (default :data:`DEFAULT_SCENE`)."""
    if isinstance(name, Scene):
        return name
    name = DEFAULT_SCENE if name is None else name
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}: use one of {', '.join(SCENES)}")
    return SCENES[name]
#: The nominal camera of the paper's Table I: grey levels 0 - 3754 of 12 bits,
#: shot noise of a 10 000 e- full well, read noise 1 grey level (~2.4 e-).
NOMINAL = Degradations(black=0.0, white=3754.0, bit_depth=12, shot_noise=True, read_noise=1.0)
#: The low-light camera of Table I: the same sensor, grey levels 70 - 90.
LOW_LIGHT = replace(NOMINAL, black=70.0, white=90.0)


def camera(**changes) -> Degradations:
    """The nominal camera with some degradations added."""
    return replace(NOMINAL, **changes)


def pixel_size(size: int, target: Target = TARGET, scene_name=None) -> float:
    """Pixel size (target unit) giving the scene's field of view in ``size`` pixels."""
    return target.period / scene(scene_name).period_px(size)


def trial_rng(seed: int, index: int, *stream: int) -> np.random.Generator:
    """The random source of trial ``index`` of a run of seed ``seed`` (and a sub-stream)."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, *stream]))


def random_pose(rng: np.random.Generator, size: int, target: Target = TARGET,
                scene_name=None) -> Pose:
    """A pose uniform over the whole target: the image stays on it, any angle,
    seen from either side, at the pixel size of the scene."""
    s = pixel_size(size, target, scene_name)
    margin = 0.75 * math.hypot(size, size) * s + 2 * target.period
    x, y = rng.uniform(margin, target.size - margin, 2)
    theta = rng.uniform(-math.pi, math.pi)
    return Pose(float(x), float(y), float(theta), s, bool(rng.integers(2)))


def position_error_px(m, pose: Pose) -> tuple[float, float]:
    """Error of the measured x and y, in pixels (NaN unless valid)."""
    if not m.valid:
        return math.nan, math.nan
    return (m.x - pose.x) / pose.pixel_size, (m.y - pose.y) / pose.pixel_size


def is_right(m, pose: Pose, target: Target = TARGET) -> bool:
    """A valid measurement whose absolute position is within a quarter period."""
    return bool(m.valid and abs(m.x - pose.x) < target.period / 4
                and abs(m.y - pose.y) < target.period / 4)


def pose_fields() -> tuple[str, ...]:
    return ("x_true", "y_true", "theta_true", "pixel_size_true", "mirrored")


def measurement_fields() -> tuple[str, ...]:
    return ("valid", "right", "wrong_valid", "error_x_px", "error_y_px", "error_theta",
            "margin_x", "margin_y", "disagreements_x", "disagreements_y", "decided_x",
            "decided_y", "start_x", "start_y", "span_x", "span_y", "reason")


def measurement_row(m, pose: Pose) -> dict:
    """The columns of :func:`pose_fields` and :func:`measurement_fields` for one image."""
    ex, ey = position_error_px(m, pose)
    right = is_right(m, pose)
    codes = {c.axis: c for c in m.bits}
    row = {"x_true": pose.x, "y_true": pose.y, "theta_true": pose.theta,
           "pixel_size_true": pose.pixel_size, "mirrored": pose.mirrored,
           "valid": bool(m.valid), "right": right, "wrong_valid": bool(m.valid and not right),
           "error_x_px": ex, "error_y_px": ey,
           "error_theta": (math.remainder(m.theta - pose.theta, 2 * math.pi)
                           if math.isfinite(m.theta) else math.nan),
           "reason": m.reason or ""}
    for axis in ("x", "y"):
        c = codes.get(axis)
        row[f"margin_{axis}"] = math.nan if c is None or c.margin is None else c.margin
        row[f"disagreements_{axis}"] = -1 if c is None or c.disagreements is None \
            else c.disagreements
        row[f"decided_{axis}"] = 0 if c is None else c.decided
        # The best place of the run (valid or not) and its length: with the
        # start of a reference image of the same pose, whether it was right.
        row[f"start_{axis}"] = -1 if c is None or c.start is None else c.start
        row[f"span_{axis}"] = 0 if c is None else len(c.bits)
    return row


def rate(values) -> float:
    """Mean of booleans, NaN for none."""
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def all_right_up_to(table, key: str) -> float:
    """The largest ``level[key]`` of a curve (levels in increasing order, each with its
    ``success`` rate) up to which every image was right; NaN if the first level was not."""
    best = math.nan
    for level in table:
        if level["success"] < 1.0:
            break
        best = level[key]
    return best


# -- shared by the summaries ------------------------------------------------------------
def reason_kind(reason: str) -> str:
    """A reason without its numbers, to count failures by kind."""
    import re

    number = r"(?<![\w-])[-+]?\d+(\.\d+)?"
    parts = [re.sub(number, "N", p.strip()) for p in (reason or "").split(";")]
    parts = [re.sub(r"^[xy]: ", "", p) for p in parts]
    return "; ".join(sorted(set(parts)))
