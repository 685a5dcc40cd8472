"""The Allan deviation of a measured quantity, the stability curve of metrology.

For samples ``y_0, y_1, ...`` of a quantity (a position, an angle) taken every
``tau0``, the overlapping Allan deviation at ``tau = m tau0`` is

    sigma(tau)^2 = 1 / (2 (N - 2m + 1)) sum_k (ybar_{k+m} - ybar_k)^2,

``ybar_k`` the mean of the ``m`` samples from ``k`` on: half the mean square
change between neighbouring averages of duration ``tau``.  White noise falls
as ``tau^-1/2``, a linear drift ``d`` per second rises as ``d tau / sqrt 2``;
the minimum is the best resolution averaging can give.

References
----------
D. W. Allan, "Statistics of atomic frequency standards", Proc. IEEE 54 (1966)
221-230, doi:10.1109/PROC.1966.4634.  W. J. Riley, "Handbook of frequency
stability analysis", NIST Special Publication 1065 (2008), eq. (7) and
Section 5.2 (the overlapping estimator).
"""

from __future__ import annotations

import numpy as np

__all__ = ["allan_deviation", "octave_factors"]


def octave_factors(n: int) -> np.ndarray:
    """The octave averaging factors for a series of ``n`` samples.

    Parameters
    ----------
    n : int
        Number of samples.

    Returns
    -------
    ndarray of int
        ``m = 1, 2, 4, ...`` up to the largest with ``2 m <= n - 1``; empty
        for fewer than 3 samples.

    Examples
    --------
    >>> octave_factors(100)
    array([ 1,  2,  4,  8, 16, 32])
    """
    if n < 3:
        return np.zeros(0, dtype=int)
    top = int(np.floor(np.log2((n - 1) / 2)))
    return 2 ** np.arange(top + 1)


def allan_deviation(values, *, tau0: float = 1.0, factors=None):
    """Overlapping Allan deviation of evenly spaced samples, gaps allowed.

    Parameters
    ----------
    values : array_like (N,)
        The samples, in time order, every ``tau0``; NaN marks a missing
        sample (a frame that was not valid): an average over a window that
        holds one is left out.
    tau0 : float
        Sampling interval (e.g. seconds).
    factors : array_like of int, optional
        The averaging factors ``m``; default :func:`octave_factors`.

    Returns
    -------
    tau : ndarray
        ``m tau0``, for the factors that had at least one pair of averages.
    adev : ndarray
        The Allan deviation, in the unit of ``values``.
    pairs : ndarray of int
        How many differences of averages went into each value (its
        relative uncertainty is roughly ``1 / sqrt(pairs / m)``).

    Raises
    ------
    ValueError
        If ``values`` is not 1-D, ``tau0`` not positive, or a factor not a
        positive integer.

    References
    ----------
    W. J. Riley, "Handbook of frequency stability analysis", NIST Special
    Publication 1065 (2008), eq. (7).

    Examples
    --------
    White noise of standard deviation 1 gives about ``tau ** -1/2``:

    >>> rng = np.random.default_rng(0)
    >>> tau, adev, pairs = allan_deviation(rng.normal(0.0, 1.0, 1000), tau0=0.1)
    >>> tau[:4], adev[:4].round(2), pairs[:4]
    (array([0.1, 0.2, 0.4, 0.8]), array([0.97, 0.69, 0.49, 0.36]), array([999, 997, 993, 985]))

    A linear drift ``d`` per unit of time rises as ``d tau / sqrt 2``:

    >>> tau, adev, _ = allan_deviation(0.01 * np.arange(100.0))
    >>> np.allclose(adev, 0.01 * tau / np.sqrt(2))
    True
    """
    y = np.asarray(values, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError(f"values must be a 1-D series, got shape {y.shape}")
    if not (np.isfinite(tau0) and tau0 > 0):
        raise ValueError(f"tau0 must be a positive number, got {tau0!r}")
    ok = np.isfinite(y)
    n = y.size
    m_all = octave_factors(n) if factors is None else np.asarray(factors, dtype=int)
    if np.any(m_all < 1):
        raise ValueError("averaging factors must be positive integers")
    # Cumulative sums about the mean keep the differences of sums exact
    # enough for a stable quantity far from zero (x = 34 mm, noise 1 nm).
    centre = float(np.mean(y[ok])) if ok.any() else 0.0
    s = np.concatenate([[0.0], np.cumsum(np.where(ok, y - centre, 0.0))])
    c = np.concatenate([[0], np.cumsum(ok)])
    taus, devs, counts = [], [], []
    for m in m_all:
        if 2 * m > n:
            continue
        k = np.arange(n - 2 * m + 1)
        full = (c[k + 2 * m] - c[k]) == 2 * m
        if not full.any():
            continue
        k = k[full]
        d = (s[k + 2 * m] - 2 * s[k + m] + s[k]) / m
        taus.append(m * tau0)
        devs.append(np.sqrt(0.5 * np.mean(d * d)))
        counts.append(k.size)
    return np.array(taus), np.array(devs), np.array(counts, dtype=int)
