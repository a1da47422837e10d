"""Readers for video and for CVML ground truth (PETS 2009 as redistributed by OpenTraj)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from cpad._deps import require
from cpad._files import read_bytes
from cpad.errors import Error

__all__ = ["VideoError", "read_video", "video_info", "GroundTruthBox", "load_cvml"]


class VideoError(Error, OSError):
    """A video file is missing, unreadable, or not a video."""


@dataclass(frozen=True, slots=True)
class GroundTruthBox:
    """One annotated object: ``id`` and box ``(x, y, w, h)`` [px] (top-left corner)."""

    id: int
    box: tuple[float, float, float, float]


def _open(path: str | os.PathLike):
    cv2 = require("cv2", "vision")
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise VideoError(f"video file not found: {p}")
    cap = cv2.VideoCapture(p)
    if not cap.isOpened():
        cap.release()
        raise VideoError(f"cannot open video file {p}: not a video OpenCV can decode")
    return cv2, cap, p


def video_info(path: str | os.PathLike) -> dict:
    """``{"fps", "frames", "width", "height"}`` of a video (fps 0 when the file does not say)."""
    cv2, cap, p = _open(path)
    try:
        ok, frame = cap.read()
        if not ok:
            raise VideoError(f"video file {p} has no decodable frame (corrupt or empty)")
        return {"fps": float(cap.get(cv2.CAP_PROP_FPS) or 0.0),
                "frames": int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0),
                "width": int(frame.shape[1]), "height": int(frame.shape[0])}
    finally:
        cap.release()


def read_video(path: str | os.PathLike, *, gray: bool = True,
               max_frames: int | None = None) -> Iterator[np.ndarray]:
    """Frames of a video file (uint8; grayscale (H, W) when ``gray``, else BGR (H, W, 3)).

    Raises
    ------
    VideoError
        The file is missing, is not a video, or yields no frame at all.
    """
    cv2, cap, p = _open(path)
    n = 0
    try:
        while max_frames is None or n < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            n += 1
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if gray and frame.ndim == 3 else frame
    finally:
        cap.release()
    if n == 0:
        raise VideoError(f"video file {p} has no decodable frame (corrupt or empty)")


def load_cvml(path: str | os.PathLike, *, scale: tuple[float, float] = (1.0, 1.0)
              ) -> dict[int, list[GroundTruthBox]]:
    """Per-frame boxes of a CVML ground-truth file (``<frame number><objectlist><object id>
    <box h w xc yc/>``), scaled by ``scale = (sx, sy)``; frames with no objects map to ``[]``.

    Raises
    ------
    ValueError
        The file is not CVML, naming the file and the element at fault.
    """
    p = os.fspath(path)
    try:
        data = read_bytes(p, "MAX_DATA_FILE_BYTES", "CVML ground truth", error=ValueError)
        root = ET.fromstring(data)
    except (ET.ParseError, OSError, ValueError) as e:
        raise ValueError(f"cannot read CVML ground truth {p}: {e}") from e
    sx, sy = scale
    out: dict[int, list[GroundTruthBox]] = {}
    for fr in root.iter("frame"):
        try:
            n = int(fr.attrib["number"])
        except (KeyError, ValueError) as e:
            raise ValueError(f"{p}: <frame> without an integer 'number' attribute") from e
        boxes = []
        for ob in fr.iter("object"):
            b = ob.find("box")
            try:
                h, w = float(b.attrib["h"]), float(b.attrib["w"])
                xc, yc = float(b.attrib["xc"]), float(b.attrib["yc"])
                oid = int(ob.attrib["id"])
            except (AttributeError, KeyError, ValueError) as e:
                raise ValueError(f"{p}: frame {n}: object without id or box h/w/xc/yc") from e
            box = ((xc - w / 2) * sx, (yc - h / 2) * sy, w * sx, h * sy)
            boxes.append(GroundTruthBox(oid, box))
        out[n] = boxes
    if not out:
        raise ValueError(f"{p}: no <frame> elements: not a CVML ground-truth file")
    return out
