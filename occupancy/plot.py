"""A matplotlib picture of a map: free white, occupied black, unknown grey, moving cells red,
observations as circles."""

from __future__ import annotations

import numpy as np

from cpad._deps import require

from .static_map import StaticMap

__all__ = ["plot_map"]


def plot_map(source, ax=None, *, observations=(), moving_cells=None, path=None,
             title: str | None = None):
    """Draw a :class:`StaticMap` or an ``OccupancyGrid`` in world coordinates [m].

    Parameters
    ----------
    source : StaticMap or OccupancyGrid
    ax : matplotlib Axes, optional
        Drawn on a new figure when None.
    observations : iterable of cpad.Observation
        Drawn as red circles of their size.
    moving_cells : int array, optional
        Row-major ids to paint red (default: the grid's last scan's moving cells).
    path : str or Path, optional
        Also save the figure there (PNG, SVG, ... by suffix).

    Returns
    -------
    The Axes.
    """
    plt = require("matplotlib.pyplot", "viz")
    from matplotlib.patches import Circle

    grid = source if hasattr(source, "static_map") else None
    sm: StaticMap = source.static_map() if grid is not None else source
    if moving_cells is None and grid is not None and grid.last_update is not None:
        moving_cells = grid.last_update.moving_cells
    spec = sm.spec
    rgb = np.full((*spec.shape, 3), 0.6)
    p = sm.probability
    grey = 1.0 - p
    rgb[sm.observed] = np.repeat(grey[sm.observed][:, None], 3, axis=1)
    if moving_cells is not None and len(moving_cells):
        flat = rgb.reshape(-1, 3)
        flat[np.asarray(moving_cells, dtype=np.int64)] = (0.9, 0.1, 0.1)
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 7 * spec.height / max(spec.width, 1) + 0.5))
    x, y, yaw = spec.origin
    extent = (x, x + spec.width * spec.resolution, y, y + spec.height * spec.resolution)
    if yaw != 0.0:
        from matplotlib.transforms import Affine2D

        im = ax.imshow(rgb, origin="lower", extent=(0, extent[1] - x, 0, extent[3] - y),
                       interpolation="nearest")
        im.set_transform(Affine2D().rotate(yaw).translate(x, y) + ax.transData)
        ax.set_xlim(x - spec.width * spec.resolution, x + spec.width * spec.resolution)
        ax.set_ylim(y - spec.height * spec.resolution, y + spec.height * spec.resolution)
    else:
        ax.imshow(rgb, origin="lower", extent=extent, interpolation="nearest")
    for o in observations:
        ax.add_patch(Circle(o.position, o.size / 2, fill=False, color="red", lw=1.2))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    if path is not None:
        ax.figure.savefig(path, dpi=120, bbox_inches="tight")
    return ax
