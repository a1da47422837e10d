"""Map files: ROS map_server PGM + YAML, and the nav_msgs/OccupancyGrid int8 convention.

map_server's YAML keys: ``image`` (path relative to the YAML file), ``resolution`` [m/pixel],
``origin`` ``[x, y, yaw]`` (pose of the lower-left pixel), ``negate``, ``occupied_thresh``,
``free_thresh`` and optionally ``mode`` (``trinary`` default, ``scale``, ``raw``). A pixel of value
``v`` (0..255) reads as ``p = (255 - v) / 255`` (``v / 255`` with ``negate``); ``p >
occupied_thresh`` is occupied, ``p < free_thresh`` free, anything else unknown; ``raw`` takes
``v`` itself as the 0..100 occupancy (255 or > 100 unknown). The image's top row is the map's
highest y. We write what ``map_saver`` writes: 0 occupied, 254 free, 205 unknown, thresholds
0.65 / 0.196.

nav_msgs/OccupancyGrid: ``data`` is int8, row-major from cell (0, 0) (rows along y), -1 unknown
and 0..100 the occupancy probability in percent.
"""

from __future__ import annotations

import io
import math
import pathlib
import re
from dataclasses import dataclass

import numpy as np

from cpad import limits
from cpad._files import read_bytes, read_text
from cpad.errors import InputError

from .spec import GridSpec
from .static_map import StaticMap

__all__ = ["read_map", "write_map", "read_pgm", "write_pgm", "OccupancyGridMsg",
           "to_occupancy_grid", "from_occupancy_grid", "MapFileError"]


class MapFileError(InputError):
    """A map file is malformed; the message names the file, the key or field and the value."""


