"""Belief heatmaps over the depth image (the paper's Fig. 4), with matplotlib.

Works headless: matplotlib falls back to its Agg backend when there is no display.
"""

from __future__ import annotations

import numpy as np


def _np(x, name: str, ndim: int) -> np.ndarray:
    try:
        import torch

        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
    except ImportError:  # pragma: no cover
        pass
    a = np.asarray(x, dtype=float)
    if a.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {a.shape}")
    return a


def plot_belief(
    belief,
    image,
    true_pixel=None,
    estimate=None,
    *,
    ax=None,
    title: str | None = None,
    alpha_max: float = 0.85,
    cmap: str = "magma",
    colorbar: bool = False,
):
    """Draw one belief ``(H, W)`` as a heatmap over its depth image ``(H, W)``.

    The depth image is drawn in grey (near = light); the belief on top with an alpha that grows with
    probability (scaled to its own maximum, so a collapsed belief and a diffuse one are both visible).
    ``true_pixel`` (row, col) is marked with a green circle, ``estimate`` with a cyan cross.
    Returns the matplotlib ``Axes``.
    """
    import matplotlib.pyplot as plt

    bel = _np(belief, "belief", 2)
    img = _np(image, "image", 2)
    if bel.shape != img.shape:
        raise ValueError(f"belief {bel.shape} and image {img.shape} must have the same (H, W)")
    if not np.isfinite(bel).all():
        raise ValueError("belief: expected finite probabilities")
    if ax is None:
        _, ax = plt.subplots(figsize=(3.2, 3.2))
    ax.imshow(img, cmap="gray", vmin=0.0, vmax=max(1.0, float(img.max())), interpolation="nearest")
    peak = float(bel.max()) if bel.max() > 0 else 1.0
    rel = bel / peak
    rgba = plt.get_cmap(cmap)(rel)
    rgba[..., 3] = alpha_max * np.sqrt(rel)  # sqrt: keep low-probability mass visible
    ax.imshow(rgba, interpolation="nearest")
    if true_pixel is not None:
        r, c = np.asarray(true_pixel, dtype=float).reshape(2)
        ax.plot(c, r, "o", mfc="none", mec="lime", mew=1.8, ms=9, label="true")
    if estimate is not None:
        r, c = np.asarray(estimate, dtype=float).reshape(2)
        ax.plot(c, r, "x", color="cyan", mew=1.8, ms=8, label="MAP")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    if colorbar:
        sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, peak))
        ax.figure.colorbar(sm, ax=ax, fraction=0.046, pad=0.04, label="belief")
    return ax


def plot_belief_sequence(
    beliefs,
    image,
    true_pixels=None,
    estimates=None,
    *,
    titles=None,
    trail=True,
    ncols: int | None = None,
    path=None,
    suptitle: str | None = None,
):
    """A row (or grid) of belief heatmaps ``(T, H, W)`` over one image: a belief sequence figure.

    ``true_pixels`` / ``estimates`` are ``(T, 2)``; with ``trail`` the true path so far is drawn.
    Saves to ``path`` (PNG/PDF by extension) if given; returns the Figure.
    """
    import matplotlib.pyplot as plt

    bels = _np(beliefs, "beliefs", 3)
    t = bels.shape[0]
    if t == 0:
        raise ValueError("beliefs: expected at least one belief")
    tp = None if true_pixels is None else _np(true_pixels, "true_pixels", 2)
    es = None if estimates is None else _np(estimates, "estimates", 2)
    for name, arr in (("true_pixels", tp), ("estimates", es)):
        if arr is not None and arr.shape != (t, 2):
            raise ValueError(f"{name}: expected shape ({t}, 2), got {arr.shape}")
    ncols = ncols or t
    nrows = int(np.ceil(t / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.4 * ncols, 2.5 * nrows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= t:
            ax.axis("off")
            continue
        plot_belief(
            bels[i],
            image,
            None if tp is None else tp[i],
            None if es is None else es[i],
            ax=ax,
            title=None if titles is None else titles[i],
        )
        if trail and tp is not None and i > 0:
            ax.plot(tp[: i + 1, 1], tp[: i + 1, 0], "-", color="lime", lw=0.8, alpha=0.7)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    if path is not None:
        from pathlib import Path

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=130)
    return fig
