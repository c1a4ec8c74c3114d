"""`maritime-sod track`: detect, track and georeference objects in a drone video (or a folder of frames).

Examples:

    maritime-sod track DJI_0001.MP4 --srt DJI_0001.SRT --camera dji_m210_1080p --out runs/track
    maritime-sod track frames/ --every 3 --out runs/track            # DJI photos: telemetry from their XMP
    maritime-sod track clip.mp4 --out runs/track                     # no telemetry: pixel tracks only
    maritime-sod track flights/*.MP4 --camera dji_m210_1080p --out runs/track   # several: DJI_0001.SRT beside each
    torchrun --nproc-per-node 4 -m maritime_sod track flights/*.MP4 --out runs/track   # the videos over 4 processes

The per-frame altitude of the telemetry picks the DSS scale (`--policy`); with a full pose (position, altitude,
gimbal pitch and yaw) detections are turned into positions on the sea and tracked there, else in pixels.
Pipeline: `maritime_sod.video`. Writes into `OUT`:

- `tracks.mp4`: the frames with boxes, track ids and short trails (mp4v);
- `tracks.csv`: frame, time_s, track, class, score, box, lat, lon, east/north metres, flag (track 0: a
  detection of a frame that could not be tracked on the sea, e.g. after the end of the SRT);
- `frames.csv`: per frame the telemetry used, its flag, detections and the time of each stage;
- `mot.txt`: the tracks as MOTChallenge rows (frame, id, x, y, w, h, score);
- `tracks.geojson` (one LineString per track and a Point at its last position, [lon, lat]) and `tracks.kml`:
  only with telemetry; without, a message says why they were not written;
- `videos.json` (the index: per input its folder, SRT, status, mode, frames, tracks and files) and `run.json`
  (how the run ended: "complete", "complete_with_skips", "interrupted" or "failed").

Several inputs (`track A.MP4 B.MP4 ... --out OUT`): each is tracked on its own (its own tracker, ids from 1) in
sorted order into `OUT/<stem>/` (colliding stems get distinct names: `a.mp4`, `a.mov` -> `a__mp4`, `a__mov`),
with the telemetry of the SRT beside it (`A.SRT` or `A.srt`; `--srt` is for one input only, and one input without
`--srt` also uses the SRT beside it). An input that cannot
be tracked (an unreadable video, a damaged SRT) is reported and skipped, the others are tracked, `videos.json`
lists it as "skipped" and the exit status is 1; `--strict` stops instead (status 2). One input keeps the layout
above (its files straight in `OUT`) and its errors stop the run.

Under `torchrun --nproc-per-node N -m maritime_sod track ...` the sorted inputs are shared out rank-strided (whole
videos, never split), every rank tracks its own into `OUT/.shards/rank-R/`, and rank 0, once every rank has
finished, moves them into the layout above and writes `videos.json`: the same files as one process. A failed rank
fails the run (status 2, `run.json` "failed" naming the rank, no `videos.json`); see `maritime_sod.distributed`.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import secrets
import sys
from collections import deque
from pathlib import Path
from typing import Any, Deque, Dict, List, Mapping, Optional, Sequence, Tuple

from ..distributed import ShardedCommand
from ..models.rescore import describe_rescorer
from ._common import (add_rescorer_arg, check_rescorer_option, check_tile_fitting, command_line, finite_float,
                      positive_int, rescorer_option, resolve_device)

__all__ = ["register", "run", "TrackVideoWriter", "draw_tracks", "check_options", "list_inputs", "input_folders",
           "srt_candidates", "srt_beside", "gather_track_shards", "SHARDED_TRACK", "INDEX_NAME"]



def register(subparsers) -> argparse.ArgumentParser:
    from ..registry import names

    p = subparsers.add_parser("track", help="track and georeference objects in a drone video (+ DJI SRT)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="VIDEO_OR_FRAME_DIR", nargs="+",
                   help="a video file or a folder of frames; several: each is tracked on its own into OUT/<its stem>/")
    p.add_argument("--srt", metavar="FILE",
                   help="DJI subtitle telemetry of the video (.SRT), one input only (default: the SRT beside each "
                        "input, NAME.SRT or NAME.srt, if there is one)")
    p.add_argument("--camera", metavar="PRESET", help="camera preset of the frames (default: guessed from their size)")
    p.add_argument("--policy", default="dss_v2", choices=names("scale policy"),
                   help="rescaling policy before slicing, from each frame's altitude (default dss_v2)")
    p.add_argument("--every", type=positive_int, default=1, metavar="N", help="process every N-th frame (default 1)")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the zoom verification of each frame's best boxes at native resolution (default: on, "
                        "as in maritime-sod detect)")
    add_rescorer_arg(p, "each frame's best boxes", "the detector checkpoint's as the track threshold (its "
                     "track threshold, where it stores one, comes first)")
    p.add_argument("--max-tile-side", type=positive_int, default=None, metavar="N",
                   help="cut each (scaled) frame into the fewest tiles of at most N px a side instead of 640 px "
                        "tiles, the overlap in pixels kept, as maritime-sod detect --max-tile-side (README, "
                        "'Covering tiles'; N >= 640; excludes --max-stretch)")
    p.add_argument("--max-stretch", type=float, default=None, metavar="S",
                   help="let the 640 px tiles grow by up to this share where that saves a row or column of tiles, "
                        "as maritime-sod detect --max-stretch (default 0.25; 0: the fixed grid of the common tools)")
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
                   help="score that starts a track (default: the rescorer's track threshold, else its operating "
                        "threshold, else the detector checkpoint's, else 0.4)")
    p.add_argument("--min-score", type=finite_float, default=0.1, metavar="S",
                   help="weakest detection kept; below --track-threshold it only continues tracks (default 0.1)")
    p.add_argument("--trail", type=int, default=20, metavar="N", help="trail length in the video (default 20)")
    p.add_argument("--no-video", action="store_true", help="do not write tracks.mp4")
    p.add_argument("--strict", action="store_true",
                   help="several inputs: stop at the first one that cannot be tracked (default: report it, track "
                        "the others, exit status 1)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder (several inputs: a folder per input, videos.json lists them)")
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


#: The index of a run (in `OUT`): one entry per input with its folder, outputs and status.
INDEX_NAME = "videos.json"
#: The maps a tracked input writes into its folder in ground mode only.
_MAPS = ("tracks.geojson", "tracks.kml")
_INPUT = "VIDEO_OR_FRAME_DIR"


def check_options(args: argparse.Namespace) -> None:
    """The checks of `track` that need no input read: thresholds, `--fps`, `--trail`, `--device`, the inputs (none
    given twice) and `--srt` (one input only, an existing file). Raises ValueError / FileNotFoundError naming the
    option."""
    check_rescorer_option(args.rescorer)
    for name, value in (("--min-score", args.min_score), ("--track-threshold", args.track_threshold)):
        if value is not None and not 0.0 <= value <= 1.0:
            raise ValueError(f"{name}: expected a number in [0, 1], got {value:g}")
    if args.fps is not None and not args.fps > 0:
        raise ValueError(f"--fps: expected a positive number of frames per second, got {args.fps:g}")
    if args.trail < 0:
        raise ValueError(f"--trail: expected a number of points >= 0, got {args.trail}")
    check_tile_fitting(args.max_stretch, args.max_tile_side)
    inputs = [Path(p) for p in args.input]
    seen: Dict[str, Path] = {}
    for p in inputs:
        key = os.path.normcase(os.path.abspath(p))
        if key in seen:
            raise ValueError(f"{_INPUT}: {str(p)!r} is given twice (as {str(seen[key])!r} and {str(p)!r})")
        seen[key] = p
    if args.srt is not None:
        if len(inputs) > 1:
            raise ValueError(f"--srt: names the telemetry of one video, got {len(inputs)} inputs; with several "
                             "inputs each one's telemetry is the SRT beside it (VIDEO.SRT or VIDEO.srt), if any")
        if not Path(args.srt).is_file():
            raise FileNotFoundError(f"--srt: no such file {args.srt!r}")
    resolve_device(args.device)


def list_inputs(args: argparse.Namespace) -> List[Path]:
    """The inputs of the run in the order they are tracked and listed: sorted by their path text."""
    return sorted((Path(p) for p in args.input), key=str)


def srt_candidates(source: Path) -> List[Path]:
    """The DJI SRT files beside a video (or a folder of frames): `NAME.SRT`, `NAME.srt` (any case of the
    extension) in the same folder, where NAME is the video's stem (a folder's full name)."""
    base = source.name if source.is_dir() else source.stem
    parent = source.parent
    if not base or not parent.is_dir():
        return []
    return sorted(p for p in parent.iterdir() if p.is_file() and p.suffix.lower() == ".srt" and p.stem == base)


def srt_beside(source: Path) -> Optional[Path]:
    """The SRT beside `source` (`srt_candidates`), or None; two different files (`a.SRT` and `a.srt` on a
    case-sensitive file system) are a ValueError naming both."""
    from ..outputs import same_file

    found = srt_candidates(source)
    distinct = [p for k, p in enumerate(found) if not any(same_file(p, q) for q in found[:k])]
    if len(distinct) > 1:
        names = ", ".join(p.name for p in distinct)
        raise ValueError(f"{str(source)!r}: {len(distinct)} SRT files beside it ({names}); keep one")
    return distinct[0] if distinct else None


def input_folders(inputs: Sequence[Path]) -> Dict[Path, str]:
    """The output folder of each input, relative to `OUT`: "." for a run of one input (today's layout: the files
    straight in `OUT`), else the input's stem, made distinct by `maritime_sod.outputs.output_names` (`a.mp4`,
    `a.mov` -> `a__mp4`, `a__mov`; `x/a.mp4`, `y/a.mp4` -> `a__mp4`, `a__mp4__2`).

    Raises:
        ValueError: a folder name the run's own files use (`videos.json`, `run.json`, `.shards`, the lock).
    """
    from ..distributed import SHARDS_DIR
    from ..outputs import LOCK_NAME, output_names

    if len(inputs) == 1:
        return {Path(inputs[0]): "."}
    names = output_names(list(inputs), "")
    reserved = {n.casefold() for n in (INDEX_NAME, "run.json", SHARDS_DIR, LOCK_NAME)}
    for p, name in names.items():
        if name.casefold() in reserved:
            raise ValueError(f"{_INPUT} {str(p)!r}: its output folder would be OUT/{name}, a name the run's own "
                             "files use; rename the input")
    return names


def _relative(folder: str, name: str) -> str:
    return name if folder == "." else f"{folder}/{name}"


def _check_layout(out: Path, folders: Mapping[Path, str], frame_dirs: Sequence[Path]) -> None:
    """Every input's output folder can be one: not an existing file, not a folder of this run's frames."""
    from ..outputs import OutputError, same_file

    for source, folder in folders.items():
        if folder == ".":
            continue
        p = out / folder
        if p.exists() and not p.is_dir():
            raise OutputError(f"--out {str(out)!r}: the output folder of {str(source)!r} would be {str(p)!r}, an "
                              "existing file")
        if p.is_dir() and any(d.is_dir() and same_file(p, d) for d in frame_dirs):
            raise OutputError(f"--out {str(out)!r}: the output folder of {str(source)!r} would be {str(p)!r}, a "
                              "folder of this run's frames; choose another --out")


def _protected(inputs: Sequence[Path], args: argparse.Namespace) -> Tuple[List[Path], List[Path]]:
    """(files no output may overwrite, folders of frames --out may not be)."""
    files = list(inputs) + [Path(p) for p in (args.srt, args.weights) if p]
    if args.srt is None:
        files += [s for p in inputs for s in srt_candidates(p)]
    return files, [p for p in inputs if p.is_dir()]


def _open_input(source: Path, srt: Optional[Path], args: argparse.Namespace):
    """(SRT records or None, FrameSource, camera, note) of one input; raises for an unreadable one."""
    from ..telemetry import read_srt
    from ..video import FrameSource, resolve_video_camera, srt_frame_rate

    records = read_srt(srt) if srt is not None else None  # TelemetryError names the file and line
    fps = args.fps
    if fps is None and records is not None and source.is_dir():
        fps = srt_frame_rate(records)
    frames = FrameSource(source, every=args.every, fps=fps, option=_INPUT)
    camera, note = resolve_video_camera(args.camera, frames.width, frames.height, option="--camera")
    return records, frames, camera, note


def _summary_line(entry: Mapping[str, Any], out: Path) -> str:
    where = out if entry["folder"] == "." else out / entry["folder"]
    written = [Path(r).name for r in entry.get("outputs", [])]
    return (f"{entry['frames']} frame(s), {entry['tracks']} track(s) ({entry['mode']} tracking) -> {where}: "
            + ", ".join(written))


def run(args: argparse.Namespace) -> int:
    from ..distributed import run_sharded, world_size

    if world_size() > 1 and getattr(args, "files", None) is None:  # torchrun: videos over the ranks (issue 16)
        return run_sharded(args, run, SHARDED_TRACK)
    from ..eval.mot import write_mot
    from ..outputs import OutputDir
    from ..video import (build_video_detector, frames_csv, mot_rows, track_video, tracks_csv, tracks_geojson,
                         tracks_kml, tracks_table)
    from ._common import BatchRun, one_line

    check_options(args)
    inputs = list_inputs(args)
    folders = input_folders(inputs)
    mine = list(args.files) if getattr(args, "files", None) is not None else inputs  # a torchrun shard: its inputs
    several = len(inputs) > 1
    device = resolve_device(args.device)
    rescorer = rescorer_option(args.rescorer, args.weights)  # read once, shared by the cameras' detectors
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    protected, frame_dirs = _protected(inputs, args)
    out_path = Path(args.out)
    detectors: Dict[Any, Tuple[Any, float]] = {}
    batch = BatchRun("track", strict=args.strict)
    entries: List[Dict[str, Any]] = []
    total_tracks, modes = 0, {}
    with OutputDir(args.out, inputs=protected, input_dirs=frame_dirs, overwrite_option=None) as out:
        _check_layout(out.path, folders, frame_dirs)
        out.target(INDEX_NAME).unlink(missing_ok=True)  # a failed run must not leave a previous run's index
        try:
            for source in mine:
                folder = folders[source]
                label = f"{source}: " if several else ""
                entry: Dict[str, Any] = {"input": str(source), "srt": None, "folder": folder}

                def attempt(fn):  # one input: its error is the run's; several: skipped (--strict: stop)
                    return fn() if not several else batch.read(source, fn)

                srt = Path(args.srt) if args.srt is not None else None
                if srt is None:  # the input's telemetry: the SRT beside it, if there is one
                    found = attempt(lambda: (srt_beside(source),))
                    if found is None:
                        entries.append({**entry, "status": "skipped", "error": batch.skipped[-1]["error"]})
                        continue
                    srt = found[0]
                    if srt is not None and not several:
                        print(f"telemetry: {srt} (the SRT beside the video; --srt FILE names another)",
                              file=sys.stderr)
                entry["srt"] = None if srt is None else str(srt)
                opened = attempt(lambda: _open_input(source, srt, args))
                if opened is None:
                    entries.append({**entry, "status": "skipped", "error": batch.skipped[-1]["error"]})
                    continue
                records, frames, camera, note = opened
                if note:
                    print(f"{label}note: {note}", file=sys.stderr)
                key = None if camera is None else (camera.name, camera.width, camera.height)
                if key not in detectors:  # built once per camera (the detector's DSS and size prior use it)
                    detectors[key] = build_video_detector(args.weights, policy=args.policy, camera=camera,
                                                          device=device, low_threshold=args.min_score,
                                                          verifier=None if args.no_verify else "default",
                                                          max_tile_side=args.max_tile_side,
                                                          max_stretch=args.max_stretch, rescorer=rescorer)
                detector, operating = detectors[key]
                if args.track_threshold is not None:
                    operating = args.track_threshold
                if args.min_score > operating:
                    raise ValueError(f"--min-score: expected at most the track threshold {operating:g}, got "
                                     f"{args.min_score:g}")
                vout = out if folder == "." else OutputDir(out.path / folder, inputs=protected,
                                                           input_dirs=frame_dirs, lock=False, overwrite_option=None)
                writer = None
                if not args.no_video:
                    writer = TrackVideoWriter(vout.target("tracks.mp4"), frames.fps / frames.every, args.trail)

                def tracked():
                    try:
                        return track_video(frames, detector, srt=records, srt_name=entry["srt"], camera=camera,
                                           operating_threshold=operating, low_threshold=args.min_score,
                                           anchor=args.anchor, altitude_offset_m=args.altitude_offset,
                                           progress=not args.no_progress, on_frame=writer)
                    except BaseException:
                        if writer is not None:
                            writer.discard()
                        raise

                result = attempt(tracked)
                if result is None:
                    entries.append({**entry, "status": "skipped", "error": batch.skipped[-1]["error"]})
                    continue
                written = []
                if writer is not None and writer.finish() is not None:
                    written.append("tracks.mp4")
                vout.write_bytes("tracks.csv", tracks_csv(result).encode())
                vout.write_bytes("frames.csv", frames_csv(result).encode())
                write_mot(vout.target("mot.txt"), mot_rows(result))
                written += ["tracks.csv", "frames.csv", "mot.txt"]
                if result.mode == "ground":
                    vout.write_json("tracks.geojson", tracks_geojson(result), indent=1)
                    vout.write_bytes("tracks.kml", tracks_kml(result).encode())
                    written += list(_MAPS)
                else:
                    for stale in _MAPS:  # a previous run's maps would contradict this one
                        vout.target(stale).unlink(missing_ok=True)
                entry.update({"status": "done", "kind": frames.kind, "mode": result.mode, "reason": result.reason,
                              "camera": None if camera is None else camera.name, "frames": len(result.frames),
                              "tracks": len(result.tracks), "track_threshold": float(operating),
                              "outputs": [_relative(folder, w) for w in written]})
                entries.append(entry)
                batch.done += 1
                total_tracks += len(result.tracks)
                modes[result.mode] = modes.get(result.mode, 0) + 1
                for message in result.messages:
                    print(f"{label}{message}", file=sys.stderr)
                if result.mode != "ground":
                    print(f"{label}no tracks.geojson / tracks.kml written: {result.reason}", file=sys.stderr)
                print(label + _summary_line(entry, out_path))
                print("\n".join(label + line for line in tracks_table(result).split("\n")))
                t = result.timings
                if result.frames:
                    print(f"{label}per frame: detector {t['detector_ms_median']:.1f} ms, georeferencing + tracking "
                          f"{t['overhead_ms_median']:.2f} ms (medians)")
        except KeyboardInterrupt:
            batch.interrupted = True
        except BaseException as exc:
            batch.failed = one_line(exc)
            raise
        finally:  # run.json says how the run ended; the index only when it was not stopped by an error
            if batch.failed is None:
                listed = {e["input"] for e in entries}
                entries += [{"input": str(s), "srt": None, "folder": folders[s], "status": "not_done"}
                            for s in mine if str(s) not in listed]
                out.write_json(INDEX_NAME, entries, indent=1)
            out.write_json("run.json", batch.record(len(mine), index=INDEX_NAME if batch.failed is None else None,
                                                    tracks=total_tracks, modes=modes,
                                                    rescorer=describe_rescorer(args.rescorer, rescorer)), indent=1)
    if several:
        print(f"{batch.done} of {len(mine)} input(s) tracked, {total_tracks} track(s) -> {out_path / INDEX_NAME}")
    batch.report(len(mine), out_path)
    return batch.exit_code()


# ------------------------------------------------------------------------------------------------- torchrun
def _prepare_sharded(args: argparse.Namespace) -> Tuple[List[Path], Any]:
    """`ShardedCommand.prepare` of track: the options, the inputs (sorted), their folders and a locked `OUT`."""
    from ..outputs import OutputDir

    check_options(args)
    inputs = list_inputs(args)
    folders = input_folders(inputs)
    protected, frame_dirs = _protected(inputs, args)
    out = OutputDir(args.out, inputs=protected, input_dirs=frame_dirs, overwrite_option=None)
    try:
        _check_layout(out.path, folders, frame_dirs)
    except BaseException:
        out.close()
        raise
    return inputs, out


def _read_json(path: Path, default: Any) -> Any:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else default


def gather_track_shards(out_dir: Any, inputs: Sequence[Path], shard_dirs: Sequence[Path],
                        statuses: Optional[Sequence[Mapping[str, Any]]] = None) -> Dict[str, Any]:
    """Gather per-rank `track` outputs into the single-process layout of `out_dir`.

    Args:
        out_dir: the `maritime_sod.outputs.OutputDir` of the run.
        inputs: every input of the run, in the single-process order (`list_inputs`).
        shard_dirs: the per-rank folders, each holding a single-process run on its inputs (`videos.json`,
            `run.json` and each input's files under the input's folder of the whole run; nothing for a rank
            without inputs).
        statuses: the ranks' `shard.json` contents, recorded in `run.json`.

    Returns:
        The merged `run.json` record.

    Each input is tracked whole by one rank, so its tracks and ids are those of the one-process run as they are;
    its files move to `OUT/<folder>/` (a previous run's maps removed where this run has none, as one process does)
    and `OUT/videos.json` lists the inputs in the single-process order.

    Raises:
        ValueError: a shard lists an input that is not one of this run's, an input is listed by no shard or by two,
            or a listed file is missing (the output folder must be one every rank sees).
    """
    order = {str(p): i for i, p in enumerate(inputs)}
    entries: List[Tuple[Path, Dict[str, Any]]] = []
    records: List[Dict[str, Any]] = []
    for d in shard_dirs:
        index = _read_json(d / INDEX_NAME, [])
        record = _read_json(d / "run.json", {})
        if record and not (d / INDEX_NAME).is_file():
            raise ValueError(f"{d}: run.json but no {INDEX_NAME} (the output folder must be one every rank can see)")
        entries.extend((d, e) for e in index)
        if record:
            records.append(record)
    listed = [e["input"] for _, e in entries]
    unknown = [x for x in listed if x not in order]
    if unknown:
        raise ValueError(f"shards list inputs that are not inputs of this run: {unknown[:3]}")
    twice = sorted({x for x in listed if listed.count(x) > 1})
    missing = [str(p) for p in inputs if str(p) not in set(listed)]
    if twice or missing:
        raise ValueError(f"the shards do not list every input once (twice: {twice[:3]}, missing: {missing[:3]})")
    entries.sort(key=lambda t: order[t[1]["input"]])
    for d, e in entries:
        for rel in e.get("outputs", []):
            if not (d / rel).is_file():
                raise ValueError(f"{d / rel}: listed in {d / INDEX_NAME} but missing (the output folder must be one "
                                 "every rank can see)")
    for d, e in entries:
        for rel in e.get("outputs", []):
            target = out_dir.target(rel)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(d / rel, target)
        if e["status"] == "done":
            for name in _MAPS:
                rel = _relative(e["folder"], name)
                if rel not in e.get("outputs", []):
                    out_dir.target(rel).unlink(missing_ok=True)
    index = [e for _, e in entries]
    skipped = [{"file": e["input"], "error": e.get("error")} for e in index if e["status"] == "skipped"]
    done = [e for e in index if e["status"] == "done"]
    modes: Dict[str, int] = {}
    for e in done:
        modes[e["mode"]] = modes.get(e["mode"], 0) + 1
    interrupted = any(e["status"] == "not_done" for e in index) or any(r.get("status") == "interrupted"
                                                                     for r in records)
    now = datetime.datetime.now().isoformat(timespec="seconds")
    record: Dict[str, Any] = {
        "command": command_line(),
        "status": "interrupted" if interrupted else "complete_with_skips" if skipped else "complete",
        "inputs": len(inputs), "done": len(done), "skipped": skipped,
        "started": min((r["started"] for r in records if r.get("started")), default=now), "finished": now,
        "index": INDEX_NAME, "tracks": sum(e["tracks"] for e in done), "modes": modes,
        "world_size": len(shard_dirs)}
    if statuses is not None:
        record["ranks"] = [{k: s.get(k) for k in ("rank", "inputs", "code")} for s in statuses]
    out_dir.write_json(INDEX_NAME, index, indent=1)
    out_dir.write_json("run.json", record, indent=1)
    return {**record, "entries": index}


def _gather_sharded(out_dir: Any, inputs: List[Path], statuses: List[Dict[str, Any]], shard_dirs: List[Path],
                    info: Any, args: argparse.Namespace) -> int:
    """`ShardedCommand.gather` of track: `gather_track_shards` and the run's summary."""
    from ._common import BatchRun

    summary = gather_track_shards(out_dir, inputs, shard_dirs, statuses=statuses)
    several = len(inputs) > 1
    for e in summary["entries"]:
        if e["status"] == "done":
            print((f"{e['input']}: " if several else "") + _summary_line(e, out_dir.path))
    batch = BatchRun("track")
    batch.skipped, batch.done = summary["skipped"], summary["done"]
    batch.interrupted = summary["status"] == "interrupted"
    print(f"{summary['done']} of {len(inputs)} input(s) tracked, {summary['tracks']} track(s) -> "
          f"{out_dir.path / INDEX_NAME} ({info.world_size} ranks)")
    batch.report(len(inputs), out_dir.path)
    return batch.exit_code()


#: How `run_sharded` runs track under torchrun (whole inputs per rank; the index is the final file).
SHARDED_TRACK = ShardedCommand("track", _prepare_sharded, _gather_sharded, (INDEX_NAME,))
