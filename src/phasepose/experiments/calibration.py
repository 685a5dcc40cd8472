"""Calibration of the decision margin: does a log-odds of ``m`` mean odds of ``e^m : 1``?

For every axis of every image of the occlusion, defocus and noise-light
experiments, the decoder reports the best place of the run in the code and
its margin (:func:`phasepose.sequence.locate_run`; the detector's
``0.5 * CodeMatch.margin``), valid or not.  Whether that place was right is
read from a reference image of the same pose (the experiment's first,
undegraded image: no occlusion, no blur, or the noise-free render), whose
run covers the same lines and decodes right.

If the margin is a log-odds, the best place is wrong with probability
``1 / (1 + e^m)``.  :func:`margin_table` bins the axes by margin and sets the
observed rate of wrong best places beside that claim at the bin's lower edge;
the margin is calibrated when no bin's observed rate is above it, from 1 nat
up (:data:`FROM`).  Below 1 nat the claim is not one: it is the odds of the
best place against the second, and with several places near a tie the best
is wrong more often than half the time.

From the shell, on the output folders of ``phasepose experiment``::

    python -m phasepose.experiments.calibration runs/paper runs/real-sampling \\
        --plot docs/images/robustness-calibration.png
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["EDGES", "FROM", "placements", "directions", "threshold_table", "margin_table",
           "is_calibrated", "claimed_rate", "chance_of_so_few", "read_placements",
           "read_directions", "main"]

#: Lower edges (nats) of the margin bins; the last bin is open.
EDGES = (0.0, 1.0, 2.0, 4.0, 6.0, 9.0, 12.0, 16.0, 24.0, 48.0)
#: Least margin (nats) of the bins held to their claim.
FROM = 1.0


def claimed_rate(margin: float) -> float:
    """Chance that the best place is wrong, if ``margin`` is its log-odds."""
    if margin > 0:  # the same, without overflow for large margins
        return math.exp(-margin) / (1.0 + math.exp(-margin))
    return 1.0 / (1.0 + math.exp(margin))


def placements(rows, experiment: str) -> list[tuple[float, bool]]:
    """``(margin, wrong)`` of the best place of every axis of every image.

    ``rows`` are the rows of one experiment's CSV (:func:`.runner.read_rows`).
    Axes without a margin (fewer decided lines than the code depth, or no
    run), and images whose run spans other lines than the reference's, are
    left out.  The reference image itself is left out too.
    """
    if experiment == "noise-light":
        return _noise_light(rows)
    first = {"occlusion": lambda r: r["step"] == 0,
             "defocus": lambda r: r["psf"] == "gauss" and r["blur_periods"] == 0}
    if experiment not in first:
        raise ValueError(f"no margin calibration for the {experiment!r} experiment")
    refs = {r["trial"]: r for r in rows if first[experiment](r) and r["right"]}
    out = []
    for r in rows:
        ref = refs.get(r["trial"])
        if ref is None or r is ref:
            continue
        for axis in ("x", "y"):
            m, start = r[f"margin_{axis}"], r[f"start_{axis}"]
            if m is None or not math.isfinite(m) or start is None or start < 0:
                continue
            if r[f"span_{axis}"] != ref[f"span_{axis}"]:
                continue
            out.append((float(m), start != ref[f"start_{axis}"]))
    return out


def directions(rows) -> list[tuple[float, bool]]:
    """``(log-odds, wrong)`` of every image of an occlusion run whose global cell
    left an axis's direction to the code (``direction_odds``, protocol 3 of the
    experiment): whether the direction the code favoured was not the pose's."""
    out = []
    for r in rows:
        odds, right = r.get("direction_odds"), r.get("direction_right")
        if isinstance(odds, (int, float)) and math.isfinite(odds) and right in (0, 1):
            out.append((float(odds), right == 0))
    return out


def _noise_light(rows) -> list[tuple[float, bool]]:
    seen = {}
    for r in rows:
        key = (r["trial"], r["step"], r["axis"])
        if not r["axis"] or key in seen:
            continue
        m, start, ref = r["margin"], r["start"], r["ref_start"]
        if m is None or not math.isfinite(m) or start is None or start < 0 or ref is None \
                or ref < 0:
            continue
        seen[key] = (float(m), start != ref)
    return list(seen.values())


