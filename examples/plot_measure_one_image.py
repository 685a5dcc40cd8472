"""
Measure one image
=================

Render a camera image of a target at a known pose, measure it, and compare the
measured pose with the true one.

The target is the paper's: 12 code bits, a period of 9 µm, 11 cm on a side.  The
camera sees it at 0.6 µm per pixel, about 15 pixels per period, with the
degradations of a real bench: a slight blur, uneven light, shot and read noise
and a few dust specks (:class:`phasepose.Degradations`).
"""

import matplotlib.pyplot as plt

import phasepose

target = phasepose.Target(bits=12, period=9.0, unit="µm")
truth = phasepose.Pose(x=34827.5, y=26760.0, theta=2.9989, pixel_size=0.6118)
camera = phasepose.Degradations(blur_sigma=1.0, illumination=0.3, black=200, white=3500,
                                bit_depth=12, shot_noise=20000, read_noise=3.0, dust=5)
image = phasepose.render(target, truth, (856, 1024), camera, seed=1)

# %%
# The detector is built once per target and reused for every image.  The
# position is that of the target point imaged at the image centre,
# ``((W - 1) / 2, (H - 1) / 2)``; ``valid`` says that the code was read and
# passed its integrity checks.

detector = phasepose.Detector(target)
m = detector.measure(image)

print(f"valid: {m.valid}")
print(f"{'':8s}{'true':>14s}{'measured':>14s}{'error':>11s}{'u (k=1)':>10s}")
for name, unit in (("x", "µm"), ("y", "µm"), ("theta", "rad"), ("pixel_size", "µm/px")):
    t, v, u = getattr(truth, name), getattr(m, name), getattr(m.uncertainty, name)
    print(f"{name:8s}{t:14.6f}{v:14.6f}{v - t:11.1e}{u:10.1e}  {unit}")

# %%
# The image, with its centre (the measured point) marked.  Rows of dots are
# missing where a code bit is 0: the run of bits seen tells where on the
# target the image is.

fig, ax = plt.subplots(figsize=(6, 5))
ax.imshow(image, cmap="gray")
h, w = image.shape
ax.plot([(w - 1) / 2], [(h - 1) / 2], "r+", markersize=20, markeredgewidth=2)
ax.set_title(f"x = {m.x:.3f} µm, y = {m.y:.3f} µm, θ = {m.theta:.5f} rad", fontsize=9)
ax.set_xlabel("u (pixels)")
ax.set_ylabel("v (pixels)")
plt.show()