# --- PGM ----------------------------------------------------------------------------------------
def write_pgm(path, image: np.ndarray) -> None:
    """Write an (H, W) uint8 image as binary PGM (P5); row 0 is the top of the picture."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"PGM image must be a 2-D uint8 array, got {img.dtype} {img.shape}")
    with open(path, "wb") as f:
        f.write(f"P5\n# CREATOR: cpad occupancy\n{img.shape[1]} {img.shape[0]}\n255\n".encode())
        f.write(np.ascontiguousarray(img).tobytes())


def read_pgm(path) -> np.ndarray:
    """Read a PGM (binary P5 or ASCII P2, maxval up to 65535) as an (H, W) array scaled to
    0..255 (uint8 for maxval 255)."""
    path = pathlib.Path(path)
    data = read_bytes(path, "MAX_DATA_FILE_BYTES", "PGM file", error=MapFileError)
    tokens: list[bytes] = []
    pos = 0
    # Header: magic, width, height, maxval, separated by whitespace with '#' comments.
    while len(tokens) < 4:
        m = re.compile(rb"\s*(#[^\n]*\n\s*)*([^\s#]+)").match(data, pos)
        if m is None:
            raise MapFileError(f"{path}: truncated PGM header")
        tokens.append(m.group(2))
        pos = m.end()
    magic = tokens[0]
    if magic not in (b"P5", b"P2"):
        raise MapFileError(f"{path}: not a PGM file (magic {magic!r}, expected P5 or P2)")
    try:
        w, h, maxval = (int(t) for t in tokens[1:4])
    except ValueError:
        raise MapFileError(f"{path}: bad PGM header values {tokens[1:4]!r}") from None
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise MapFileError(f"{path}: bad PGM size {w}x{h} or maxval {maxval}")
    if w * h > limits.MAX_GRID_CELLS:
        raise MapFileError(f"{path}: PGM of {w}x{h} pixels is over the limit of "
                           f"{limits.MAX_GRID_CELLS} cells (cpad.limits.MAX_GRID_CELLS)")
    if magic == b"P5":
        pos += 1  # the single whitespace byte after maxval
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        n = w * h * dtype.itemsize
        if len(data) - pos < n:
            raise MapFileError(f"{path}: PGM pixel data too short ({len(data) - pos} of {n} bytes)")
        img = np.frombuffer(data, dtype=dtype, count=w * h, offset=pos).reshape(h, w)
    else:
        vals = data[pos:].split()
        if len(vals) < w * h:
            raise MapFileError(f"{path}: PGM has {len(vals)} of {w * h} pixels")
        img = np.array([int(v) for v in vals[: w * h]], dtype=np.int64).reshape(h, w)
    if maxval == 255:
        return img.astype(np.uint8)
    return np.round(img.astype(float) * (255.0 / maxval)).astype(np.uint8)


# --- map_server YAML ----------------------------------------------------------------------------
def _parse_yaml(path: pathlib.Path) -> dict:
    """The flat ``key: value`` YAML that map_server uses (numbers, strings, one flow list)."""
    out: dict = {}
    text = read_text(path, "MAX_CONFIG_BYTES", "map YAML file", error=MapFileError)
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = re.sub(r"(^|\s)#.*$", "", raw).rstrip()  # a comment starts with whitespace + '#'

        if not line.strip():
            continue
        if ":" not in line:
            raise MapFileError(f"{path}:{lineno}: expected 'key: value', got {raw!r}")
        key, val = line.split(":", 1)
        key, val = key.strip(), val.strip()
        if val.startswith("["):
            if not val.endswith("]"):
                raise MapFileError(f"{path}:{lineno}: unterminated list for {key!r}: {val!r}")
            items = [v.strip() for v in val[1:-1].split(",") if v.strip()]
            out[key] = [_scalar(v) for v in items]
        else:
            out[key] = _scalar(val)
    return out


def _scalar(v: str):
    if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
        return v[1:-1]
    low = v.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def _number(meta: dict, key: str, path, default=None) -> float:
    if key not in meta:
        if default is None:
            raise MapFileError(f"{path}: missing key {key!r}")
        return default
    v = meta[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MapFileError(f"{path}: {key!r} must be a finite number, got {v!r}")
    return float(v)


def read_map(yaml_path) -> StaticMap:
    """Read a ROS map_server map (YAML + image) into a :class:`StaticMap`.

    PGM images are read here; other formats (PNG, ...) need Pillow (``cpad[viz]``). Occupied
    cells get probability 1 (trinary) or their scaled value, free cells 0, unknown cells are not
    observed.
    """
    path = pathlib.Path(yaml_path)
    meta = _parse_yaml(path)
    if "image" not in meta:
        raise MapFileError(f"{path}: missing key 'image'")
    res = _number(meta, "resolution", path)
    if res <= 0:
        raise MapFileError(f"{path}: 'resolution' must be positive, got {res!r}")
    origin = meta.get("origin")
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in origin)):
        raise MapFileError(f"{path}: 'origin' must be [x, y, yaw] numbers, got {origin!r}")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapFileError(f"{path}: 'negate' must be 0 or 1, got {negate!r}")
    occ_t = _number(meta, "occupied_thresh", path, 0.65)
    free_t = _number(meta, "free_thresh", path, 0.196)
    if not 0 <= free_t <= occ_t <= 1:
        raise MapFileError(f"{path}: need 0 <= free_thresh <= occupied_thresh <= 1, got "
                           f"{free_t!r}, {occ_t!r}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise MapFileError(f"{path}: 'mode' must be trinary, scale or raw, got {mode!r}")
    img_path = pathlib.Path(str(meta["image"]))
    if not img_path.is_absolute():
        img_path = path.parent / img_path
    if not img_path.is_file():
        raise MapFileError(f"{path}: image file {img_path} not found")
    if img_path.suffix.lower() == ".pgm":
        img = read_pgm(img_path)
    else:
        from cpad._deps import require

        Image = require("PIL.Image", "viz")
        data = read_bytes(img_path, "MAX_DATA_FILE_BYTES", "map image", error=MapFileError)
        try:
            im = Image.open(io.BytesIO(data))
        except (OSError, SyntaxError, ValueError) as e:   # PIL's "cannot identify image file"
            raise MapFileError(f"{img_path}: not an image Pillow reads: {e}") from None
        with im:
            if im.width * im.height > limits.MAX_GRID_CELLS:   # before decoding the pixels
                raise MapFileError(f"{img_path}: image of {im.width}x{im.height} pixels is over "
                                   f"the limit of {limits.MAX_GRID_CELLS} cells "
                                   "(cpad.limits.MAX_GRID_CELLS)")
            try:
                img = np.asarray(im.convert("L"), dtype=np.uint8)
            except (OSError, SyntaxError, ValueError) as e:   # a truncated or corrupt image
                raise MapFileError(f"{img_path}: corrupt image: {e}") from None
    img = np.flipud(img)  # image row 0 is the top: the map's highest y
    v = img.astype(float)
    if mode == "raw":
        observed = v <= 100
        prob = np.where(observed, v / 100.0, 0.0)
    else:
        p = v / 255.0 if negate else (255.0 - v) / 255.0
        occ = p > occ_t
        free = p < free_t
        observed = occ | free
        if mode == "trinary":
            prob = np.where(occ, 1.0, 0.0)
        else:
            prob = np.where(occ, 1.0, np.where(free, 0.0, (p - free_t) / max(occ_t - free_t, 1e-12)))
            observed = np.ones_like(observed)
    spec = GridSpec(res, img.shape[1], img.shape[0], tuple(float(o) for o in origin))
    return StaticMap(spec, prob.astype(np.float32), observed)


def write_map(static_map: StaticMap, yaml_path, *, image: str | None = None) -> pathlib.Path:
    """Write ``static_map`` as map_server files (trinary PGM + YAML, as ``map_saver`` does).

    ``image`` is the PGM file name next to the YAML (default: the YAML's stem + ``.pgm``).
    Returns the image path.
    """
    if not isinstance(static_map, StaticMap):
        raise TypeError(f"write_map needs a StaticMap (grid.static_map()), got "
                        f"{type(static_map).__name__}")
    ypath = pathlib.Path(yaml_path)
    name = image or (ypath.stem + ".pgm")
    ipath = ypath.parent / name
    img = np.full(static_map.spec.shape, 205, dtype=np.uint8)
    img[static_map.free] = 254
    img[static_map.occupied] = 0
    write_pgm(ipath, np.ascontiguousarray(np.flipud(img)))
    x, y, yaw = static_map.spec.origin
    ypath.write_text(
        f"image: {name}\n"
        f"mode: trinary\n"
        f"resolution: {static_map.spec.resolution!r}\n"
        f"origin: [{x!r}, {y!r}, {yaw!r}]\n"
        f"negate: 0\n"
        f"occupied_thresh: 0.65\n"
        f"free_thresh: 0.196\n")
    return ipath


# --- nav_msgs/OccupancyGrid ---------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class OccupancyGridMsg:
    """The fields of a ``nav_msgs/OccupancyGrid`` (``info`` flattened): ``data`` is int8 (H*W,),
    row-major from cell (0, 0), -1 unknown, 0..100 percent occupied."""

    resolution: float
    width: int
    height: int
    origin: tuple[float, float, float]
    data: np.ndarray

    def to_dict(self) -> dict:
        """A ROS-message-shaped dict (``info.origin`` as position + quaternion)."""
        x, y, yaw = self.origin
        return {"info": {"resolution": self.resolution, "width": self.width, "height": self.height,
                         "origin": {"position": {"x": x, "y": y, "z": 0.0},
                                    "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2),
                                                    "w": math.cos(yaw / 2)}}},
                "data": self.data.tolist()}


def to_occupancy_grid(source) -> OccupancyGridMsg:
    """``nav_msgs/OccupancyGrid`` data of a :class:`StaticMap` or an ``OccupancyGrid`` (its
    static map): -1 where unknown, else ``round(100 * P(occupied))``."""
    sm = source.static_map() if hasattr(source, "static_map") else source
    if not isinstance(sm, StaticMap):
        raise TypeError(f"expected a StaticMap or OccupancyGrid, got {type(source).__name__}")
    pct = np.clip(np.rint(sm.probability.astype(float) * 100.0), 0, 100).astype(np.int8)
    data = np.where(sm.observed, pct, np.int8(-1)).astype(np.int8).ravel()
    s = sm.spec
    return OccupancyGridMsg(s.resolution, s.width, s.height, s.origin, data)


def from_occupancy_grid(msg: OccupancyGridMsg | dict, *, occupied_threshold: float = 0.5) -> StaticMap:
    """A :class:`StaticMap` from ``nav_msgs/OccupancyGrid`` data (an :class:`OccupancyGridMsg`
    or the dict of :meth:`OccupancyGridMsg.to_dict`)."""
    if isinstance(msg, dict):
        try:
            info = msg["info"]
            q = info["origin"]["orientation"]
            pos = info["origin"]["position"]
            yaw = 2.0 * math.atan2(q["z"], q["w"])
            msg = OccupancyGridMsg(float(info["resolution"]), int(info["width"]),
                                   int(info["height"]), (float(pos["x"]), float(pos["y"]), yaw),
                                   np.asarray(msg["data"]))
        except (KeyError, TypeError) as e:
            raise ValueError(f"OccupancyGrid dict lacks field {e}") from None
    spec = GridSpec(msg.resolution, msg.width, msg.height, msg.origin)
    data = np.asarray(msg.data)
    if data.size != spec.size:
        raise ValueError(f"OccupancyGrid data has {data.size} values, width*height is {spec.size}")
    data = data.astype(np.int64).reshape(spec.shape)
    bad = (data < -1) | (data > 100)
    if bad.any():
        i = int(np.flatnonzero(bad.ravel())[0])
        raise ValueError(f"OccupancyGrid data[{i}] = {int(data.ravel()[i])} is outside -1..100")
    observed = data >= 0
    prob = np.where(observed, data / 100.0, 0.0).astype(np.float32)
    return StaticMap(spec, prob, observed, occupied_threshold)
