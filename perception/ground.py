"""Ground projection: an image-to-ground-plane homography gives positions and sizes in metres."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from cpad._files import read_text

__all__ = ["GroundProjection", "load_homography"]


def load_homography(path: str | os.PathLike) -> np.ndarray:
    """Read a 3x3 homography from a text file (OpenTraj ``H.txt`` style: three rows of three
    whitespace-separated numbers; ``#`` starts a comment).

    Raises
    ------
    ValueError
        The file is missing, not 3x3 numbers, not finite, or singular, naming the file.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise ValueError(f"homography file not found: {p}")
    rows = []
    text = read_text(p, "MAX_CONFIG_BYTES", "homography file", error=ValueError)
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            rows.append([float(v) for v in line.replace(",", " ").split()])
        except ValueError as e:
            raise ValueError(f"{p}:{ln}: homography entries must be numbers: {line!r}") from e
    H = np.array(rows, dtype=float) if rows else np.zeros((0, 0))
    if H.shape != (3, 3):
        raise ValueError(f"{p}: a homography is 3 rows of 3 numbers, got shape {H.shape}")
    if not np.all(np.isfinite(H)):
        raise ValueError(f"{p}: homography has non-finite entries")
    if abs(np.linalg.det(H)) < 1e-12 * max(1.0, np.abs(H).max() ** 3):
        raise ValueError(f"{p}: homography is singular")
    return H


@dataclass(frozen=True, slots=True, eq=False)
class GroundProjection:
    """Maps image pixels (u, v) to ground-plane points (x, y) [m] through ``H`` (image → world).

    ``GroundProjection.from_file(path, world_to_image=True)`` takes a file that holds the
    inverse mapping (world → image) instead.

    >>> g = GroundProjection(np.diag([0.01, 0.01, 1.0]))
    >>> g.to_ground([[100.0, 200.0]]).tolist()
    [[1.0, 2.0]]
    """

    H: np.ndarray

    def __post_init__(self) -> None:
        H = np.array(self.H, dtype=float)
        if H.shape != (3, 3) or not np.all(np.isfinite(H)):
            raise ValueError(f"homography must be a finite 3x3 matrix, got shape {H.shape}")
        H.setflags(write=False)
        object.__setattr__(self, "H", H)

    @classmethod
    def from_file(cls, path: str | os.PathLike, *, world_to_image: bool = False
                  ) -> "GroundProjection":
        H = load_homography(path)
        return cls(np.linalg.inv(H) if world_to_image else H)

    def to_ground(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels → (N, 2) ground points [m]. Points at or beyond the horizon (where
        the projective scale is ≤ 0) come back as NaN."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        h = np.c_[uv, np.ones(len(uv))] @ self.H.T
        w = h[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(w > 1e-12, h[:, :2] / w, np.nan)
        return out

    def to_image(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) ground points [m] → (N, 2) pixels."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        h = np.c_[xy, np.ones(len(xy))] @ np.linalg.inv(self.H).T
        return h[:, :2] / h[:, 2:3]

    def footprint(self, bbox: tuple[float, float, float, float]) -> tuple[np.ndarray, float]:
        """Ground position [m] of a box's bottom centre and its width on the ground [m]
        (distance between the projections of its bottom corners)."""
        x, y, w, h = bbox
        pts = self.to_ground([[x + w / 2, y + h], [x, y + h], [x + w, y + h]])
        return pts[0], float(np.linalg.norm(pts[2] - pts[1]))
