"""Drone video in, tracked and georeferenced detections out: a thin composition of telemetry, the detector, geo
and the tracker.

Per processed frame (`VideoTracker.step`):

```
frame (Tensor[3, H, W] uint8 RGB, from a video file or a folder of images: FrameSource)
  + telemetry at the frame's time      maritime_sod.telemetry.telemetry_at (SRT), or the photo's DJI XMP
  -> detector([frame], altitudes=[h], metas=[{"altitude_m": h, "gimbal_pitch": p, "camera": name}])
                                       the altitude picks the DSS scale (AltitudeAwareDetector), boxes in pixels
  -> anchor point of each box          box centre (default) or bottom centre (`anchor="bottom"`)
  -> geo.pixel_to_latlon(pose)         the frame's CameraPose: latitude, longitude, altitude, yaw, pitch, roll
  -> geo.latlon_to_enu(origin)         east/north metres in one frame for the whole video (origin: first pose)
  -> Tracker.update(boxes, scores, labels, positions=east/north, frame=N)
  -> confirmed tracks: filtered east/north -> geo.enu_to_latlon -> rows (frame, track, class, score, box, lat, lon)
```

Anchor. The objects of the sea (swimmers, boats, buoys) lie flat on the water, so the centre of their box is their
position on the sea plane at any pitch; `anchor="bottom"` (the box's bottom centre, the foot point of an upright
object seen obliquely) is there for tall objects such as sailing boats seen at a shallow pitch.

Pose. A frame is georeferenced when its telemetry gives latitude, longitude, an altitude above the sea
(`rel_altitude_m`, the height above the take-off point, plus `altitude_offset_m` for a take-off above sea level),
the gimbal pitch and a yaw (the gimbal's, else the aircraft's heading); roll defaults to 0. The video is tracked
in ground coordinates (metres on the sea: the drone's own motion is removed) when the telemetry gives such a pose
at all, else in pixels (and the reason is in `VideoTrackResult.messages`). In a ground-mode video, a frame without
a pose (after the end of the SRT, or a record missing a field) is not tracked: the tracks coast through it and its
detections are listed with track 0 and the frame's flag.

Frame flags (`FrameInfo.flag`, also a column of the CSV files): "ok" (full pose), "partial" (telemetry without a
full pose; the altitude, when present, still drives DSS), "beyond_srt" / "before_srt" (the frame's time is outside
the SRT, beyond the one record interval `telemetry_at` clamps), "none" (no telemetry for this video).

Tracker defaults (`VideoTracker(tracker=None)`): `maritime_sod.tracking.Tracker` with its thresholds taken from
the detector's operating point (`high_thresh`: tracks start from detections an operator would be shown;
`low_thresh`: weaker ones, down to `DEFAULT_LOW_THRESHOLD`, which the detector of `build_video_detector` keeps, only
continue tracks matched in the previous frame; the rows show every box a confirmed track matched, weak ones
included) and `max_age` in video frames: 10 s in ground mode, where a track's position on the sea stays
meaningful while the object is out of view (a lawn-mower pattern comes back to it), 1 s in pixel mode, where a
lost object's pixel position means nothing once the drone has moved. Frame numbers are the video's (1-based), so
with `every=N` the tracker's motion model counts the skipped frames.

Cost. Georeferencing and tracking take 1-2 ms per frame with a few objects (`VideoTrackResult.timings`;
`python -m benchmarks.descent` measures them on its sweep), next to hundreds of milliseconds for the detector on a
CPU.
"""
from __future__ import annotations

import math
import os
import statistics
import time
import xml.etree.ElementTree as ET
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

from .classes import CLASS_IDS, CLASS_NAMES
from .geo import CameraPose, enu_to_latlon, latlon_to_enu, pixel_to_latlon
from .telemetry import TelemetryError, TelemetryRecord, read_srt, telemetry_at, xmp_record
from .tiling.camera import CAMERAS, Camera, camera_for_image, get_camera
from .tracking import Tracker
from .validation import check_int, check_positive_int

__all__ = [
    "FrameSource",
    "VideoFrame",
    "srt_frame_rate",
    "anchor_points",
    "frame_pose",
    "resolve_video_camera",
    "build_video_detector",
    "TrackRow",
    "FrameInfo",
    "FrameResult",
    "TrackSummary",
    "VideoTracker",
    "default_tracker",
    "VideoTrackResult",
    "track_video",
    "tracks_csv",
    "frames_csv",
    "mot_rows",
    "tracks_geojson",
    "tracks_kml",
    "tracks_table",
    "ANCHORS",
    "FLAGS",
    "DEFAULT_LOW_THRESHOLD",
    "MAX_AGE_GROUND_S",
    "MAX_AGE_PIXEL_S",
]

PathLike = Union[str, os.PathLike]

#: Box points used as an object's position: "center" (default) and "bottom" (bottom centre).
ANCHORS = ("center", "bottom")
#: Values of FrameInfo.flag (see the module docstring).
FLAGS = ("ok", "partial", "beyond_srt", "before_srt", "none")
#: Lowest detection score the video pipeline keeps (the tracker's `low_thresh`).
DEFAULT_LOW_THRESHOLD = 0.1
#: Frame rate assumed for a folder of frames when neither `fps` nor an SRT gives one.
DEFAULT_FOLDER_FPS = 30.0
#: Aspect-ratio difference up to which frames of another size than the camera preset are taken as resized frames.
_ASPECT_TOLERANCE = 0.01
#: `VideoTracker`'s default `Tracker(max_age=...)`, in seconds of video: in ground mode and in pixel mode (module
#: docstring, "Tracker defaults").
MAX_AGE_GROUND_S = 10.0
MAX_AGE_PIXEL_S = 1.0


# ---------------------------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class VideoFrame:
    """One frame: `number` (1-based, the video's numbering), `time_s` ((number - 1) / fps), `image`
    (Tensor[3, H, W] uint8 RGB) and `path` (the image file for a folder of frames, else None)."""

    number: int
    time_s: float
    image: Tensor
    path: Optional[Path] = None


def _check_fps(name: str, value: Any) -> Optional[float]:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: expected a positive number of frames per second, got {value!r}")
    return float(value)


