"""
A measurement campaign and its plots
====================================

A campaign measures every frame of a set of images, TIFF stacks or videos into
one table, resumably and in parallel (:doc:`/CAMPAIGNS`).  Here a simulated
stage moves the target along a circle while a camera records 40 frames into a
TIFF stack; ``phasepose measure`` turns the stack into a CSV table, and
:func:`phasepose.plots.campaign_figure` (the ``phasepose plot`` command) draws it.
Then the same for a target that stands still: a stability study, with the
histograms and Allan deviations of the measured pose.
"""

import math
import tempfile
from pathlib import Path

import numpy as np
import tifffile

import phasepose
from phasepose.cli import main as phasepose_command
from phasepose.plots import campaign_figure
from phasepose.tables import read_table

target = phasepose.Target(bits=12, period=9.0, unit="µm")
camera = phasepose.Degradations(blur_sigma=1.0, black=200, white=3500, bit_depth=12,
                                shot_noise=20000, read_noise=3.0)

# %%
# The motion: a circle of 20 µm radius, with a slow turn of the stage.

frames = 40
t = np.arange(frames) / frames
centre_x, centre_y = 40_000.0, 50_000.0
poses = [phasepose.Pose(x=centre_x + 20.0 * math.cos(2 * math.pi * k),
                        y=centre_y + 20.0 * math.sin(2 * math.pi * k),
                        theta=0.4 + 1e-3 * k, pixel_size=1.2) for k in t]
stack = np.stack([phasepose.render(target, p, (320, 320), camera, seed=i)
                  for i, p in enumerate(poses)])
folder = Path(tempfile.mkdtemp())
tifffile.imwrite(folder / "stack.tif", stack)

# %%
# The same as the shell command
# ``phasepose measure stack.tif --bits 12 --period 9 --csv run.csv --jobs 1``.
# Rerunning it would carry on where it stopped, without duplicating a row.

code = phasepose_command(["measure", str(folder / "stack.tif"), "--bits", "12",
                          "--period", "9", "--csv", str(folder / "run.csv"), "--jobs", "1"])
rows = read_table(folder / "run.csv")
print(f"exit code {code}; {len(rows)} rows, {sum(bool(r['valid']) for r in rows)} valid")
errors = [math.hypot(r["x"] - p.x, r["y"] - p.y) for r, p in zip(rows, poses, strict=True)]
print(f"largest position error: {max(errors) * 1000:.1f} nm")

# %%
# The plot of ``phasepose plot run.csv --moving --frame-interval 0.1``: the
# trajectory, then x, y and θ against time.

fig = campaign_figure(rows, static=False, frame_interval=0.1,
                      title="a simulated circle of 20 µm")

# %%
# A target that stands still, 40 frames of independent noise: the spread of
# the measured pose is the resolution of one image, and the Allan deviation
# tells how much averaging frames would gain (white noise falls as
# ``tau ** -1/2``).

still = phasepose.Pose(x=centre_x, y=centre_y, theta=0.4, pixel_size=1.2)
tifffile.imwrite(folder / "still.tif",
                 np.stack([phasepose.render(target, still, (320, 320), camera, seed=100 + i)
                           for i in range(frames)]))
phasepose_command(["measure", str(folder / "still.tif"), "--bits", "12", "--period", "9",
                   "--csv", str(folder / "still.csv"), "--jobs", "1"])
rows = read_table(folder / "still.csv")
x = np.array([r["x"] for r in rows])
print(f"{len(rows)} frames; standard deviation of x: {x.std(ddof=1) * 1000:.2f} nm")
fig_still = campaign_figure(rows, static=True, frame_interval=0.1, title="a still target")
