"""Pictures of campaigns and of single measurements (matplotlib, imported lazily).

* :func:`campaign_figure`: the trajectory (x-y) and x, y, θ against time of
  a campaign table; for a static run, their histograms and Allan deviations.
* :func:`tilt_figure`: the tilt and the rotation vector's components, with
  their uncertainties, against time, of a table measured with a camera
  (its 6-DoF columns, SPEC section 6).
* :func:`inspection_figure`: one frame explained the way the paper's Figures 2
  to 5 explain the method, from :func:`phasepose.explain.explain`.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot,
no global state); :func:`save_figure` writes PNG, SVG or PDF.  Numbers come
from :mod:`phasepose.allan` and :mod:`phasepose.explain`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["campaign_figure", "tilt_figure", "inspection_figure", "save_figure",
           "campaign_series", "tilt_series"]

_LENGTHS = (("m", 1.0), ("mm", 1e-3), ("µm", 1e-6), ("nm", 1e-9), ("pm", 1e-12))
_ANGLES = (("rad", 1.0), ("mrad", 1e-3), ("µrad", 1e-6), ("nrad", 1e-9))
_INVALID = "#d62728"


def _figure(size):
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise ValueError("pictures need matplotlib: pip install 'phasepose[plot]'") from None
    return Figure(figsize=size, layout="constrained")


def save_figure(fig, path, *, dpi: int = 110) -> None:
    """Write a figure; the format follows the extension (.png, .svg, .pdf).

    The picture is drawn in memory and written atomically: a failure (a full
    disk, a folder that cannot be written) is a one-line ValueError and leaves
    no partial file.
    """
    import io
    from pathlib import Path

    from .target import atomic_write

    path = Path(path)
    fmt = path.suffix.lower()
    if fmt not in (".png", ".svg", ".pdf"):
        raise ValueError(f"pictures are written as .png, .svg or .pdf, not {path.name!r}")
    if not path.parent.is_dir():
        raise ValueError(f"cannot write {path}: folder {path.parent} does not exist")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt[1:], dpi=dpi)
    try:
        atomic_write(path, buf.getvalue())
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None


def _display_unit(spread: float, unit: str, ladder) -> tuple[str, float]:
    """A unit of the ladder in which ``spread`` (in ``unit``) reads 0.1 to 1000."""
    base = dict(ladder).get(unit)
    if base is None or not (spread > 0 and math.isfinite(spread)):
        return unit, 1.0
    for name, size in ladder:
        if spread * base / size >= 0.1:
            return name, base / size
    return ladder[-1][0], base / ladder[-1][1]


# -- campaigns -----------------------------------------------------------------
def campaign_series(rows, *, frame_interval: float | None = None) -> dict:
    """The time series of a campaign table, as arrays (NaN where not valid).

    Time is the ``time`` column from the first row on when every row has
    one and it never goes back; otherwise the row number times
    ``frame_interval`` (seconds), or the row number.
    """
    n = len(rows)
    valid = np.array([bool(r["valid"]) for r in rows], dtype=bool)

    def col(name):
        return np.array([r[name] if r["valid"] and r[name] is not None else np.nan
                         for r in rows], dtype=float)

    times = [r["time"] for r in rows]
    if n and frame_interval is None and all(t is not None for t in times) \
            and np.all(np.diff(times) >= 0):
        t, label = np.array(times, float) - times[0], "time (s)"
    elif frame_interval is not None:
        t, label = np.arange(n) * float(frame_interval), "time (s)"
    else:
        t, label = np.arange(n, dtype=float), "frame"
    units = {r["unit"] for r in rows if r["unit"]}
    pixel = [r["pixel_size"] for r in rows if r["valid"] and r["pixel_size"]]
    return {"t": t, "t_label": label, "x": col("x"), "y": col("y"), "theta": col("theta"),
            "valid": valid, "unit": units.pop() if len(units) == 1 else "",
            "pixel_size": float(np.median(pixel)) if pixel else math.nan}


def _is_static(s) -> bool:
    """Static: x and y stay within 10 pixels (a stability study, not a motion)."""
    if not s["valid"].any() or not math.isfinite(s["pixel_size"]):
        return False
    reach = max(np.nanmax(s["x"]) - np.nanmin(s["x"]), np.nanmax(s["y"]) - np.nanmin(s["y"]))
    return bool(reach < 10 * s["pixel_size"])


def _offset_series(values, unit, ladder, *, centre="first"):
    ok = np.isfinite(values)
    if not ok.any():
        return values, 0.0, unit, 1.0
    ref = float(values[ok][0]) if centre == "first" else float(np.mean(values[ok]))
    dev = values - ref
    shown, scale = _display_unit(float(np.nanmax(np.abs(dev))) or 1.0, unit, ladder)
    return dev * scale, ref, shown, scale


def offset_label(name: str, offset: float, unit: str, shown: str, digits: int = 4) -> str:
    """Axis label of a series drawn as ``name - offset``, ``offset`` in ``unit`` and the
    deviations in the unit ``shown``: "x − 4999.998 (µm)", or "x − 4999.998 µm (nm)"
    when the deviations are in another unit than the offset (never the unit twice)."""
    if not offset:
        return f"{name} ({shown})"
    text = f"{abs(offset):.{digits}f}".rstrip("0").rstrip(".")
    sign = "−" if offset > 0 else "+"  # "θ + 0.3", not "θ − -0.3"
    return (f"{name} {sign} {text} ({shown})" if shown == unit
            else f"{name} {sign} {text} {unit} ({shown})")


def _mark_invalid(ax, s):
    bad = ~s["valid"]
    if bad.any():
        ax.plot(s["t"][bad], np.zeros(bad.sum()), "|", color=_INVALID, ms=10,
                transform=ax.get_xaxis_transform(), label=f"{bad.sum()} not valid")
        ax.legend(loc="upper right", fontsize=8)


def campaign_figure(rows, *, static: bool | None = None, frame_interval: float | None = None,
                    title: str | None = None):
    """The pictures of a campaign table.

    Parameters
    ----------
    rows : list of dict
        Rows of a campaign table (:func:`phasepose.tables.read_table`), in order.
    static : bool, optional
        A stability study: add the histograms and the Allan deviations of x,
        y and θ.  Default: static when x and y stay within 10 pixels.
    frame_interval : float, optional
        Seconds between rows, when the table's times are not to be used.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not rows:
        raise ValueError("the table has no rows to draw")
    s = campaign_series(rows, frame_interval=frame_interval)
    if not s["valid"].any():
        raise ValueError("the table has no valid measurement to draw")
    static = _is_static(s) if static is None else bool(static)
    unit = s["unit"]
    x, x0, xu, _ = _offset_series(s["x"], unit, _LENGTHS)
    y, y0, yu, _ = _offset_series(s["y"], unit, _LENGTHS)
    th, th0, thu, _ = _offset_series(s["theta"], "rad", _ANGLES)
    if xu != yu:  # one unit for both position axes
        span = max(np.nanmax(np.abs(s["x"] - x0)), np.nanmax(np.abs(s["y"] - y0)))
        xu, k = _display_unit(span, unit, _LENGTHS)
        x, y = (s["x"] - x0) * k, (s["y"] - y0) * k
        yu = xu
    n_valid = int(s["valid"].sum())
    head = title or "campaign"
    head += f": {len(rows)} frames, {n_valid} valid"
    if static:
        fig = _figure((14, 11))
        axes = fig.subplots(3, 3)
        series_axes = axes[0]
    else:
        fig = _figure((12, 8.5))
        axes = fig.subplots(2, 2)
        series_axes = (axes[0, 1], axes[1, 0], axes[1, 1])
    fig.suptitle(head)

    traj = axes[2, 0] if static else axes[0, 0]
    ok = np.isfinite(x) & np.isfinite(y)
    traj.plot(x[ok], y[ok], "-", color="0.7", lw=0.8, zorder=1)
    sc = traj.scatter(x[ok], y[ok], c=s["t"][ok], s=6, cmap="viridis", zorder=2)
    fig.colorbar(sc, ax=traj, label=s["t_label"], shrink=0.8)
    traj.set_xlabel(offset_label("x", x0, unit, xu))
    traj.set_ylabel(offset_label("y", y0, unit, yu))
    traj.set_aspect("equal", adjustable="datalim")
    traj.invert_yaxis()  # the target's y axis points down, as in its pictures
    traj.set_title("trajectory of the image centre on the target")

    for ax, v, label, name in ((series_axes[0], x, offset_label("x", x0, unit, xu), "x"),
                               (series_axes[1], y, offset_label("y", y0, unit, yu), "y"),
                               (series_axes[2], th, offset_label("θ", th0, "rad", thu, 6), "θ")):
        ax.plot(s["t"], v, ".-", ms=2.5, lw=0.6)
        ax.set_xlabel(s["t_label"])
        ax.set_ylabel(label)
        ax.set_title(f"{name} against {s['t_label'].split(' ')[0]}")
        ax.grid(alpha=0.3)
        _mark_invalid(ax, s)

    if static:
        _static_panels(fig, axes, s, unit)
    return fig