class FrameSource:
    """The frames of a video file (OpenCV VideoCapture) or of a folder of images (sorted by name), every `every`-th.

    Args:
        path: a video file or a folder of images (`maritime_sod.data.image.IMAGE_EXTENSIONS`).
        every: process frames 1, 1 + every, 1 + 2 every, ... (the others are skipped, not decoded in a folder and
            only grabbed in a video).
        fps: frames per second; None: the video's own rate (error if it has none), for a folder
            `DEFAULT_FOLDER_FPS`.
        option: how messages name `path` (the CLI passes "VIDEO_OR_FRAME_DIR").

    Attributes:
        kind ("video" or "folder"), fps, width, height, num_frames (frames in the source; for a video what the
        container says, which may be approximate), files (a folder's image files).

    Iterating yields VideoFrame; `len()` is the number of frames that will be processed.

    Raises:
        FileNotFoundError: no such file or folder.
        ValueError: a file OpenCV cannot read as a video, an empty folder, a frame of another size than the first
            (the message names the file or the frame).
    """

    def __init__(self, path: PathLike, every: int = 1, fps: Optional[float] = None, option: str = "source") -> None:
        from .data.image import IMAGE_EXTENSIONS, load_image, rgb_hwc_to_chw

        self.path = Path(path)
        self.every = int(check_int("every", every, 1, what="a positive integer"))
        self.option = option
        fps = _check_fps("fps", fps)
        self.files: List[Path] = []
        self._first: Optional[Tensor] = None
        if not self.path.exists():
            raise FileNotFoundError(f"{option}: no such file or folder {str(self.path)!r}")
        if self.path.is_dir():
            self.kind = "folder"
            self.files = sorted(p for p in self.path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)
            if not self.files:
                raise ValueError(f"{option} {str(self.path)!r}: expected image files ({', '.join(IMAGE_EXTENSIONS)}) "
                                 "in the folder, got none")
            self._first = load_image(self.files[0], dtype=torch.uint8)
            self.fps = fps if fps is not None else DEFAULT_FOLDER_FPS
            self.num_frames: Optional[int] = len(self.files)
        else:
            import cv2

            self.kind = "video"
            cap = cv2.VideoCapture(str(self.path))
            ok, bgr = cap.read() if cap.isOpened() else (False, None)
            if not ok or bgr is None:
                cap.release()
                raise ValueError(f"{option} {str(self.path)!r}: cannot open it as a video (OpenCV read no frame: "
                                 "not a video file, an unsupported codec or a damaged file)")
            native = cap.get(cv2.CAP_PROP_FPS)
            if fps is None and not (math.isfinite(native) and native > 0):
                cap.release()
                raise ValueError(f"{option} {str(self.path)!r}: the video does not say its frame rate; give fps "
                                 "(--fps)")
            self.fps = fps if fps is not None else float(native)
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            self.num_frames = count if count > 0 else None
            cap.release()
            self._first = rgb_hwc_to_chw(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        self.height, self.width = int(self._first.shape[-2]), int(self._first.shape[-1])

    def __len__(self) -> int:
        if self.num_frames is None:
            raise TypeError("the number of frames of this video is unknown")
        return (self.num_frames + self.every - 1) // self.every

    def _check_size(self, image: Tensor, where: str) -> None:
        h, w = int(image.shape[-2]), int(image.shape[-1])
        if (w, h) != (self.width, self.height):
            raise ValueError(f"{self.option} {str(self.path)!r}: {where} is {w}x{h}, the first frame is "
                             f"{self.width}x{self.height} (every frame must have the same size)")

    def __iter__(self) -> Iterator[VideoFrame]:
        from .data.image import load_image, rgb_hwc_to_chw

        if self.kind == "folder":
            for i in range(0, len(self.files), self.every):
                image = self._first if i == 0 else load_image(self.files[i], dtype=torch.uint8)
                self._check_size(image, f"frame {i + 1} ({self.files[i].name})")
                yield VideoFrame(i + 1, i / self.fps, image, self.files[i])
            return
        import cv2

        cap = cv2.VideoCapture(str(self.path))
        try:
            number = 0
            while True:
                number += 1
                wanted = (number - 1) % self.every == 0
                if wanted:
                    ok, bgr = cap.read()
                    if not ok or bgr is None:
                        return
                    image = rgb_hwc_to_chw(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                    self._check_size(image, f"frame {number}")
                    yield VideoFrame(number, (number - 1) / self.fps, image)
                elif not cap.grab():
                    return
        finally:
            cap.release()


# ---------------------------------------------------------------------------------------------------------------
# Telemetry -> pose, camera
# ---------------------------------------------------------------------------------------------------------------


def frame_pose(record: Optional[TelemetryRecord], altitude_offset_m: float = 0.0
               ) -> Tuple[Optional[CameraPose], List[str]]:
    """The camera pose a telemetry record gives, or None and the names of the missing fields.

    Altitude above the sea = `rel_altitude_m + altitude_offset_m`; yaw = `gimbal_yaw_deg`, else `heading_deg`;
    roll = `gimbal_roll_deg`, else 0.

    Returns:
        (CameraPose or None, missing): `missing` lists what is absent ("latitude/longitude", "altitude",
        "gimbal pitch", "yaw"), or says why a value is unusable (an altitude <= 0).
    """
    if record is None:
        return None, ["telemetry"]
    missing = []
    if record.latitude is None or record.longitude is None:
        missing.append("latitude/longitude")
    alt = None if record.rel_altitude_m is None else record.rel_altitude_m + altitude_offset_m
    if alt is None:
        missing.append("altitude")
    elif not alt > 0:
        missing.append(f"a positive altitude (got {alt:g} m)")
    if record.gimbal_pitch_deg is None:
        missing.append("gimbal pitch")
    yaw = record.gimbal_yaw_deg if record.gimbal_yaw_deg is not None else record.heading_deg
    if yaw is None:
        missing.append("yaw")
    if missing:
        return None, missing
    pitch = max(-90.0, min(90.0, float(record.gimbal_pitch_deg)))
    roll = record.gimbal_roll_deg if record.gimbal_roll_deg is not None else 0.0
    return CameraPose(record.latitude, record.longitude, float(alt), yaw_deg=float(yaw), pitch_deg=pitch,
                      roll_deg=max(-180.0, min(180.0, float(roll)))), []


def resolve_video_camera(camera: Union[str, Camera, None], width: int, height: int,
                         option: str = "camera") -> Tuple[Optional[Camera], Optional[str]]:
    """The camera for frames of `width` x `height`, and a note when frames and preset differ in size.

    A preset of the same aspect ratio (within 1 %) as the frames is taken as the camera that recorded them
    resized (same field of view, `Camera.with_size`); another aspect ratio is an error (a crop of the sensor has
    another field of view). None: guessed from the size (`camera_for_image`), possibly None.

    Raises:
        ValueError: an unknown preset name, or frames of another aspect ratio than the preset (one line naming
            `option`, both sizes and both ratios).
    """
    if camera is None:
        return camera_for_image(width, height), None
    cam = get_camera(camera) if isinstance(camera, str) else camera
    if not isinstance(cam, Camera):
        raise ValueError(f"{option}: expected a camera preset name or a Camera, got {type(camera).__name__}")
    if (cam.width, cam.height) == (width, height) or (cam.height, cam.width) == (width, height):
        return cam.with_size(width, height), None
    ratio, preset = width / height, max(cam.width, cam.height) / min(cam.width, cam.height)
    frame_ratio = max(width, height) / min(width, height)
    if abs(frame_ratio - preset) > _ASPECT_TOLERANCE * preset:
        raise ValueError(f"{option} {cam.name}: the frames are {width}x{height} (aspect {ratio:.3f}) but the preset "
                         f"is {cam.width}x{cam.height} (aspect {cam.width / cam.height:.3f}); a crop of the sensor has "
                         "another field of view: register a camera for these frames")
    note = (f"the frames are {width}x{height}, {option} {cam.name} is {cam.width}x{cam.height}: taken as resized "
            f"frames of that camera (same {cam.hfov_deg:g} deg field of view)")
    return cam.with_size(width, height), note


def build_video_detector(weights: Optional[PathLike] = None, policy: str = "dss_v2",
                         camera: Union[str, Camera, None] = None, device: Optional[Union[str, torch.device]] = None,
                         low_threshold: float = DEFAULT_LOW_THRESHOLD, tile_size: int = 640, overlap: float = 0.2,
                         batch_size: Optional[int] = None, max_stretch: Optional[float] = None,
                         verifier: Any = "default", max_tile_side: Optional[int] = None,
                         rescorer: Any = "auto") -> Tuple[torch.nn.Module, float]:
    """The detector of `maritime-sod track` and the score from which its tracks start.

    `AltitudeAwareDetector(SlicedDetector(...), policy, camera)` with the settings of `maritime-sod detect` (640 px
    tiles, 20 % overlap, fitted with `max_stretch` (None: `maritime_sod.models.pipeline.DEFAULT_MAX_STRETCH`), or
    the fewest tiles of at most `max_tile_side` px when it is given: `maritime_sod.models.pipeline.tiling_options`),
    tiles per model call chosen for the device unless `batch_size` is given
    (`maritime_sod.models.core.windows_per_call`), the checkpoint's BatchNorm folded into its convs
    (`maritime_sod.models.factory.fold_batchnorm`), NMS at IoU 0.3, the metric size prior, the zoom verification
    unless `verifier=None`, the candidate classifier's re-scoring (`maritime_sod.models.rescore`; "auto", the
    default: the shipped rescorer when `weights` is the shipped detector, else none; None: off), class-agnostic merging
    (one box per object, for the tracker) and every box down to `low_threshold` kept (before the verification's
    re-scoring).

    Returns:
        (detector, track threshold): the score from which `VideoTracker` starts tracks: the rescorer's
        `track_threshold` when a rescorer is given and stores one (chosen on validation flights), else its
        calibrated operating threshold when it stores one, else the threshold stored in the checkpoint by
        `maritime-sod calibrate-detector`, else `maritime_sod.models.pipeline.FALLBACK_THRESHOLD`.
    """
    from .models import AltitudeAwareDetector, SlicedDetector
    from .models.checkpoint import default_weights_path, load_checkpoint
    from .models.pipeline import DEFAULT_MERGE_IOU, FALLBACK_THRESHOLD, stored_operating_threshold, tiling_options

    if isinstance(low_threshold, bool) or not isinstance(low_threshold, (int, float)) or not 0 <= low_threshold <= 1:
        raise ValueError(f"low_threshold: expected a number in [0, 1], got {low_threshold!r}")
    from .models.rescore import auto_rescorer, resolve_rescorer

    rescorer = resolve_rescorer(auto_rescorer(rescorer, weights))
    # the pipeline's own copy, for inference only: folded
    model, ckpt = load_checkpoint(default_weights_path() if weights is None else weights, device=device,
                                  fold_batchnorm=True)
    stored = stored_operating_threshold(ckpt)
    if rescorer is not None:  # its track threshold, else its operating threshold, else the checkpoint's
        stored = next((t for t in (rescorer.track_threshold, rescorer.operating_threshold) if t is not None), stored)
    operating = float(stored if stored is not None else FALLBACK_THRESHOLD)
    low = min(float(low_threshold), operating)
    if hasattr(model, "score_thresh"):
        model.score_thresh = min(float(model.score_thresh), low)
    sliced = SlicedDetector(model, tile_size=tile_size, overlap=overlap, batch_size=batch_size, merge="nms",
                            match_metric="iou", match_threshold=DEFAULT_MERGE_IOU, class_agnostic=True,
                            score_threshold=low,
                            **tiling_options(max_stretch, max_tile_side))
    return AltitudeAwareDetector(sliced, policy=policy, camera=camera, verifier=verifier,
                                 rescorer=rescorer), operating


# ---------------------------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackRow:
    """One tracked (or, with `track_id` 0, untracked) detection in one frame.

    Attributes:
        frame, time_s: the frame.
        track_id: >= 1; 0 for a detection of a frame that could not be tracked (see the module docstring).
        label: class id (the track's vote); score: the detection's score.
        box: (x1, y1, x2, y2) in pixels: a tracked row's is the track's box (the detection's centre with the
            track's smoothed width and height, `Tracker(box_smoothing=...)`), an untracked row's the detection's.
        lat, lon: the track's filtered position (WGS84 degrees), None in pixel mode or untracked.
        east_m, north_m: the same in metres from `VideoTrackResult.origin`, None likewise.
        flag: the frame's flag.
    """

    frame: int
    time_s: float
    track_id: int
    label: int
    score: float
    box: Tuple[float, float, float, float]
    lat: Optional[float]
    lon: Optional[float]
    east_m: Optional[float]
    north_m: Optional[float]
    flag: str


@dataclass
class FrameInfo:
    """What happened in one processed frame (also a row of frames.csv).

    Attributes:
        frame, time_s, flag; datetime: the telemetry's wall-clock time (or None); pose: CameraPose or None;
        altitude_m: the altitude given to the detector (None: unknown); detections, tracked: counts;
        detector_ms, georef_ms, tracker_ms: wall time of each stage.
    """

    frame: int
    time_s: float
    flag: str
    datetime: Any = None
    pose: Optional[CameraPose] = None
    altitude_m: Optional[float] = None
    detections: int = 0
    tracked: int = 0
    detector_ms: float = 0.0
    georef_ms: float = 0.0
    tracker_ms: float = 0.0


@dataclass
class FrameResult:
    """`VideoTracker.step` output: the frame's info, its rows and the raw detections (numpy, pixels)."""

    info: FrameInfo
    rows: List[TrackRow]
    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    camera: Optional[Camera] = None


@dataclass
class TrackSummary:
    """One track over the video.

    Attributes:
        track_id, label (the tracker's final class vote), best_score.
        first_frame, last_frame, first_time_s, last_time_s: when it was matched first and last.
        first_datetime, last_datetime: the telemetry's wall-clock times of those frames (None without).
        hits: frames in which it was matched.
        points: (frame, time_s, lat, lon) of each match (lat/lon None in pixel mode).
    """

    track_id: int
    label: int
    best_score: float
    first_frame: int
    last_frame: int
    first_time_s: float
    last_time_s: float
    hits: int
    points: List[Tuple[int, float, Optional[float], Optional[float]]] = field(default_factory=list)
    first_datetime: Any = None
    last_datetime: Any = None

    @property
    def class_name(self) -> str:
        return CLASS_NAMES.get(self.label, str(self.label))

    @property
    def last_position(self) -> Optional[Tuple[float, float]]:
        """(lat, lon) of the last match, or None in pixel mode."""
        for _, _, lat, lon in reversed(self.points):
            if lat is not None:
                return lat, lon
        return None


def _check_anchor(anchor: str) -> str:
    if anchor not in ANCHORS:
        raise ValueError(f"anchor: expected one of {list(ANCHORS)}, got {anchor!r}")
    return anchor


def anchor_points(boxes: np.ndarray, anchor: str = "center") -> Tuple[np.ndarray, np.ndarray]:
    """(u, v) of each box's anchor: ndarray[N, 4] boxes -> two ndarray[N] (continuous pixels)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    u = 0.5 * (b[:, 0] + b[:, 2])
    v = 0.5 * (b[:, 1] + b[:, 3]) if _check_anchor(anchor) == "center" else b[:, 3]
    return u, v


def default_tracker(operating_threshold: float = 0.4, low_threshold: float = DEFAULT_LOW_THRESHOLD,
                    fps: float = 30.0, georeference: bool = True, **options: Any) -> Tracker:
    """The tracker `VideoTracker(tracker=None)` uses (module docstring, "Tracker defaults").

    Args:
        operating_threshold: `high_thresh`: detections at or above it start tracks.
        low_threshold: `low_thresh` = min(low_threshold, operating_threshold).
        fps: the video's frame rate: `max_age` = `MAX_AGE_GROUND_S` (ground) or `MAX_AGE_PIXEL_S` (pixel) seconds
            of frames, at least 1.
        georeference: ground mode (True) or pixel mode.
        **options: any other `Tracker` argument (for instance `assignment="max_matches"`), passed as it is.

    Returns:
        Tracker.
    """
    fps = _check_fps("fps", fps)
    if fps is None:
        raise ValueError("fps: expected a positive number of frames per second, got None")
    for name, value in (("operating_threshold", operating_threshold), ("low_threshold", low_threshold)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
            raise ValueError(f"{name}: expected a number in [0, 1], got {value!r}")
    age_s = MAX_AGE_GROUND_S if georeference else MAX_AGE_PIXEL_S
    return Tracker(high_thresh=float(operating_threshold), low_thresh=min(float(low_threshold),
                                                                          float(operating_threshold)),
                   max_age=max(1, int(round(age_s * fps))), space="ground" if georeference else "pixel", **options)


class VideoTracker:
    """Detect, georeference and track frame by frame (see the module docstring).

    Args:
        detector: `detector(images, altitudes=[...], metas=[...]) -> [dict(boxes, scores, labels)]`, boxes in the
            frame's pixels (AltitudeAwareDetector, FieldDetector, TwoStageDetector; wrap any other callable).
        camera: the Camera of the frames (already at their size: `resolve_video_camera`); required to
            georeference, optional otherwise (its name goes into the detector's meta).
        georeference: track in ground coordinates (frames need a pose) or in pixels.
        tracker: a `maritime_sod.tracking.Tracker` (its settings are used as they are); None: the defaults of the
            module docstring, with `high_thresh` = `operating_threshold`.
        operating_threshold: detections above it start tracks (default tracker only).
        low_threshold: weaker detections down to it continue tracks (default tracker only).
        fps: the video's frame rate (for the default tracker's `max_age`).
        anchor: "center" or "bottom".
        altitude_offset_m: added to the telemetry's height above take-off to get the altitude above the sea.

    Attributes:
        origin: (lat, lon) of the east/north metres (the first pose), or None before it.
    """

    def __init__(self, detector: Callable[..., List[Mapping[str, Tensor]]], camera: Optional[Camera] = None,
                 georeference: bool = True, tracker: Optional[Tracker] = None, operating_threshold: float = 0.4,
                 low_threshold: float = DEFAULT_LOW_THRESHOLD, fps: float = 30.0, anchor: str = "center",
                 altitude_offset_m: float = 0.0) -> None:
        if not callable(detector):
            raise ValueError(f"detector: expected a callable detector, got {type(detector).__name__}")
        if camera is not None and not isinstance(camera, Camera):
            raise ValueError(f"camera: expected a Camera or None, got {type(camera).__name__}")
        if georeference and camera is None:
            raise ValueError("camera: expected a Camera to georeference the frames, got None")
        if tracker is not None and not isinstance(tracker, Tracker):
            raise ValueError(f"tracker: expected a maritime_sod.tracking.Tracker or None, got {type(tracker).__name__}")
        fps = _check_fps("fps", fps)
        if isinstance(altitude_offset_m, bool) or not isinstance(altitude_offset_m, (int, float)) or \
                not math.isfinite(altitude_offset_m):
            raise ValueError(f"altitude_offset_m: expected a finite number of metres, got {altitude_offset_m!r}")
        self.detector = detector
        self.camera = camera
        self.georeference = bool(georeference)
        self.anchor = _check_anchor(anchor)
        self.altitude_offset_m = float(altitude_offset_m)
        if tracker is None:
            tracker = default_tracker(operating_threshold, low_threshold, fps, self.georeference)
        self.tracker = tracker
        self.origin: Optional[Tuple[float, float]] = None
        self._tracks: "OrderedDict[int, TrackSummary]" = OrderedDict()
        self._labels: Dict[int, Tuple[int, float]] = {}

    # -----------------------------------------------------------------------------------------------------------
    def _meta(self, record: Optional[TelemetryRecord], altitude: Optional[float]) -> Dict[str, Any]:
        meta: Dict[str, Any] = {}
        if altitude is not None:
            meta["altitude_m"] = altitude
        if record is not None and record.gimbal_pitch_deg is not None:
            meta["gimbal_pitch"] = float(record.gimbal_pitch_deg)
        if self.camera is not None and self.camera.name in CAMERAS:
            meta["camera"] = self.camera.name
        return meta

    def step(self, number: int, image: Tensor, record: Optional[TelemetryRecord] = None,
             time_s: Optional[float] = None, flag: Optional[str] = None) -> FrameResult:
        """Process one frame.

        Args:
            number: the frame's number (1-based, increasing).
            image (Tensor[3, H, W] uint8 RGB): the frame.
            record: its telemetry (None: none).
            time_s: its video time (default: 0).
            flag: its flag (default: "ok" with a full pose, "partial" with telemetry, else "none").

        Returns:
            FrameResult.
        """
        pose, _ = frame_pose(record, self.altitude_offset_m)
        if flag is None:
            flag = "ok" if pose is not None else ("partial" if record is not None else "none")
        if flag not in FLAGS:
            raise ValueError(f"flag: expected one of {list(FLAGS)}, got {flag!r}")
        altitude = None
        if record is not None and record.rel_altitude_m is not None:
            a = record.rel_altitude_m + self.altitude_offset_m
            altitude = float(a) if a > 0 else None
        h, w = int(image.shape[-2]), int(image.shape[-1])
        t0 = time.perf_counter()
        pred = self.detector([image], altitudes=[altitude], metas=[self._meta(record, altitude)])[0]
        boxes = pred["boxes"].detach().cpu().double().numpy().reshape(-1, 4)
        scores = pred["scores"].detach().cpu().double().numpy().reshape(-1)
        labels = pred["labels"].detach().cpu().numpy().astype(np.int64).reshape(-1)
        t1 = time.perf_counter()
        info = FrameInfo(number, 0.0 if time_s is None else float(time_s), flag,
                         None if record is None else record.datetime, pose, altitude, int(boxes.shape[0]))
        rows: List[TrackRow] = []
        georef_s = 0.0
        if self.georeference:
            if pose is None:  # coast through the frame; list its detections untracked
                t2 = time.perf_counter()
                self.tracker.update(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 2)), number)
                t3 = time.perf_counter()
                rows = [TrackRow(number, info.time_s, 0, int(c), float(s), tuple(map(float, b)), None, None, None,
                                 None, flag) for b, s, c in zip(boxes, scores, labels)]
            else:
                if self.origin is None:
                    self.origin = (pose.latitude, pose.longitude)
                u, v = anchor_points(boxes, self.anchor)
                lat, lon = pixel_to_latlon(u, v, width=w, height=h, hfov_deg=self.camera.hfov_deg,
                                           latitude=pose.latitude, longitude=pose.longitude, **pose.attitude,
                                           above_horizon="nan")
                east, north = latlon_to_enu(lat, lon, *self.origin)
                pos = np.stack([np.asarray(east), np.asarray(north)], axis=1).reshape(-1, 2)
                ok = np.isfinite(pos).all(1)
                t2 = time.perf_counter()
                out = self.tracker.update(boxes[ok], scores[ok], labels[ok], pos[ok], number)
                t3 = time.perf_counter()
                en = out["positions"].numpy()
                tlat, tlon = enu_to_latlon(en[:, 0], en[:, 1], *self.origin)
                rows = self._rows(number, info.time_s, out, np.atleast_1d(tlat), np.atleast_1d(tlon), en, flag)
                rows += [TrackRow(number, info.time_s, 0, int(c), float(s), tuple(map(float, b)), None, None, None,
                                  None, flag) for b, s, c in zip(boxes[~ok], scores[~ok], labels[~ok])]
                georef_s = (t2 - t1) + (time.perf_counter() - t3)
        else:
            t2 = time.perf_counter()
            out = self.tracker.update(boxes, scores, labels, frame=number)
            t3 = time.perf_counter()
            rows = self._rows(number, info.time_s, out, None, None, None, flag)
        self._collect(rows, info)
        info.tracked = sum(1 for r in rows if r.track_id > 0)
        info.detector_ms = 1000.0 * (t1 - t0)
        info.georef_ms = 1000.0 * georef_s
        info.tracker_ms = 1000.0 * (t3 - t2)
        return FrameResult(info, rows, boxes, scores, labels, self.camera)

    def _rows(self, number: int, time_s: float, out: Mapping[str, Tensor], lat, lon, en, flag: str) -> List[TrackRow]:
        ids = out["track_ids"].tolist()
        boxes = out["boxes"].double().tolist()
        scores = out["scores"].double().tolist()
        labels = out["labels"].tolist()
        rows = []
        for k, (i, b, s, c) in enumerate(zip(ids, boxes, scores, labels)):
            if lat is None:
                rows.append(TrackRow(number, time_s, int(i), int(c), float(s), tuple(b), None, None, None, None, flag))
            else:
                rows.append(TrackRow(number, time_s, int(i), int(c), float(s), tuple(b), float(lat[k]), float(lon[k]),
                                     float(en[k, 0]), float(en[k, 1]), flag))
        return rows

    def _collect(self, rows: Sequence[TrackRow], info: FrameInfo) -> None:
        for r in rows:
            if r.track_id <= 0:
                continue
            t = self._tracks.get(r.track_id)
            if t is None:
                t = TrackSummary(r.track_id, r.label, r.score, r.frame, r.frame, r.time_s, r.time_s, 0,
                                 first_datetime=info.datetime)
                self._tracks[r.track_id] = t
            t.label = r.label
            t.best_score = max(t.best_score, r.score)
            t.last_frame, t.last_time_s, t.last_datetime = r.frame, r.time_s, info.datetime
            t.hits += 1
            t.points.append((r.frame, r.time_s, r.lat, r.lon))
        for state in self.tracker.pop_finished():  # the tracker's final vote and best score of ended tracks
            self._labels[state.track_id] = (state.label, state.best_score)

    def summaries(self) -> List[TrackSummary]:
        """Every track seen so far, by id, with the tracker's final class vote and best score."""
        for state in self.tracker.summaries():
            self._labels[state.track_id] = (state.label, state.best_score)
        out = []
        for tid, t in self._tracks.items():
            if tid in self._labels:
                t.label, best = self._labels[tid]
                t.best_score = max(t.best_score, float(best))
            out.append(t)
        return sorted(out, key=lambda s: s.track_id)


@dataclass
class VideoTrackResult:
    """What `track_video` returns.

    Attributes:
        mode: "ground" or "pixel".
        rows: every TrackRow, in frame order.
        frames: one FrameInfo per processed frame.
        tracks: one TrackSummary per track.
        origin: (lat, lon) of the east/north metres, None in pixel mode.
        camera: the Camera of the frames (None if unknown).
        source: dict(path, kind, fps, width, height, every, num_frames).
        messages: notes and warnings for the user (why pixel mode, frames beyond the SRT, camera size).
        operating_threshold: the tracker's `high_thresh`.
        reason: why the video was tracked in pixels (None in ground mode).
    """

    mode: str
    rows: List[TrackRow]
    frames: List[FrameInfo]
    tracks: List[TrackSummary]
    origin: Optional[Tuple[float, float]]
    camera: Optional[Camera]
    source: Dict[str, Any]
    messages: List[str] = field(default_factory=list)
    operating_threshold: Optional[float] = None
    reason: Optional[str] = None

    @property
    def timings(self) -> Dict[str, float]:
        """Median and mean milliseconds per processed frame of the detector, the georeferencing, the tracker and
        of georeferencing + tracking together (keys `detector_ms_median`, ..., `overhead_ms_mean`)."""
        out: Dict[str, float] = {}
        if not self.frames:
            return out
        series = {
            "detector_ms": [f.detector_ms for f in self.frames],
            "georef_ms": [f.georef_ms for f in self.frames],
            "tracker_ms": [f.tracker_ms for f in self.frames],
            "overhead_ms": [f.georef_ms + f.tracker_ms for f in self.frames],
        }
        for key, values in series.items():
            out[key.replace("_ms", "_ms_median")] = float(statistics.median(values))
            out[key.replace("_ms", "_ms_mean")] = float(sum(values) / len(values))
        return out


def _srt_interval(records: Sequence[TelemetryRecord]) -> Optional[float]:
    durations = [r.end_s - r.start_s for r in records if r.end_s > r.start_s]
    return statistics.median(durations) if durations else None


def srt_frame_rate(records: Sequence[TelemetryRecord]) -> Optional[float]:
    """Records per second of an SRT (1 / the median record duration), or None: the frame rate of a folder of
    frames extracted one per record."""
    step = _srt_interval(records)
    return None if step is None else 1.0 / step


def track_video(source: Union[PathLike, FrameSource], detector: Callable[..., List[Mapping[str, Tensor]]], *,
                srt: Union[PathLike, Sequence[TelemetryRecord], None] = None, srt_name: Optional[str] = None,
                camera: Union[str, Camera, None] = None,
                every: int = 1, fps: Optional[float] = None, tracker: Optional[Tracker] = None,
                operating_threshold: float = 0.4, low_threshold: float = DEFAULT_LOW_THRESHOLD,
                anchor: str = "center", altitude_offset_m: float = 0.0, use_xmp: bool = True,
                progress: bool = False, on_frame: Optional[Callable[[VideoFrame, FrameResult], None]] = None,
                option: str = "source") -> VideoTrackResult:
    """Track a drone video (or a folder of frames) with its telemetry.

    Args:
        source: a video file, a folder of frames, or a FrameSource.
        detector: as in VideoTracker (e.g. from `build_video_detector`).
        srt: a DJI SRT file (read with `read_srt`) or its records; None: no SRT (a folder's photos may carry
            DJI XMP instead, see `use_xmp`).
        srt_name: how messages name the SRT (default: its path, or "the telemetry" for records).
        camera: a preset name or Camera for the frames (`resolve_video_camera`); None: guessed from the frame size.
        every: process every N-th frame (a FrameSource given as `source` keeps its own).
        fps: frame rate; None: the video's, for a folder one frame per SRT record (else `DEFAULT_FOLDER_FPS`); a
            FrameSource keeps its own.
        tracker, operating_threshold, low_threshold, anchor, altitude_offset_m: as in VideoTracker.
        use_xmp: for a folder without an SRT, read each photo's DJI XMP telemetry.
        progress: progress with fps and ETA on stderr.
        on_frame: called with (VideoFrame, FrameResult) after each processed frame (drawing, writing a video).
        option: how messages name `source`.

    Returns:
        VideoTrackResult.

    Raises:
        FileNotFoundError, ValueError (TelemetryError): unreadable source or SRT, a camera preset of another
        aspect ratio than the frames (messages name the file or option).
    """
    from .utils.progress import progress as progress_bar

    messages: List[str] = []
    records: Optional[List[TelemetryRecord]] = None
    if srt is not None:
        if isinstance(srt, (str, os.PathLike)):
            srt_name = srt_name or str(srt)
            records = read_srt(srt)
        else:
            records = list(srt)
            srt_name = srt_name or "the telemetry"
            if not records or not all(isinstance(r, TelemetryRecord) for r in records):
                raise ValueError("srt: expected a file path or a non-empty sequence of TelemetryRecord")
    if isinstance(source, FrameSource):
        frames = source
    else:
        folder_fps = fps
        if fps is None and records is not None and Path(source).is_dir():
            folder_fps = srt_frame_rate(records)
        frames = FrameSource(source, every=every, fps=folder_fps, option=option)
    cam, note = resolve_video_camera(camera, frames.width, frames.height)
    if note:
        messages.append(note)
    use_xmp = bool(use_xmp) and records is None and frames.kind == "folder"
    # ground or pixel mode, decided before the first frame
    georeference, reason = False, None
    if records is not None:
        poses = [frame_pose(r, altitude_offset_m) for r in records]
        if any(p is not None for p, _ in poses):
            georeference = True
        else:
            missing = sorted({m for _, ms in poses for m in ms})
            reason = f"{srt_name} gives no {', no '.join(missing)}"
    elif use_xmp:
        try:
            first = xmp_record(frames.files[0])
        except TelemetryError as exc:
            first, reason = None, f"the first frame's DJI XMP cannot be read ({exc})"
        if first is not None:
            pose, missing = frame_pose(first, altitude_offset_m)
            georeference = pose is not None
            if pose is None:
                reason = f"the frames' DJI XMP gives no {', no '.join(missing)}"
        elif reason is None:
            use_xmp = False
    if georeference and cam is None:
        georeference = False
        reason = (f"no camera preset matches {frames.width}x{frames.height} frames (pass the camera: --camera) to "
                  "turn pixels into positions")
    if not georeference:
        if reason is None:
            reason = "no telemetry (no SRT" + (", and the frames carry no DJI XMP)" if frames.kind == "folder"
                                               else ")")
        messages.append(f"pixel tracks only: {reason}; tracks are not georeferenced")
    vt = VideoTracker(detector, camera=cam, georeference=georeference, tracker=tracker,
                      operating_threshold=operating_threshold, low_threshold=low_threshold, fps=frames.fps,
                      anchor=anchor, altitude_offset_m=altitude_offset_m)
    rows: List[TrackRow] = []
    infos: List[FrameInfo] = []
    xmp_bad = 0
    iterator: Any = iter(frames)
    if progress:
        try:
            total: Optional[int] = len(frames)
        except TypeError:
            total = None
        iterator = progress_bar(iterator, total=total, desc="track", force=True)
    for frame in iterator:
        record, flag = None, None
        if records is not None:
            try:
                record = telemetry_at(records, frame.time_s)
            except ValueError:
                flag = "beyond_srt" if frame.time_s > records[-1].start_s else "before_srt"
        elif use_xmp:
            try:
                record = xmp_record(frame.path)
            except TelemetryError:
                xmp_bad += 1
        if record is None and flag is None:
            flag = "none" if records is None and not use_xmp else "partial"
        result = vt.step(frame.number, frame.image, record, frame.time_s, flag)
        rows.extend(result.rows)
        infos.append(result.info)
        if on_frame is not None:
            on_frame(frame, result)
    if xmp_bad:
        messages.append(f"warning: {xmp_bad} frame(s) have unreadable DJI XMP and were not georeferenced")
    for flag, where in (("before_srt", "starts at {:.2f} s, after"), ("beyond_srt", "ends at {:.2f} s, before")):
        late = [f.frame for f in infos if f.flag == flag]
        if late:
            edge = records[0].start_s if flag == "before_srt" else max(r.end_s for r in records)
            span = f"frame {late[0]}" if len(late) == 1 else f"frames {late[0]}-{late[-1]}"
            messages.append(
                f"warning: {srt_name} {where.format(edge)} the video's {span}: "
                f"{len(late)} frame(s) without telemetry, flagged {flag} in tracks.csv and frames.csv"
                + (" and not tracked on the sea" if georeference else ""))
    src = {"path": str(frames.path), "kind": frames.kind, "fps": frames.fps, "width": frames.width,
           "height": frames.height, "every": frames.every, "num_frames": frames.num_frames}
    return VideoTrackResult("ground" if georeference else "pixel", rows, infos, vt.summaries(), vt.origin, cam, src,
                            messages, float(vt.tracker.high_thresh), None if georeference else reason)


# ---------------------------------------------------------------------------------------------------------------
# Output formats
# ---------------------------------------------------------------------------------------------------------------


def _num(v: Optional[float], fmt: str) -> str:
    return "" if v is None else format(v, fmt)


#: Columns of tracks.csv.
TRACK_COLUMNS = ("frame", "time_s", "track", "class_id", "class", "score", "x1", "y1", "x2", "y2", "lat", "lon",
                 "east_m", "north_m", "flag")
#: Columns of frames.csv.
FRAME_COLUMNS = ("frame", "time_s", "flag", "datetime", "latitude", "longitude", "altitude_m", "yaw_deg",
                 "pitch_deg", "detections", "tracked", "detector_ms", "georef_ms", "tracker_ms")


def tracks_csv(result: VideoTrackResult) -> str:
    """tracks.csv: a header (`TRACK_COLUMNS`) and one line per TrackRow (track 0: untracked; lat/lon empty in
    pixel mode)."""
    lines = [",".join(TRACK_COLUMNS)]
    for r in result.rows:
        lines.append(",".join([
            str(r.frame), f"{r.time_s:.3f}", str(r.track_id), str(r.label), CLASS_NAMES.get(r.label, str(r.label)),
            f"{r.score:.4f}", *(f"{v:.2f}" for v in r.box), _num(r.lat, ".8f"), _num(r.lon, ".8f"),
            _num(r.east_m, ".3f"), _num(r.north_m, ".3f"), r.flag]))
    return "\n".join(lines) + "\n"


def _clock(seconds: float) -> str:
    minutes, rest = divmod(max(0.0, float(seconds)), 60.0)
    return f"{int(minutes):02d}:{rest:04.1f}"


def _latlon_text(lat: float, lon: float) -> str:
    return f"{abs(lat):.6f} {'N' if lat >= 0 else 'S'}, {abs(lon):.6f} {'E' if lon >= 0 else 'W'}"


def tracks_table(result: VideoTrackResult, limit: Optional[int] = 20) -> str:
    """The tracks as an operator reads them: one line per track, swimmers first, then by best score; each with its
    class, when it was seen (video time, mm:ss.s), the frames it was matched in, its best score and its last
    position (WGS84 degrees; "-" in pixel mode). At most `limit` tracks (None: all), then a line counting the
    others; "no tracks" when there is none.

    Example (ground mode)::

        track  class      seen             frames  best  last position
            2  swimmer    00:00.1-00:01.1      11  0.81  63.469955 N, 10.380178 E
    """
    limit = check_positive_int("limit", limit, allow_none=True)
    if not result.tracks:
        return "no tracks"
    ordered = sorted(result.tracks, key=lambda t: (t.label != CLASS_IDS["swimmer"], -t.best_score, t.track_id))
    shown = ordered if limit is None else ordered[:limit]
    width = max(len("class"), *(len(t.class_name) for t in shown))
    lines = [f"{'track':>5}  {'class':<{width}}  {'seen':<15}  {'frames':>6}  {'best':>4}  last position"]
    for t in shown:
        pos = t.last_position
        lines.append(f"{t.track_id:>5}  {t.class_name:<{width}}  "
                     f"{_clock(t.first_time_s) + '-' + _clock(t.last_time_s):<15}  {t.hits:>6}  "
                     f"{t.best_score:.2f}  {'-' if pos is None else _latlon_text(*pos)}")
    if len(ordered) > len(shown):
        lines.append(f"... and {len(ordered) - len(shown)} more track(s) (all in tracks.csv)")
    return "\n".join(lines)


def frames_csv(result: VideoTrackResult) -> str:
    """frames.csv: one line per processed frame (`FRAME_COLUMNS`)."""
    lines = [",".join(FRAME_COLUMNS)]
    for f in result.frames:
        p = f.pose
        lines.append(",".join([
            str(f.frame), f"{f.time_s:.3f}", f.flag, "" if f.datetime is None else f.datetime.isoformat(),
            _num(None if p is None else p.latitude, ".8f"), _num(None if p is None else p.longitude, ".8f"),
            _num(f.altitude_m, ".3f"), _num(None if p is None else p.yaw_deg, ".2f"),
            _num(None if p is None else p.pitch_deg, ".2f"), str(f.detections), str(f.tracked),
            f"{f.detector_ms:.2f}", f"{f.georef_ms:.3f}", f"{f.tracker_ms:.3f}"]))
    return "\n".join(lines) + "\n"


def mot_rows(result: VideoTrackResult) -> np.ndarray:
    """The tracked rows as MOTChallenge rows for `maritime_sod.eval.mot.write_mot` / `evaluate_mot`:
    ndarray[N, 7] (frame, track, x1, y1, x2, y2, score); untracked detections (track 0) are left out."""
    rows = [(r.frame, r.track_id, *r.box, r.score) for r in result.rows if r.track_id > 0]
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def _iso(value: Any) -> Optional[str]:
    return None if value is None else value.isoformat()


def _track_properties(t: TrackSummary) -> Dict[str, Any]:
    return {"track_id": t.track_id, "class": t.class_name, "class_id": t.label, "best_score": round(t.best_score, 4),
            "first_frame": t.first_frame, "last_frame": t.last_frame, "first_seen_s": round(t.first_time_s, 3),
            "last_seen_s": round(t.last_time_s, 3), "first_seen": _iso(t.first_datetime),
            "last_seen": _iso(t.last_datetime), "hits": t.hits}


def _coords(t: TrackSummary) -> List[List[float]]:
    return [[round(lon, 8), round(lat, 8)] for _, _, lat, lon in t.points if lat is not None]


def tracks_geojson(result: VideoTrackResult) -> Dict[str, Any]:
    """tracks.geojson (RFC 7946): a FeatureCollection with, per track, a LineString of its positions (when it has
    two or more) and a Point at its last position; coordinates [lon, lat] (WGS84). Properties: track_id, class,
    class_id, best_score, first/last frame, first/last seen (video seconds and, with telemetry times, ISO
    datetimes as the aircraft writes them), hits, and `feature`: "track" or "last_position".

    Raises:
        ValueError: a pixel-mode result (it has no positions).
    """
    if result.mode != "ground":
        raise ValueError("result: expected a georeferenced (ground mode) result, got a pixel-mode one")
    features = []
    for t in result.tracks:
        coords = _coords(t)
        if not coords:
            continue
        props = _track_properties(t)
        if len(coords) >= 2:
            features.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                             "properties": {**props, "feature": "track"}})
        features.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": coords[-1]},
                         "properties": {**props, "feature": "last_position"}})
    return {"type": "FeatureCollection", "features": features}


