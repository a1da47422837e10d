"""``cpad perceive VIDEO --homography H.txt --out obs.mcap [--preview out.mp4]``.

Runs the camera pipeline over a video and records the observations (world frame, metres) to
MCAP; optionally writes a preview video with the blobs, their classes and track ids drawn.
"""

from __future__ import annotations

import argparse
import logging
import sys

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="cpad perceive",
        description="Detect, classify and track moving objects in a video; write their ground "
                    "positions as cpad observations to an MCAP file.")
    ap.add_argument("video", help="video file (anything OpenCV decodes)")
    ap.add_argument("--homography", required=True, metavar="H.txt",
                    help="3x3 image-to-ground homography, three rows of three numbers "
                         "(OpenTraj H.txt style)")
    ap.add_argument("--world-to-image", action="store_true",
                    help="the homography file maps ground to image (it is inverted)")
    ap.add_argument("--out", required=True, metavar="obs.mcap", help="MCAP file to write")
    ap.add_argument("--preview", metavar="out.mp4", help="also write an annotated preview video")
    ap.add_argument("--fps", type=float, default=None,
                    help="frame rate for time stamps [1/s] (default: the file's, else 10)")
    ap.add_argument("--start-time", type=float, default=0.0, help="time of frame 0 [s]")
    ap.add_argument("--model", default=None, help="classifier file (default: the shipped one)")
    ap.add_argument("--no-classifier", action="store_true",
                    help="no classification or feedback (every blob is an 'unknown')")
    ap.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def _draw(cv2, gray, res):
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    for b, lab, tid, ok in zip(res.blobs, res.labels, res.track_ids, res.reported):
        x, y, w, h = b.bbox
        colour = (0, 200, 0) if ok else (0, 0, 255)
        cv2.rectangle(img, (x, y), (x + w, y + h), colour, 1)
        cv2.putText(img, f"{tid} {lab or 'rej'}", (x, max(10, y - 3)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.35, colour, 1, cv2.LINE_AA)
    return img


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``cpad perceive``; returns the process exit code (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    from cpad._deps import MissingDependency

    try:
        from .datasets import VideoError
        from .mcap_io import McapObservationWriter
        from .pipeline import VideoSource
    except MissingDependency as e:
        print(f"cpad perceive: {e}", file=sys.stderr)
        return 2
    try:
        src = VideoSource(args.video, args.homography, fps=args.fps,
                          model=False if args.no_classifier else args.model,
                          start_time=args.start_time, world_to_image=args.world_to_image,
                          max_frames=args.max_frames)
    except (VideoError, ValueError, MissingDependency) as e:
        print(f"cpad perceive: {e}", file=sys.stderr)
        return 2
    preview = None
    n_frames = n_obs = 0
    tracks: set[int] = set()
    try:
        with McapObservationWriter(args.out) as out:
            for gray, res in src.frames():
                out.write(res.t, res.observations)
                n_frames += 1
                n_obs += len(res.observations)
                tracks.update(o.track_id for o in res.observations)
                if args.preview:
                    import cv2

                    if preview is None:
                        preview = cv2.VideoWriter(args.preview, cv2.VideoWriter_fourcc(*"mp4v"),
                                                  src.fps, (gray.shape[1], gray.shape[0]))
                        if not preview.isOpened():
                            print(f"cpad perceive: cannot write preview {args.preview}",
                                  file=sys.stderr)
                            return 2
                    preview.write(_draw(cv2, gray, res))
    except (VideoError, OSError) as e:
        print(f"cpad perceive: {e}", file=sys.stderr)
        return 2
    finally:
        src.close()
        if preview is not None:
            preview.release()
    print(f"{args.out}: {n_frames} frames, {n_obs} observations, {len(tracks)} tracks")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
