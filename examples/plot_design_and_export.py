"""
Design and export a target
==========================

A target is defined by its code depth and its period (:class:`phasepose.Target`);
:func:`phasepose.export` writes it, or a region of it, in the format given by the
file extension: a JSON descriptor, a PNG or SVG picture, or a GDSII or OASIS
layout for a mask shop (``.gds`` and ``.oas`` need the optional ``layout`` extra,
``pip install 'phasepose[layout]'``, and take whole targets: see
:doc:`/EXPORTS`).
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

import phasepose
from phasepose.exports import dot_count, dot_image

# %%
# An 8-bit code gives ``3 (2**8 + 8 - 2) = 786`` lines and columns: with a
# 20 µm period, a target of 15.7 mm.

target = phasepose.Target(bits=8, period=20.0, unit="µm", description="8-bit, 20 µm")
print(f"{target.n_lines} lines, {target.size / 1000:.2f} mm on a side, "
      f"{dot_count(target)} dots")

# %%
# Export a region of 30 x 30 periods in three formats.  The JSON descriptor
# always describes the whole target and records the region as its region of
# interest; the pictures draw the region only.

region = (1000.0, 2000.0, 600.0, 600.0)     # x, y, width, height in µm
folder = Path(tempfile.mkdtemp())
for name in ("target.json", "region.svg", "region.png"):
    phasepose.export(target, folder / name, region=region)
    print(f"{name:12s}{(folder / name).stat().st_size:8d} bytes")
print((folder / "target.json").read_text())

# %%
# A descriptor names the target: reading it back gives the same target.

again = phasepose.Target.load(folder / "target.json")
print(again == target.with_(region_of_interest=region))

# %%
# The PNG raster has one pixel per half period: the bright pixels are the
# dots.  Every third line and column is a reference line, always full; the
# middle line of each group of three is present where its code bit is 1.

raster = dot_image(target, region)
fig, ax = plt.subplots(figsize=(5, 5))
ax.imshow(raster, cmap="gray", interpolation="nearest")
ax.set_title(f"region {region} µm: {raster.shape[1]} x {raster.shape[0]} pixels", fontsize=9)
ax.set_axis_off()
plt.show()
