"""The report's charts (matplotlib, Agg: no display): the null distribution with the observed
agreement marked, and the candidates' scores side by side. Each returns PNG bytes."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import numpy as np

from meshmark.core.statistics import NullDistribution

INK = "#1f2933"
MATCH_COLOUR = "#1b7f4c"
OTHER_COLOUR = "#9aa5b1"
NULL_COLOUR = "#52606d"
THRESHOLD_COLOUR = "#c05621"


def _figure(width_in: float, height_in: float):
    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure  # a Figure without pyplot: no global state, no display

    fig = Figure(figsize=(width_in, height_in), dpi=110)
    return fig, fig.add_subplot(1, 1, 1)


def _png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    out = io.BytesIO()
    fig.savefig(out, format="png", bbox_inches="tight", metadata={"Software": None})
    return out.getvalue()


def null_plot(null: NullDistribution, threshold: float, *, matched: bool) -> bytes:
    """The weighted agreement an innocent model gives (its exact distribution, log scale), the
    agreement observed, and the least agreement the match threshold asks for (corrected for
    the candidates tried)."""
    fig, ax = _figure(6.4, 2.7)
    total = max(int(null.weights.sum()), 1)
    a = np.arange(len(null.pmf)) / total  # as a fraction of the most agreement possible
    with np.errstate(divide="ignore"):
        log_pmf = np.log10(np.maximum(null.pmf, 1e-300))
    keep = null.pmf > 0
    ax.fill_between(
        a[keep],
        log_pmf[keep],
        -300,
        step="mid",
        color=NULL_COLOUR,
        alpha=0.35,
        label="an unrelated model (exact null distribution)",
    )
    ax.plot(a[keep], log_pmf[keep], color=NULL_COLOUR, lw=1.0, drawstyle="steps-mid")
    observed = null.observed / total
    colour = MATCH_COLOUR if matched else INK
    ax.axvline(
        observed, color=colour, lw=2.2, label=f"this file: {observed:.0%} of the weight agrees"
    )
    need = null.threshold_agreement(threshold)
    if need is not None:
        ax.axvline(
            need / total,
            color=THRESHOLD_COLOUR,
            lw=1.2,
            ls="--",
            label=f"needed for a match (p <= {threshold:g})",
        )
    floor = float(np.min(log_pmf[keep])) if keep.any() else -10.0
    ax.set_ylim(max(floor, -320.0) - 2.0, 0.5)
    ax.set_xlim(0.0, 1.0)
    ax.set_xlabel("agreement with the candidate's code (confidence-weighted, 0 = none, 1 = all)")
    ax.set_ylabel("log10 probability")
    ax.legend(loc="lower left", fontsize=7.5, frameon=False)
    ax.spines[["top", "right"]].set_visible(False)
    return _png(fig)


def candidates_plot(
    labels: Sequence[str], log10_p: Sequence[float], threshold: float, winner: int | None
) -> bytes:
    """Each candidate's evidence as -log10 of its false-alarm probability (longer: stronger),
    the threshold marked; the matched candidate (index ``winner``) in green."""
    n = max(len(labels), 1)
    fig, ax = _figure(6.4, 0.45 + 0.32 * n)
    strength = [max(0.0, -float(v)) if math.isfinite(v) else 300.0 for v in log10_p]
    colours = [MATCH_COLOUR if i == winner else OTHER_COLOUR for i in range(len(labels))]
    y = np.arange(len(labels))[::-1]
    ax.barh(y, strength, color=colours, height=0.6)
    for yi, s in zip(y, strength, strict=True):
        ax.text(
            s,
            yi,
            f"  p = 10^{-s:.1f}" if s >= 2 else f"  p = {10**-s:.2g}",
            va="center",
            fontsize=7.5,
            color=INK,
        )
    ax.axvline(-math.log10(threshold), color=THRESHOLD_COLOUR, lw=1.2, ls="--")
    ax.set_yticks(y, labels, fontsize=8)
    ax.set_xlabel("evidence: -log10 false-alarm probability (dashed: the match threshold)")
    top = max([*strength, -math.log10(threshold)])
    ax.set_xlim(0, top * 1.25 + 1)
    ax.spines[["top", "right"]].set_visible(False)
    return _png(fig)


def colour_bar(width: int = 320, height: int = 14) -> np.ndarray:
    """(height, width, 3) uint8 legend of :func:`agreement_colours` from -1 to 1."""
    t = np.linspace(-1.0, 1.0, width)
    row = agreement_colours(t, np.ones(width))
    return np.clip(np.rint(np.repeat(row[None], height, axis=0) * 255), 0, 255).astype(np.uint8)


def agreement_colours(agreement: np.ndarray, reliability: np.ndarray) -> np.ndarray:
    """(k, 3) colours in [0, 1]: agreement -1 red, 0 pale, +1 green, faded towards the unread
    grey as the reliability (how much of the cell's surface was there) falls."""
    import matplotlib

    cmap = matplotlib.colormaps["RdYlGn"]
    rgb = np.asarray(cmap(0.5 + 0.5 * np.clip(agreement, -1.0, 1.0)))[:, :3]
    grey = np.array([0.80, 0.80, 0.80])
    r = np.clip(reliability, 0.0, 1.0)[:, None]
    return r * rgb + (1.0 - r) * grey