def tilt_series(rows, *, frame_interval: float | None = None) -> dict:
    """The 6-DoF time series of a campaign table measured with a camera, as arrays
    (NaN where not valid): ``tilt``, ``u_tilt``, ``rvec`` and ``u_rvec`` (3, n)
    in rad, ``ambiguous`` (bool), and the time of :func:`campaign_series`.

    Raises
    ------
    ValueError
        If the table has no 6-DoF columns (measured without a camera).
    """
    if not rows or "tilt" not in rows[0]:
        raise ValueError("the table has no 6-DoF columns (tilt, rvec_x, ...): it was measured "
                         "without a camera; measure with --focal-px F to have them")
    s = campaign_series(rows, frame_interval=frame_interval)

    def col(name):
        return np.array([r[name] if r["valid"] and r.get(name) is not None else np.nan
                         for r in rows], dtype=float)

    s.update(tilt=col("tilt"), u_tilt=col("u_tilt"),
             rvec=np.array([col(f"rvec_{a}") for a in "xyz"]),
             u_rvec=np.array([col(f"u_rvec_{a}") for a in "xyz"]),
             ambiguous=np.array([bool(r["valid"] and r.get("ambiguous")) for r in rows]))
    return s


def tilt_figure(rows, *, frame_interval: float | None = None, title: str | None = None):
    """The tilt and the rotation of a table measured with a camera, against time.

    Four panels: the tilt (the angle between the optical axis and the
    target's normal) and the three components of the rotation vector
    ``rvec`` (rad), each with its standard uncertainty shaded (k = 1; too
    thin to see on a clean image) and the frames reported ``ambiguous``
    (whose ``rvec_alt`` may be the true rotation) ringed.

    Parameters
    ----------
    rows : list of dict
        Rows of a campaign table with the 6-DoF columns
        (:func:`phasepose.tables.read_table` of ``measure --focal-px F --csv``).
    frame_interval : float, optional
        Seconds between rows, when the table's times are not to be used.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        If the table has no rows, no 6-DoF columns or no valid 6-DoF measurement.
    """
    if not rows:
        raise ValueError("the table has no rows to draw")
    s = tilt_series(rows, frame_interval=frame_interval)
    if not np.isfinite(s["tilt"]).any():
        raise ValueError("the table has no valid 6-DoF measurement to draw")
    fig = _figure((12, 8.5))
    axes = fig.subplots(2, 2)
    n_valid = int(np.isfinite(s["tilt"]).sum())
    n_amb = int(s["ambiguous"].sum())
    fig.suptitle(f"{title or 'campaign'}: {len(rows)} frames, {n_valid} with a 6-DoF pose"
                 + (f", {n_amb} ambiguous" if n_amb else ""))
    t = s["t"]
    series = [("tilt", s["tilt"], s["u_tilt"])] + [
        (f"rvec {a}", s["rvec"][i], s["u_rvec"][i]) for i, a in enumerate("xyz")]
    for ax, (name, v, u) in zip(axes.ravel(), series, strict=True):
        dev, ref, shown, scale = _offset_series(v, "rad", _ANGLES)
        ax.plot(t, dev, ".-", ms=2.5, lw=0.6)
        band = np.isfinite(dev) & np.isfinite(u)
        if band.any():
            ax.fill_between(t, np.where(band, dev - u * scale, np.nan),
                            np.where(band, dev + u * scale, np.nan), color="C0", alpha=0.25,
                            lw=0, label="± standard uncertainty")
        amb = s["ambiguous"] & np.isfinite(dev)
        if amb.any():
            ax.plot(t[amb], dev[amb], "o", mfc="none", mec="C1", ms=6,
                    label=f"{int(amb.sum())} ambiguous (rvec_alt possible)")
        if name == "tilt":
            ax.set_ylabel(offset_label("tilt", ref, "rad", shown, 6)
                          + (f" [{math.degrees(ref):.3f}°]" if ref else ""))
        else:
            ax.set_ylabel(offset_label(name, ref, "rad", shown, 6))
        ax.set_xlabel(s["t_label"])
        ax.set_title(f"{name} against {s['t_label'].split(' ')[0]}")
        ax.grid(alpha=0.3)
        _mark_invalid(ax, {"t": t, "valid": np.isfinite(v)})
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    return fig


