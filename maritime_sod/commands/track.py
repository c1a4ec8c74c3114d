"""`maritime-sod track`: detect, track and georeference objects in a drone video (or a folder of frames).

Examples:

    maritime-sod track DJI_0001.MP4 --srt DJI_0001.SRT --camera dji_m210_1080p --out runs/track
    maritime-sod track frames/ --every 3 --out runs/track            # DJI photos: telemetry from their XMP
    maritime-sod track clip.mp4 --out runs/track                     # no telemetry: pixel tracks only

The per-frame altitude of the telemetry picks the DSS scale (`--policy`); with a full pose (position, altitude,
gimbal pitch and yaw) detections are turned into positions on the sea and tracked there, else in pixels.
Pipeline: `maritime_sod.video`. Writes into `OUT`:

- `tracks.mp4`: the frames with boxes, track ids and short trails (mp4v);
- `tracks.csv`: frame, time_s, track, class, score, box, lat, lon, east/north metres, flag (track 0: a
  detection of a frame that could not be tracked on the sea, e.g. after the end of the SRT);
- `frames.csv`: per frame the telemetry used, its flag, detections and the time of each stage;
- `mot.txt`: the tracks as MOTChallenge rows (frame, id, x, y, w, h, score);
- `tracks.geojson` (one LineString per track and a Point at its last position, [lon, lat]) and `tracks.kml`:
  only with telemetry; without, a message says why they were not written.
"""
from __future__ import annotations

import argparse
import os
import secrets
import sys
from collections import deque
from pathlib import Path
from typing import Deque, Dict, Optional, Tuple

from ._common import finite_float, positive_int, resolve_device

__all__ = ["register", "run", "TrackVideoWriter", "draw_tracks"]



