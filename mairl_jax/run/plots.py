"""PNG figures (matplotlib, Agg backend). Every function takes data and an output path, writes a PNG and
returns the path; missing optional keys or empty data give a figure saying so instead of an exception.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mairl_jax.run.metrics import pearson  # noqa: E402


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def _affine_fit(x: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Least-squares a, b minimising ||a * x + b - target||^2 (a = 0 if x is constant)."""
    x, target = x.ravel(), target.ravel()
    design = np.stack([x, np.ones_like(x)], 1)
    (a, b), *_ = np.linalg.lstsq(design, target, rcond=None)
    return float(a), float(b)


def reward_heatmaps(true_map, learned_map, path, title: str = "") -> Path:
    """True map [5, 5] and learned map [5, 5] side by side, each with its own colour bar.

    The learned map is drawn after a least-squares affine fit a * learned + b to the true map (stated in
    its subtitle); the Pearson correlation of the raw maps is in the figure title.
    """
    true_map = np.asarray(true_map, np.float64)
    learned = np.asarray(learned_map, np.float64).reshape(true_map.shape)
    a, b = _affine_fit(learned, true_map)
    rho = pearson(true_map, learned)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, img, sub in (
        (axes[0], true_map, "true reward"),
        (axes[1], a * learned + b, f"learned after affine fit to true\n(least squares a*x+b: a={a:.3g}, b={b:.3g})"),
    ):
        im = ax.imshow(img, cmap="viridis")
        ax.set_title(sub, fontsize=8)
        ax.set_xticks(range(img.shape[1]))
        ax.set_yticks(range(img.shape[0]))
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle(f"{title + '  ' if title else ''}Pearson = {rho:.3f}")
    return _save(fig, path)


def learning_curve(rows, path, x: str = "iteration", keys=("return_mean",)) -> Path:
    """One subplot per key of `keys` present in at least one row (list of dicts) against row[x].

    Rows lacking x use their index; rows lacking a key (or with a non-numeric value) are skipped for it.
    """
    rows = list(rows or [])
    present = [k for k in keys if any(_num(r.get(k)) is not None for r in rows)]
    fig, axes = plt.subplots(max(len(present), 1), 1, figsize=(6, 2.6 * max(len(present), 1)), squeeze=False)
    if not present:
        axes[0, 0].text(0.5, 0.5, f"no data for {', '.join(keys)}", ha="center", va="center")
        axes[0, 0].set_axis_off()
    for ax, key in zip(axes[:, 0], present):
        pts = [
            (xv if xv is not None else float(i), yv)
            for i, r in enumerate(rows)
            for xv, yv in [(_num(r.get(x)), _num(r.get(key)))]
            if yv is not None
        ]
        xs, ys = zip(*pts)
        ax.plot(xs, ys, marker="." if len(pts) < 50 else None)
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(x)
    return _save(fig, path)


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None


def seed_band(curves, xs, path, ylabel: str = "") -> Path:
    """Per method: mean over seeds (line) and min-max over seeds (shaded band).

    curves: {method: array [seeds, points]} (a 1-D array counts as one seed); xs [points].
    NaNs are ignored; a method whose length differs from xs is truncated to the shorter of the two.
    """
    xs = np.asarray(xs, np.float64).ravel()
    fig, ax = plt.subplots(figsize=(6, 4))
    drawn = 0
    for name, arr in (curves or {}).items():
        arr = np.atleast_2d(np.asarray(arr, np.float64))
        n = min(arr.shape[1], xs.size)
        if n == 0 or not np.isfinite(arr[:, :n]).any():
            continue
        arr, x = arr[:, :n], xs[:n]
        with warnings.catch_warnings():  # all-NaN columns give NaN (a gap), not a warning
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, lo, hi = np.nanmean(arr, 0), np.nanmin(arr, 0), np.nanmax(arr, 0)
        (line,) = ax.plot(x, mean, label=f"{name} (n={arr.shape[0]})")
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
        drawn += 1
    if drawn:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel(ylabel)
    ax.set_title("mean over seeds, band = min-max", fontsize=9)
    ax.grid(alpha=0.3)
    return _save(fig, path)