def _static_panels(fig, axes, s, unit):
    from .allan import allan_deviation

    span = max(np.nanstd(s["x"]), np.nanstd(s["y"]))
    lu, lk = _display_unit(3 * span, unit, _LENGTHS)
    au, ak = _display_unit(3 * np.nanstd(s["theta"]), "rad", _ANGLES)
    for ax, v, name, vu, k in ((axes[1, 0], s["x"], "x", lu, lk), (axes[1, 1], s["y"], "y", lu, lk),
                               (axes[1, 2], s["theta"], "θ", au, ak)):
        dev = (v[np.isfinite(v)] - np.nanmean(v)) * k
        ax.hist(dev, bins=max(10, min(60, int(np.sqrt(dev.size)))), color="C0", alpha=0.8)
        ax.set_xlabel(f"{name} − mean ({vu})")
        ax.set_ylabel("frames")
        ax.set_title(f"{name}: σ = {np.std(dev):.3g} {vu}")
        ax.grid(alpha=0.3)

    t = s["t"]
    steps = np.diff(t)
    tau0 = float(np.median(steps)) if steps.size and np.median(steps) > 0 else 1.0
    tau_unit = "s" if s["t_label"].startswith("time") else "frames"
    ax = axes[2, 1]
    for v, name, color in ((s["x"], "x", "C0"), (s["y"], "y", "C1")):
        tau, adev, _ = allan_deviation(v * lk, tau0=tau0)
        if tau.size:
            ax.loglog(tau, adev, "o-", ms=4, color=color, label=name)
            ax.loglog(tau, adev[0] * np.sqrt(tau[0] / tau), ":", color=color, lw=0.8)
    ax.set_xlabel(f"τ ({tau_unit})")
    ax.set_ylabel(f"Allan deviation ({lu})")
    ax.set_title("Allan deviation of x, y (dotted: white noise)")
    ax.grid(alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:  # too few frames give no Allan deviation to show
        ax.legend(fontsize=8)
    ax = axes[2, 2]
    tau, adev, _ = allan_deviation(s["theta"] * ak, tau0=tau0)
    if tau.size:
        ax.loglog(tau, adev, "o-", ms=4, color="C2", label="θ")
        ax.loglog(tau, adev[0] * np.sqrt(tau[0] / tau), ":", color="C2", lw=0.8)
    ax.set_xlabel(f"τ ({tau_unit})")
    ax.set_ylabel(f"Allan deviation ({au})")
    ax.set_title("Allan deviation of θ")
    ax.grid(alpha=0.3, which="both")


# -- one frame explained ---------------------------------------------------------------
def inspection_figure(ex, *, title: str | None = None):
    """One frame explained, panel by panel, as in the paper's Figures 2 to 5.

    (a) the image with the found lattice: always-present dots (yellow),
    always-missing corners (green), coding dots (magenta: bright for a 1,
    dark for a 0), the coding-cell borders (white) and the image centre with
    the target's axes; (b) the spectrum with the two lattice peaks; (c, d)
    the wrapped phase maps of the two lobes; (e) the thumbnail ratio image;
    (f) the 3x3 global cell; (g, h) the bars of every coding line of x and y
    with its decision and confidence.

    Parameters
    ----------
    ex : phasepose.explain.Explanation
    title : str, optional
        Usually the file name.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _figure((19, 9.5))
    axes = fig.subplots(2, 4)
    m = ex.measurement
    if m.valid:
        verdict = (f"valid: x = {m.x:.4f} {m.unit}, y = {m.y:.4f} {m.unit}, "
                   f"θ = {m.theta:.6f} rad, pixel size {m.pixel_size:.5f} {m.unit}/px")
    else:
        verdict = f"not valid: {m.reason}"
    if m.valid and m.tilt is not None:
        verdict += (f", tilt {math.degrees(m.tilt):.3f}°"
                    + (" (ambiguous: rvec_alt possible)" if m.ambiguous else ""))
    fig.suptitle(f"{title + ': ' if title else ''}{verdict}", fontsize=11)
    _image_panel(axes[0, 0], ex)
    _spectrum_panel(axes[0, 1], ex)
    for i in (0, 1):
        _phase_panel(fig, axes[0, 2 + i], ex, i)
    _thumbnail_panel(fig, axes[1, 0], ex)
    _cell_panel(axes[1, 1], ex)
    for j, axis in enumerate(("x", "y")):
        _bars_panel(axes[1, 2 + j], ex, axis)
    return fig


def _empty(ax, text):
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _image_panel(ax, ex):
    from .decoding import lattice_points

    img = ex.image
    h, w = img.shape
    lo, hi = np.percentile(img, (0.5, 99.5))
    ax.imshow(img, cmap="gray", vmin=lo, vmax=hi if hi > lo else lo + 1)
    ax.set_title("(a) image, lattice, coding cells, centre")
    cu, cv = (w - 1) / 2, (h - 1) / 2
    if ex.planes is not None and ex.cell is not None and ex.thumbnails is not None:
        p1, p2 = ex.planes
        sync = ex.cell
        shift = 0.0 if ex.polarity > 0 else 0.5
        k1, k2 = np.meshgrid(ex.thumbnails.k1, ex.thumbnails.k2, indexing="ij")
        du, dv = lattice_points(p1, p2, k1 + shift, k2 + shift)
        u, v = du + cu, dv + cv
        a, b = sync.site(0, k1), sync.site(1, k2)
        inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        size = max(4.0, (p1.period / 3) ** 2)
        bits = _line_bits(ex)
        present = inside & np.isin(a * 3 + b, (2, 6, 8))
        corner = inside & (a == 0) & (b == 0)
        ax.scatter(u[present], v[present], s=size, c="gold", lw=0, label="always present")
        ax.scatter(u[corner], v[corner], s=size, c="lime", lw=0, label="always missing")
        for plane, sites in ((0, (3, 5)), (1, (1, 7))):  # (1,0),(1,2) and (0,1),(2,1)
            sel = inside & np.isin(a * 3 + b, sites)
            k = (k1 if plane == 0 else k2)[sel]
            site = (a if plane == 0 else b)[sel]
            g = (sync.sign[plane] * (k - sync.corner[plane]) - site) // 3
            val = np.array([bits[plane].get(int(gi), -1) for gi in g])
            for bit, color, label in ((1, "magenta", "coding dot, bit 1"),
                                      (0, "#7a1fa2", "coding dot, bit 0")):
                pick = val == bit
                ax.scatter(u[sel][pick], v[sel][pick], s=size, c=color, lw=0,
                           label=label if plane == 0 else None)
        uu, vv = np.meshgrid(np.arange(0, w, 2.0), np.arange(0, h, 2.0))
        for i, pl in enumerate(ex.planes):
            t = pl(uu - cu, vv - cv) / (2 * np.pi) - shift
            ks = np.arange(math.floor(np.nanmin(t)), math.ceil(np.nanmax(t)) + 2)
            levels = [k - 0.5 for k in ks if {int(sync.site(i, k)), int(sync.site(i, k - 1))}
                      == {0, 2}]
            if levels:
                ax.contour(uu, vv, t, levels=sorted(levels), colors="white", linewidths=0.7,
                           linestyles="solid")
        _target_axes(ax, ex, cu, cv)
        if ex.perspective is not None:
            _perspective_overlay(ax, ex.perspective, size)
        # Below the picture, not on it: the legend must not hide the dots it explains.
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=7,
                  markerscale=2, frameon=False)
    ax.plot([cu], [cv], "+", color="red", ms=14, mew=2)
    if _crop(ax, ex):
        ax.set_title("(a) image (central part): lattice, coding cells, centre")
    if ex.perspective is not None:
        ax.set_title(ax.get_title() + "\ncyan rings: the dots through the fitted pose",
                     fontsize=10)


def _perspective_overlay(ax, pl, size):
    """The target's dots imaged through the measured pose (explain.PerspectiveLattice)."""
    ax.scatter(pl.u[pl.present], pl.v[pl.present], s=3 * size, facecolors="none",
               edgecolors="cyan", lw=0.6, label="dots through the fitted homography")


def _target_axes(ax, ex, cu, cv):
    sync = ex.cell
    for name, i, color in (("x", ex.x_plane, "red"), ("y", ex.y_plane, "deepskyblue")):
        g = sync.sign[i] * ex.planes[i].mean_gradient()
        d = g / np.linalg.norm(g) * 4 * ex.planes[i].period
        ax.annotate("", xy=(cu + d[0], cv + d[1]), xytext=(cu, cv),
                    arrowprops=dict(arrowstyle="-|>", color=color, lw=2.5))
        ax.text(cu + 1.2 * d[0], cv + 1.2 * d[1], name, color=color, fontsize=12,
                fontweight="bold", ha="center", va="center")


def _line_bits(ex):
    """For each plane: coding-line group -> decided bit."""
    out = ({}, {})
    if ex.lines is None:
        return out
    for i, ln in enumerate(ex.lines):
        out[i].update({int(g): int(b) if abs(llr) > 0 else -1
                       for g, b, llr in zip(ln.groups, ln.bits, ln.llr, strict=True)})
    return out


def _spectrum_panel(ax, ex):
    ax.set_title("(b) spectrum |FFT| and the two lattice peaks")
    if ex.spectrum is None:
        _empty(ax, "image too small")
        return
    h, w = ex.image.shape
    half = np.abs(ex.spectrum)
    # The other half of the spectrum of a real image is the mirror image of this one.
    full = np.zeros((h, w))
    nu = half.shape[1]
    full[:, :nu] = half
    cols = np.arange(nu, w)
    full[:, nu:] = half[(-np.arange(h)) % h][:, w - cols]
    full = np.fft.fftshift(full)
    fu = np.fft.fftshift(np.fft.fftfreq(w))
    fv = np.fft.fftshift(np.fft.fftfreq(h))
    reach = 0.5
    if ex.peaks is not None:
        reach = min(0.5, 1.6 * max(np.hypot(*ex.peaks.f1), np.hypot(*ex.peaks.f2)))
    iu = np.abs(fu) <= reach
    iv = np.abs(fv) <= reach
    shown = np.log10(full[np.ix_(iv, iu)] + 1e-9 * full.max() + 1e-30)
    ax.imshow(shown, extent=(fu[iu][0], fu[iu][-1], fv[iv][-1], fv[iv][0]), cmap="magma",
              vmin=np.percentile(shown, 50), vmax=shown.max(), aspect="equal")
    ax.set_xlabel("fu (cycles/pixel)")
    ax.set_ylabel("fv (cycles/pixel)")
    if ex.peaks is not None:
        for name, f in (("f1", ex.peaks.f1), ("f2", ex.peaks.f2)):
            for sgn in (1, -1):
                ax.plot(sgn * f[0], sgn * f[1], "o", mfc="none", mec="cyan", ms=14, mew=1.5)
            ax.annotate(name, (f[0], f[1]), xytext=(8, 8), textcoords="offset points",
                        color="cyan", fontsize=11, fontweight="bold")


def _phase_panel(fig, ax, ex, i):
    name = ("x" if i == ex.x_plane else "y") if ex.cell is not None else f"axis {i + 1}"
    ax.set_title(f"({'cd'[i]}) wrapped phase of lobe f{i + 1} (counts target {name})")
    if ex.lobes is None:
        _empty(ax, "no lattice found")
        return
    im = ax.imshow(ex.wrapped_phase(i), cmap="twilight", vmin=-np.pi, vmax=np.pi,
                   interpolation="nearest")
    _crop(ax, ex)
    if ex.planes is not None:
        pl = ex.planes[i]
        ax.set_xlabel(f"fitted phase plane: period {pl.period:.3f} px, residual rms "
                      f"{pl.rms:.3f} rad")
    fig.colorbar(im, ax=ax, shrink=0.7, label="phase (rad)")


def _crop(ax, ex):
    """Show at most about 24 periods around the centre, so that dots stay visible."""
    h, w = ex.image.shape
    half_w, half_h = w / 2, h / 2
    if ex.planes is not None:
        reach = 12 * max(pl.period for pl in ex.planes)
        half_w, half_h = min(half_w, reach), min(half_h, reach)
    cu, cv = (w - 1) / 2, (h - 1) / 2
    ax.set_xlim(cu - half_w, cu + half_w)
    ax.set_ylim(cv + half_h, cv - half_h)
    return half_w < w / 2 or half_h < h / 2


def _thumbnail_panel(fig, ax, ex):
    ax.set_title("(e) thumbnail: dot over background ratio")
    th = ex.thumbnails
    if th is None:
        _empty(ax, "no phase planes")
        return
    r, label = th.ratio, "T_f / T_b"
    seen = th.n_fg > 0
    if np.isfinite(th.mean_fg).any() and not np.isfinite(r[seen]).mean() >= 0.5:
        # A black background (an exact rendered image): most ratios are infinite
        # (a tilted view's antialiased edges leave a few finite and huge).
        r, label = th.mean_fg, "T_f (the background is 0)"
    finite = r[np.isfinite(r)]
    if finite.size == 0:
        _empty(ax, "no dot in view")
        return
    lo, hi = np.percentile(finite, (2, 98))
    im = ax.imshow(r, cmap="viridis", vmin=lo, vmax=hi if hi > lo else lo + 1,
                   extent=(th.k2[0] - 0.5, th.k2[-1] + 0.5, th.k1[-1] + 0.5, th.k1[0] - 0.5),
                   interpolation="nearest")
    ax.set_xlabel("k2 (phase constant of lobe f2)")
    ax.set_ylabel("k1 (phase constant of lobe f1)")
    fig.colorbar(im, ax=ax, shrink=0.7, label=label)


def _cell_panel(ax, ex):
    ax.set_title("(f) global cell (thumbnails modulo 3)")
    sync = ex.cell
    if sync is None:
        _empty(ax, "no global cell")
        return
    ax.imshow(sync.cell, cmap="viridis", interpolation="nearest")
    top = np.nanmax(sync.cell)
    for u in range(3):
        for v in range(3):
            val = sync.cell[u, v]
            ax.text(v, u, f"{val:.0f}", ha="center", va="center", fontsize=12,
                    color="black" if val > 0.5 * top else "white")
    u0, v0 = sync.corner[0] % 3, sync.corner[1] % 3
    ax.add_patch(_rectangle((v0 - 0.5, u0 - 0.5), 1, 1, edgecolor="red", lw=3))
    ax.set_xticks(range(3))
    ax.set_yticks(range(3))
    ax.set_xlabel("k2 mod 3")
    ax.set_ylabel("k1 mod 3")
    ax.text(0.5, -0.22, f"red: always-missing corner · score {sync.score:.2f}, "
            f"margin {sync.margin:.2f}", transform=ax.transAxes, ha="center", fontsize=9)


def _rectangle(xy, w, h, **kw):
    from matplotlib.patches import Rectangle

    return Rectangle(xy, w, h, fill=False, **kw)


def _bars_panel(ax, ex, axis):
    ax.set_title(f"({'gh'[axis == 'y']}) coding lines of {axis}: bit, |LLR| (nats), "
                 "✗ = disagrees with the code", fontsize=10)
    if ex.lines is None or ex.cell_references is None:
        _empty(ax, "no coding lines")
        return
    plane = ex.x_plane if axis == "x" else ex.y_plane
    ln = ex.lines[plane]
    code = next((c for c in ex.measurement.bits if c.axis == axis), None)
    n = ln.groups.size
    if n == 0:
        _empty(ax, "no coding line in view")
        return
    fg, coding, bg = _line_levels(ex, plane, ln)
    y = np.arange(n)
    hgt = 0.27
    ax.barh(y - hgt, fg, height=hgt, color="gold", label="always present (reference)")
    ax.barh(y, coding, height=hgt, color="magenta", label="coding dots")
    ax.barh(y + hgt, bg, height=hgt, color="limegreen", label="always missing (reference)")
    right = np.nanmax(np.concatenate([fg, bg, coding]))
    left = min(0.0, np.nanmin(np.concatenate([fg, bg, coding])))
    wrong = _disagreements(ex, axis, ln)
    for j in range(n):
        decided = abs(ln.llr[j]) > 0
        text = f"{ln.bits[j] if decided else '?'}  {abs(ln.llr[j]):.1f}"
        bad = wrong is not None and wrong[j]
        ax.text(right * 1.03, j, text + ("  ✗" if bad else ""), va="center", fontsize=8,
                color=_INVALID if bad else "black", family="monospace")
    ax.set_xlim(left, right * 1.35 if right > 0 else 1)
    ax.set_ylim(n - 0.5, -0.5)
    labels = _line_labels(ex, axis, ln)
    ax.set_yticks(y)
    ax.set_yticklabels(labels, fontsize=7)
    ax.set_ylabel("code index of the line" if code is not None and code.start is not None
                  else "coding-line group")
    ax.set_xlabel("mean grey level")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=7,
              frameon=False)