def margin_table(samples, edges=EDGES) -> list[dict]:
    """Per margin bin: axes, wrong best places, the observed and the claimed rate.

    ``claimed`` is :func:`claimed_rate` at the bin's lower edge, the largest
    rate the margin allows for any axis of the bin.
    """
    table = []
    for k, lo in enumerate(edges):
        hi = edges[k + 1] if k + 1 < len(edges) else math.inf
        sel = [w for m, w in samples if lo <= m < hi]
        wrong = sum(sel)
        table.append({"lo": lo, "hi": hi, "axes": len(sel), "wrong": wrong,
                      "rate": wrong / len(sel) if sel else math.nan,
                      "claimed": claimed_rate(lo),
                      "chance": chance_of_so_few(wrong, len(sel), claimed_rate(lo))})
    return table


def chance_of_so_few(wrong: int, axes: int, rate: float) -> float:
    """Chance of at most ``wrong`` wrong places among ``axes`` if each were wrong
    with probability ``rate`` (the binomial distribution): how well a bin's
    count agrees with its claim.  Near 0, the margin is under-confident there:
    its odds are much better than it says."""
    from scipy.stats import binom

    return float(binom.cdf(wrong, axes, rate)) if axes else math.nan


def is_calibrated(table, least: float = FROM) -> bool:
    """True when no bin with data from ``least`` nats up has more wrong best
    places than its margin claims."""
    return all(b["axes"] == 0 or b["lo"] < least or b["rate"] <= b["claimed"] for b in table)


def threshold_table(rows, thresholds=(4.0, 6.0, 9.0, 12.0, 16.0, 24.0), *,
                    fraction: float | None = None) -> list[dict]:
    """What another ``min_margin`` would do to an occlusion run, read from its rows.

    An image is taken as valid at threshold ``t`` when it was valid, or when
    it was refused only for margins (``code position not conclusive``) and
    both its margins reach ``t``; below the default (12 nats) that needs
    nothing else, above it a valid image with a margin under ``t`` is
    refused.  Returns, per threshold, the images valid, right and wrong,
    and the per-axis wrong rate the margin allows at most (``e^-t``).  With
    ``fraction``, only the images of that requested occlusion are counted.
    """
    refs = {r["trial"]: r for r in rows if r["step"] == 0 and r["right"]}
    if fraction is not None:
        rows = [r for r in rows if r["fraction_requested"] == fraction]
    out = []
    for t in thresholds:
        valid = right = wrong = unknown = 0
        for r in rows:
            ref = refs.get(r["trial"])
            margins = [r[f"margin_{a}"] for a in ("x", "y")]
            if any(m is None or not math.isfinite(m) for m in margins):
                continue
            only_margin = not r["valid"] and all(
                "not conclusive" in part for part in (r["reason"] or "").split(";"))
            if not (r["valid"] or only_margin) or min(margins) < t:
                continue
            if not r["valid"] and (ref is None or any(
                    r[f"span_{a}"] != ref[f"span_{a}"] for a in ("x", "y"))):
                unknown += 1  # no reference run over the same lines: cannot tell
                continue
            valid += 1
            ok = r["right"] if r["valid"] else all(
                r[f"start_{a}"] == ref[f"start_{a}"] for a in ("x", "y"))
            right += bool(ok)
            wrong += not ok
        out.append({"min_margin": t, "valid": valid, "right": right, "wrong": wrong,
                     "unknown": unknown, "images": len(rows), "axis_risk": math.exp(-t)})
    return out


def _poisson_binomial_at_most(k: int, margins) -> float:
    """Chance of at most ``k`` wrong places when the axis of margin ``m`` is wrong
    with probability :func:`claimed_rate` ``(m)``, each on its own (exact, by
    convolution of the counts up to ``k``)."""
    dist = [1.0] + [0.0] * k
    for m in margins:
        p = claimed_rate(m)
        dist = [dist[0] * (1 - p)] + [dist[j] * (1 - p) + dist[j - 1] * p
                                      for j in range(1, k + 1)]
    return sum(dist)


def read_directions(folder) -> list[tuple[float, bool]]:
    """:func:`directions` of the occlusion run of an output folder (none if absent)."""
    from .runner import read_rows

    path = Path(folder) / "occlusion.csv"
    return directions(read_rows(path)) if path.exists() else []


def read_placements(folder) -> dict[str, list[tuple[float, bool]]]:
    """The placements of every experiment found in an output folder, by name."""
    from .runner import read_rows

    out = {}
    for name in ("occlusion", "defocus", "noise-light"):
        path = Path(folder) / f"{name}.csv"
        if path.exists():
            out[name] = placements(read_rows(path), name)
    return out


