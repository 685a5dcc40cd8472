"""Occlusion runs side by side: success per covered fraction, one curve per run.

From the shell, with ``LABEL=CSV`` pairs (the trials all runs share are used
when ``--common`` is given, so that runs of other lengths compare the same
images)::

    python -m phasepose.experiments.compare docs/images/robustness-occlusion-scenes.png \\
        "paper, before=runs/before/occlusion.csv" "paper, after=runs/after/occlusion.csv"
"""

from __future__ import annotations

__all__ = ["success_by_level", "main"]


def success_by_level(rows, trials=None) -> dict[float, tuple[int, int, int]]:
    """``{requested fraction: (trials, right, wrong valid)}`` (only ``trials`` if given)."""
    out: dict[float, list[int]] = {}
    for r in rows:
        if trials is not None and r["trial"] not in trials:
            continue
        n = out.setdefault(r["fraction_requested"], [0, 0, 0])
        n[0] += 1
        n[1] += bool(r["right"])
        n[2] += bool(r["wrong_valid"])
    return {k: tuple(v) for k, v in sorted(out.items())}


def main(argv=None) -> int:
    import argparse

    from .runner import read_rows

    p = argparse.ArgumentParser(prog="python -m phasepose.experiments.compare",
                                description=__doc__.split("\n")[0])
    p.add_argument("output", help="PNG")
    p.add_argument("runs", nargs="+", help="LABEL=path/to/occlusion.csv")
    p.add_argument("--common", action="store_true", help="only the trials all runs have")
    args = p.parse_args(argv)
    runs = []
    for item in args.runs:
        label, _, path = item.rpartition("=")
        if not label:
            raise SystemExit(f"expected LABEL=CSV, got {item!r}")
        runs.append((label, read_rows(path)))
    trials = None
    if args.common:
        sets = [{r["trial"] for r in rows} for _, rows in runs]
        trials = set.intersection(*sets)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for k, (label, rows) in enumerate(runs):
        levels = success_by_level(rows, trials)
        xs = [100 * f for f in levels]
        ys = [100 * r / n for n, r, _ in levels.values()]
        wrong = sum(w for _, _, w in levels.values())
        n = max(t for t, _, _ in levels.values())
        style = "-" if "after" in label else "--"
        ax.plot(xs, ys, style, marker="o", ms=3, color=f"C{k // 2}" if len(runs) > 2 else f"C{k}",
                label=f"{label} ({n} trials, {wrong} wrong valid)")
        print(label, " ".join(f"{100 * f:.0f}%:{r}/{t}" for f, (t, r, _) in levels.items()),
              f"wrong valid {wrong}")
    for x, y, text in ((40, 100, "target 100 %"), (60, 90, ">= 90 %"), (70, 60, ">= 60 %")):
        ax.plot([x], [y], "k^", ms=7)
        ax.annotate(text, (x, y), textcoords="offset points", xytext=(4, -12), fontsize=7)
    ax.set_xlabel("requested occlusion (%)")
    ax.set_ylabel("valid and right (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(args.output, dpi=120)
    plt.close(fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