def _line_levels(ex, plane, ln):
    """Mean grey level, per coding line, of its always-present dots, of its
    coding dots (those coding for this axis only) and of its always-missing
    corners: the bars of the paper's Fig. 5."""
    refs = ex.cell_references
    site_fg, count = refs["fg"], refs["cnt"]  # [m1, m2, a, b]
    g_min = refs["g_min"][plane]
    coding_sites = ((1, 0), (1, 2)) if plane == 0 else ((0, 1), (2, 1))

    def mean(values, weights):
        ok = np.isfinite(values) & (weights > 0)
        return float(np.sum(values[ok] * weights[ok]) / np.sum(weights[ok])) if ok.any() \
            else np.nan

    out = np.full((3, ln.groups.size), np.nan)
    for j, g in enumerate(ln.groups):
        m = int(g - g_min)
        v, c = (site_fg[m], count[m]) if plane == 0 else (site_fg[:, m], count[:, m])
        out[0, j] = mean(np.stack([v[:, a, b] for a, b in ((0, 2), (2, 0), (2, 2))]),
                         np.stack([c[:, a, b] for a, b in ((0, 2), (2, 0), (2, 2))]))
        out[1, j] = mean(np.stack([v[:, a, b] for a, b in coding_sites]),
                         np.stack([c[:, a, b] for a, b in coding_sites]))
        out[2, j] = mean(v[:, 0, 0], c[:, 0, 0])
    return out * ex.polarity  # thumbnails negate the image for dark dots


def _disagreements(ex, axis, ln):
    """Per coding line: True where its bit disagrees with the code at the decoded place."""
    from .sequence import code_bits

    code = next((c for c in ex.measurement.bits if c.axis == axis), None)
    if code is None or code.start is None or not ln.groups.size:
        return None
    bits = code_bits(ex.depth)
    idx = code.start + (ln.groups - ln.groups[0])
    ok = (idx >= 0) & (idx < bits.size)
    out = np.zeros(ln.groups.size, dtype=bool)
    decided = np.abs(ln.llr) > 0
    out[ok] = decided[ok] & (ln.bits[ok] != bits[idx[ok]])
    return out


def _line_labels(ex, axis, ln):
    code = next((c for c in ex.measurement.bits if c.axis == axis), None)
    if code is None or code.start is None:
        return [str(int(g)) for g in ln.groups]
    return [str(int(code.start + g - ln.groups[0])) for g in ln.groups]