def markdown(table) -> str:
    """The table as markdown."""
    lines = ["| margin (nats) | axes | wrong best place | observed rate | claimed at most "
             "| chance of so few wrong at the claim |",
             "|---|---|---|---|---|---|"]
    for b in table:
        hi = "inf" if math.isinf(b["hi"]) else f"{b['hi']:g}"
        rate = "-" if not b["axes"] else f"{b['rate']:.2g}"
        chance = "-" if not b["axes"] else f"{b['chance']:.2g}"
        lines.append(f"| {b['lo']:g} - {hi} | {b['axes']} | {b['wrong']} | {rate} | "
                     f"{b['claimed']:.2g} | {chance} |")
    return "\n".join(lines)


def plot(table, path, *, title: str = "") -> None:
    """Observed against claimed rate of wrong best places, per margin bin (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    grid = [i * 0.25 for i in range(0, 4 * 48 + 1)]
    ax.semilogy(grid, [claimed_rate(m) for m in grid], color="0.4",
                label="claimed: 1 / (1 + e^margin)")
    for b in table:
        if not b["axes"]:
            continue
        hi = min(b["hi"], 60.0)
        # A bin with no wrong place: the rule of three's 95 % upper bound.
        if b["wrong"]:
            ax.hlines(b["rate"], b["lo"], hi, color="C3", lw=2.5)
        else:
            ax.hlines(3.0 / b["axes"], b["lo"], hi, color="C0", lw=1.5, ls="--")
        ax.annotate(f"{b['wrong']}/{b['axes']}", ((b["lo"] + hi) / 2,
                    b["rate"] if b["wrong"] else 3.0 / b["axes"]),
                    textcoords="offset points", xytext=(0, 4), ha="center", fontsize=7)
    ax.axvline(12.0, color="k", lw=0.8, ls=":")
    ax.text(12.2, 0.5, "decision rule: 12 nats", fontsize=7, va="top")
    ax.plot([], [], color="C3", lw=2.5, label="observed rate (wrong / axes)")
    ax.plot([], [], color="C0", lw=1.5, ls="--", label="no wrong place: 95 % bound 3 / axes")
    ax.set_xlabel("margin of the best place over the second (nats)")
    ax.set_ylabel("rate of wrong best places")
    ax.set_ylim(1e-7, 1.0)
    ax.set_xlim(0, 60)
    ax.legend(fontsize=7, loc="lower left")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m phasepose.experiments.calibration",
                                description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+", help="output folders of phasepose experiment")
    p.add_argument("--plot", help="write the plot here (PNG)")
    args = p.parse_args(argv)
    samples = []
    for folder in args.folders:
        for name, s in read_placements(folder).items():
            print(f"{folder}: {name}: {len(s)} axes, {sum(w for _, w in s)} wrong best places")
            samples += s
    table = margin_table(samples)
    print(markdown(table))
    print("calibrated" if is_calibrated(table) else "NOT calibrated")
    above = [w for m, w in samples if m >= FROM]
    if above:
        # Clopper-Pearson's 95 % upper bound on the rate from 1 nat up.
        from scipy.stats import beta

        k = sum(above)
        bound = float(beta.ppf(0.95, k + 1, len(above) - k))
        expected = sum(claimed_rate(m) for m, _ in samples if m >= FROM)
        print(f"from {FROM:g} nat up: {k} wrong of {len(above)} axes, rate at most "
              f"{bound:.2g} (95 %); the margins, each taken at its word, claim "
              f"{expected:.1f} wrong (chance of {k} or fewer: "
              f"{_poisson_binomial_at_most(k, [m for m, _ in samples if m >= FROM]):.2g})")
    turns = [s for folder in args.folders for s in read_directions(folder)]
    if turns:
        print(f"\ndirections left to the code by the global cell: {len(turns)} images")
        dtable = margin_table(turns)
        print(markdown(dtable).replace("| margin (nats) | axes | wrong best place",
                                       "| log-odds (nats) | images | wrong direction"))
        print("calibrated" if is_calibrated(dtable) else "NOT calibrated")
        table = table + [b for b in dtable if b["axes"]]
    if args.plot:
        plot(margin_table(samples), args.plot, title=f"{len(samples)} axes of "
             f"{', '.join(Path(f).name for f in args.folders)}")
    return 0 if is_calibrated(table) else 1


if __name__ == "__main__":
    raise SystemExit(main())
