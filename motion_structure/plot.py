"""A picture of a virtual-path model: heat map of the uncertainty with flow arrows."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from cpad._deps import require

__all__ = ["plot_model"]


def plot_model(model: Any, ax: Any = None, *, bounds: Sequence[float] | None = None,
               resolution: float = 0.1, arrow_scale: float = 1.0, log_scale: bool = True,
               lanes: bool = True) -> Any:
    """Draw ``model`` (a :class:`VirtualPathModel`) on ``ax`` (a new figure when None):
    the uncertainty [1/m^2] as a heat map (log scale over two decades), each kernel's mean
    velocity as an arrow from its centre, and the learned lanes. Returns the Axes."""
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
    norm = colors.LogNorm(vmin=max(u.max() * 1e-2, 1e-12), vmax=max(u.max(), 1e-11)) if log_scale else None
    im = ax.imshow(np.maximum(u, 1e-12), origin="lower", extent=(x0, x1, y0, y1), cmap="magma",
                   norm=norm, aspect="equal")
    ax.figure.colorbar(im, ax=ax, label="moving objects per m²")
    # Flow arrows at the kernels (a mean field would cancel on two-way lanes), one per
    # kernel carrying at least 0.5 % of the evidence; 1 m/s draws as `arrow_scale` metres.
    k = model.kernels
    if len(k):
        heavy = k.weight >= 0.005 * k.weight.sum()
        L = arrow_scale
        ax.quiver(k.centre[heavy, 0], k.centre[heavy, 1], k.velocity[heavy, 0],
                  k.velocity[heavy, 1], color="cyan", angles="xy", scale_units="xy",
                  scale=1.0 / L, width=0.004, alpha=0.9)
    if lanes:
        for lane in model.virtual_paths():
            ax.plot(lane.points[:, 0], lane.points[:, 1], "-", color="white", lw=1, alpha=0.7)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"virtual paths: {len(model)} kernels")
    return ax
