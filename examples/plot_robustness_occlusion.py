"""
Robustness to occlusion
=======================

The paper's Section IV-E covers an image progressively with black discs and
counts how often the absolute position is still right (Fig. 10).  This is a
tiny version of that protocol: 10 random poses, images of 256 pixels, the discs
of each pose nested from one covered fraction to the next.  The full protocol
(300 poses, 1024 pixels) is ``phasepose experiment occlusion``; its figures are
in :doc:`/ROBUSTNESS`.

A measurement is *right* when it is valid and within a quarter period of the
truth; a valid but wrong position would be counted apart (the detector's
integrity checks exist so that there is none).
"""

import math

import matplotlib.pyplot as plt
import numpy as np

import phasepose

target = phasepose.Target(bits=12, period=9.0, unit="µm")
size = 256
fractions = np.round(np.arange(0.0, 0.75, 0.05), 2)
rng = np.random.default_rng(0)
detector = phasepose.Detector(target)

right = np.zeros(fractions.size)
valid = np.zeros(fractions.size)
wrong = 0
trials = 10
for _ in range(trials):
    pose = phasepose.Pose(x=rng.uniform(5000, 100000), y=rng.uniform(5000, 100000),
                          theta=rng.uniform(-math.pi, math.pi), pixel_size=1.5)
    seed = int(rng.integers(2**32))
    for i, f in enumerate(fractions):
        camera = phasepose.Degradations(black=0, white=3754, bit_depth=12, shot_noise=True,
                                        read_noise=1.0, occlusion=float(f))
        m = detector.measure(phasepose.render(target, pose, (size, size), camera, seed=seed))
        close = m.valid and math.hypot(m.x - pose.x, m.y - pose.y) < target.period / 4
        valid[i] += m.valid
        right[i] += close
        wrong += m.valid and not close

print(f"{trials} poses x {fractions.size} fractions; valid but wrong: {wrong}")
for f, r in zip(fractions, right, strict=True):
    print(f"covered {f:4.2f}: right {r / trials:4.0%}")

# %%
# The curve: the share of right positions against the covered fraction.

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(fractions, right / trials, "o-", label="right")
ax.plot(fractions, valid / trials, "s--", label="valid", alpha=0.6)
ax.set_xlabel("covered fraction of the image")
ax.set_ylabel(f"share of {trials} poses")
ax.set_ylim(-0.05, 1.05)
ax.legend()
ax.grid(alpha=0.3)
plt.show()