def tracks_kml(result: VideoTrackResult, name: str = "maritime_sod tracks") -> str:
    """tracks.kml (KML 2.2): a Document with, per track, a Placemark LineString (two or more positions) and a
    Placemark Point at its last position, with the properties of `tracks_geojson` as ExtendedData.

    Raises:
        ValueError: a pixel-mode result.
    """
    if result.mode != "ground":
        raise ValueError("result: expected a georeferenced (ground mode) result, got a pixel-mode one")
    ns = "http://www.opengis.net/kml/2.2"
    kml = ET.Element("kml", xmlns=ns)
    doc = ET.SubElement(kml, "Document")
    ET.SubElement(doc, "name").text = name
    for t in result.tracks:
        coords = _coords(t)
        if not coords:
            continue
        props = _track_properties(t)
        text = " ".join(f"{lon:.8f},{lat:.8f},0" for lon, lat in coords)
        parts = [("LineString", text)] if len(coords) >= 2 else []
        parts.append(("Point", text.split(" ")[-1]))
        for geometry, coordinates in parts:
            pm = ET.SubElement(doc, "Placemark")
            label = f"{t.class_name} #{t.track_id}" + (" (last position)" if geometry == "Point" else "")
            ET.SubElement(pm, "name").text = label
            ET.SubElement(pm, "description").text = (
                f"best score {t.best_score:.2f}; seen {t.first_time_s:.1f}-{t.last_time_s:.1f} s of the video "
                f"(frames {t.first_frame}-{t.last_frame})")
            ext = ET.SubElement(pm, "ExtendedData")
            for key, value in props.items():
                if value is None:
                    continue
                data = ET.SubElement(ext, "Data", name=key)
                ET.SubElement(data, "value").text = str(value)
            geom = ET.SubElement(pm, geometry)
            ET.SubElement(geom, "coordinates").text = coordinates
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(kml, encoding="unicode") + "\n"