def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("track", help="track and georeference objects in a drone video (+ DJI SRT)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="VIDEO_OR_FRAME_DIR", help="a video file or a folder of frames")
    p.add_argument("--srt", metavar="FILE", help="DJI subtitle telemetry of the video (.SRT)")
    p.add_argument("--camera", metavar="PRESET", help="camera preset of the frames (default: guessed from their size)")
    p.add_argument("--policy", default="dss_v2", choices=["dss_v2", "dss_v1", "formula", "none"],
                   help="rescaling policy before slicing, from each frame's altitude (default dss_v2)")
    p.add_argument("--every", type=positive_int, default=1, metavar="N", help="process every N-th frame (default 1)")
    p.add_argument("--weights", metavar="CKPT", help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    p.add_argument("--threads", type=positive_int, default=None, metavar="N",
                   help="torch CPU threads (default torch's; 1 is often faster on a CPU shared with other jobs)")
    p.add_argument("--fps", type=finite_float, default=None,
                   help="frame rate (default: the video's; a folder: one frame per SRT record, else 30)")
    p.add_argument("--altitude-offset", type=finite_float, default=0.0, metavar="M",
                   help="height of the take-off point above the sea, added to the SRT's height (default 0)")
    p.add_argument("--anchor", default="center", choices=["center", "bottom"],
                   help="box point taken as the object's position (default center; bottom: for upright objects)")
    p.add_argument("--track-threshold", type=finite_float, default=None, metavar="S",
                   help="score that starts a track (default: the checkpoint's operating threshold, else 0.4)")
    p.add_argument("--min-score", type=finite_float, default=0.1, metavar="S",
                   help="weakest detection kept; below --track-threshold it only continues tracks (default 0.1)")
    p.add_argument("--trail", type=int, default=20, metavar="N", help="trail length in the video (default 20)")
    p.add_argument("--no-video", action="store_true", help="do not write tracks.mp4")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.set_defaults(func=run)
    return p


_GREY = (160, 160, 160)
#: A trail is forgotten when its track has not been matched for this many frames.
_TRAIL_KEEP_FRAMES = 30


def _color(track_id: int) -> Tuple[int, int, int]:
    """A stable, bright BGR colour per track id."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((track_id * 0.61803398875) % 1.0, 0.85, 1.0)
    return int(255 * b), int(255 * g), int(255 * r)


def draw_tracks(image_rgb, result, trails: Dict[int, Deque[Tuple[float, float]]], mode: str):
    """The frame (ndarray[H, W, 3] uint8 RGB) with tracked boxes ("#id class score"), untracked detections in grey
    and each track's trail; returns ndarray[H, W, 3] uint8 BGR.

    `trails` maps track id -> recent points: (lat, lon) in ground mode, projected into this frame with its pose
    (the trail shows the motion on the sea, not the drone's), (u, v) pixels in pixel mode.
    """
    import cv2
    import numpy as np

    from ..classes import CLASS_NAMES
    from ..geo import latlon_to_pixel

    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    h, w = canvas.shape[:2]
    thick = max(1, round(max(h, w) / 900))
    pose, cam = result.info.pose, result.camera
    for tid, points in trails.items():
        if len(points) < 2:
            continue
        pts = np.asarray(points, dtype=np.float64)
        if mode == "ground":
            if pose is None or cam is None:
                continue
            u, v = latlon_to_pixel(pts[:, 0], pts[:, 1], width=w, height=h, hfov_deg=cam.hfov_deg,
                                   latitude=pose.latitude, longitude=pose.longitude, **pose.attitude,
                                   behind_camera="nan")
            pts = np.stack([u, v], axis=1)
        pts = pts[np.isfinite(pts).all(1)]
        if len(pts) >= 2:
            cv2.polylines(canvas, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], False, _color(tid), thick,
                          cv2.LINE_AA)
    for r in result.rows:
        x1, y1, x2, y2 = (int(round(v)) for v in r.box)
        color = _color(r.track_id) if r.track_id > 0 else _GREY
        cv2.rectangle(canvas, (x1, y1), (x2, y2), color, thick if r.track_id > 0 else 1)
        if r.track_id > 0:
            text = f"#{r.track_id} {CLASS_NAMES.get(r.label, str(r.label))} {r.score:.2f}"
            cv2.putText(canvas, text, (x1, max(y1 - 4, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * thick, color, thick,
                        cv2.LINE_AA)
    info = result.info
    head = f"frame {info.frame}  {info.time_s:.1f} s"
    if info.altitude_m is not None:
        head += f"  {info.altitude_m:.0f} m"
    if info.flag != "ok":
        head += f"  [{info.flag}]"
    cv2.putText(canvas, head, (8, 20 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.55 * thick, (255, 255, 255), thick,
                cv2.LINE_AA)
    return canvas


class TrackVideoWriter:
    """The annotated MP4, written to a temporary name in the output folder and moved into place by `finish`
    (`discard` removes it): a failed or interrupted run leaves no partial tracks.mp4."""

    def __init__(self, target: Path, fps: float, trail: int = 20) -> None:
        self.target = Path(target)
        self.tmp = self.target.with_name(f".{self.target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp.mp4")
        self.fps = fps
        self.mode: Optional[str] = None
        self.trail = max(0, int(trail))
        self.trails: Dict[int, Deque[Tuple[float, float]]] = {}
        self._seen: Dict[int, int] = {}
        self._writer = None

    def __call__(self, frame, result) -> None:
        import cv2

        from ..data.image import image_to_uint8_hwc

        for r in result.rows:
            if r.track_id <= 0:
                continue
            if self.mode is None:  # ground mode rows carry positions
                self.mode = "ground" if r.lat is not None else "pixel"
            self._seen[r.track_id] = result.info.frame
            if self.trail == 0:
                continue
            q = self.trails.setdefault(r.track_id, deque(maxlen=self.trail))
            if r.lat is not None:
                q.append((r.lat, r.lon))
            else:
                q.append((0.5 * (r.box[0] + r.box[2]), 0.5 * (r.box[1] + r.box[3])))
        for tid in [t for t, last in self._seen.items() if result.info.frame - last > _TRAIL_KEEP_FRAMES]:
            self._seen.pop(tid)
            self.trails.pop(tid, None)
        live = {r.track_id for r in result.rows if r.track_id > 0}
        canvas = draw_tracks(image_to_uint8_hwc(frame.image), result,
                             {t: q for t, q in self.trails.items() if t in live}, self.mode or "pixel")
        if self._writer is None:
            h, w = canvas.shape[:2]
            self._writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self._writer.isOpened():
                raise OSError(f"could not write {str(self.target)!r}: OpenCV has no mp4v encoder for it")
        self._writer.write(canvas)

    def finish(self) -> Optional[Path]:
        if self._writer is None:
            return None
        self._writer.release()
        self._writer = None
        os.replace(self.tmp, self.target)
        return self.target

    def discard(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self.tmp.exists():
            self.tmp.unlink()


def run(args: argparse.Namespace) -> int:
    from ..eval.mot import write_mot
    from ..outputs import OutputDir
    from ..telemetry import read_srt
    from ..video import (FrameSource, build_video_detector, frames_csv, mot_rows, resolve_video_camera,
                         srt_frame_rate, track_video, tracks_csv, tracks_geojson, tracks_kml)

    for name, value in (("--min-score", args.min_score), ("--track-threshold", args.track_threshold)):
        if value is not None and not 0.0 <= value <= 1.0:
            raise ValueError(f"{name}: expected a number in [0, 1], got {value:g}")
    if args.fps is not None and not args.fps > 0:
        raise ValueError(f"--fps: expected a positive number of frames per second, got {args.fps:g}")
    if args.trail < 0:
        raise ValueError(f"--trail: expected a number of points >= 0, got {args.trail}")
    source_path = Path(args.input)
    records = None
    if args.srt is not None:
        if not Path(args.srt).is_file():
            raise FileNotFoundError(f"--srt: no such file {args.srt!r}")
        records = read_srt(args.srt)  # TelemetryError names the file and line
    fps = args.fps
    if fps is None and records is not None and source_path.is_dir():
        fps = srt_frame_rate(records)
    frames = FrameSource(source_path, every=args.every, fps=fps, option="VIDEO_OR_FRAME_DIR")
    camera, note = resolve_video_camera(args.camera, frames.width, frames.height, option="--camera")
    if note:
        print(f"note: {note}", file=sys.stderr)
    device = resolve_device(args.device)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    detector, operating = build_video_detector(args.weights, policy=args.policy, camera=camera, device=device,
                                               low_threshold=args.min_score)
    if args.track_threshold is not None:
        operating = args.track_threshold
    if args.min_score > operating:
        raise ValueError(f"--min-score: expected at most the track threshold {operating:g}, got {args.min_score:g}")
    input_dirs = [source_path] if source_path.is_dir() else []
    with OutputDir(args.out, inputs=[p for p in (source_path, args.srt) if p], input_dirs=input_dirs) as out:
        writer = None
        if not args.no_video:
            writer = TrackVideoWriter(out.target("tracks.mp4"), frames.fps / frames.every, args.trail)
        try:
            result = track_video(frames, detector, srt=records, srt_name=args.srt, camera=camera,
                                 operating_threshold=operating, low_threshold=args.min_score,
                                 anchor=args.anchor, altitude_offset_m=args.altitude_offset,
                                 progress=not args.no_progress, on_frame=writer)
        except BaseException:
            if writer is not None:
                writer.discard()
            raise
        written = []
        if writer is not None:
            if writer.finish() is not None:
                written.append("tracks.mp4")
        out.write_bytes("tracks.csv", tracks_csv(result).encode())
        out.write_bytes("frames.csv", frames_csv(result).encode())
        write_mot(out.target("mot.txt"), mot_rows(result))
        written += ["tracks.csv", "frames.csv", "mot.txt"]
        if result.mode == "ground":
            out.write_json("tracks.geojson", tracks_geojson(result), indent=1)
            out.write_bytes("tracks.kml", tracks_kml(result).encode())
            written += ["tracks.geojson", "tracks.kml"]
        else:
            for stale in ("tracks.geojson", "tracks.kml"):  # a previous run's maps would contradict this one
                target = out.target(stale)
                if target.exists():
                    target.unlink()
    for message in result.messages:
        print(message, file=sys.stderr)
    if result.mode != "ground":
        print(f"no tracks.geojson / tracks.kml written: {result.reason}", file=sys.stderr)
    t = result.timings
    n = len(result.frames)
    print(f"{n} frame(s), {len(result.tracks)} track(s) ({result.mode} tracking) -> {Path(args.out)}: "
          + ", ".join(written))
    if n:
        print(f"per frame: detector {t['detector_ms_median']:.1f} ms, georeferencing + tracking "
              f"{t['overhead_ms_median']:.2f} ms (medians)")
    return 0
