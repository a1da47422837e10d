"""A picture of a virtual-path model: heat map of the uncertainty with flow arrows."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from cpad._deps import require

__all__ = ["plot_model"]


def plot_model(model: Any, ax: Any = None, *, bounds: Sequence[float] | None = None,
               resolution: float = 0.1, arrows: int = 20, log_scale: bool = True,
               lanes: bool = True) -> Any:
    """Draw ``model`` (a :class:`VirtualPathModel`) on ``ax`` (a new figure when None):
    the uncertainty [1/m^2] as a heat map, arrows of the mean flow where the uncertainty is
    above a tenth of its median over the map, and the learned lanes. Returns the Axes."""
    plt = require("matplotlib.pyplot", "viz")
    colors = require("matplotlib.colors", "viz")
    b = bounds if bounds is not None else model.bounds
    if b is None:
        k = model.kernels
        if len(k) == 0:
            raise ValueError("an empty model without bounds has nothing to draw")
        lo = (k.centre - k.a[:, None]).min(axis=0)
        hi = (k.centre + k.a[:, None]).max(axis=0)
        b = (lo[0], lo[1], hi[0], hi[1])
    x0, y0, x1, y1 = (float(v) for v in b)
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 7 * (y1 - y0) / max(x1 - x0, 1e-9) + 0.5))
    gx = np.arange(x0, x1 + 1e-9, resolution)
    gy = np.arange(y0, y1 + 1e-9, resolution)
    pts = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    u = model.uncertainty(pts).reshape(len(gy), len(gx))
    norm = colors.LogNorm(vmin=max(u.max() * 1e-4, 1e-12), vmax=max(u.max(), 1e-11)) if log_scale else None
    im = ax.imshow(np.maximum(u, 1e-12), origin="lower", extent=(x0, x1, y0, y1), cmap="magma",
                   norm=norm, aspect="equal")
    ax.figure.colorbar(im, ax=ax, label="moving objects per m²")
    ax_x = np.linspace(x0, x1, arrows)
    ax_y = np.linspace(y0, y1, max(2, int(arrows * (y1 - y0) / max(x1 - x0, 1e-9))))
    ap = np.stack(np.meshgrid(ax_x, ax_y), axis=-1).reshape(-1, 2)
    au = model.uncertainty(ap)
    keep = au > 0.1 * np.median(u)
    if keep.any():
        f = model.flow(ap[keep])
        ax.quiver(ap[keep, 0], ap[keep, 1], f[:, 0], f[:, 1], color="cyan", angles="xy",
                  scale_units="xy", scale=1.0 / max(0.6 * (x1 - x0) / arrows, 1e-9), width=0.003)
    if lanes:
        for lane in model.virtual_paths():
            ax.plot(lane.points[:, 0], lane.points[:, 1], "-", color="white", lw=1, alpha=0.7)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"virtual paths: {len(model)} kernels")
    return ax
