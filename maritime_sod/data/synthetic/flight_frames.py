"""Frames of synthetic flights as a COCO detection set: training data in the video domain.

The still renderer (`generate_dataset`) draws each frame alone and JPEG-compresses it. What the tracker and the
descent benchmark see instead are frames of a *flight* (`maritime_sod.data.synthetic.flight`): one sea moving
under the camera, objects seen over many frames at slowly changing sizes, and the MP4 encoding as the compression.
`flight_frames_coco` turns a written flight into COCO images and annotations that `tile_coco_dataset` and the
trainer read like any other set:

* every `every`-th frame of `flight.mp4` as `maritime-sod track` reads it (`maritime_sod.video.FrameSource`),
  written as a JPEG (`maritime_sod.data.image.save_image`, quality `FLIGHT_JPEG_QUALITY`, so the MP4's artefacts
  dominate);
* the boxes of `truth.csv` (the tight box of each visible object's drawn mask, `visible == 1`), with each object's
  `kind` as in the still sets;
* the frame's meta from `flight.srt` in the raw SeaDronesSee keys of the still sets:
  `height_above_takeoff(meter)` (the SRT's relative altitude) and `gimbal_pitch(degrees)` (90 = nadir, the
  SeaDronesSee sign, i.e. minus DJI's pitch), and `source` the flight's camera, so scale policies such as
  `dss_v2` size the frame as the altitude-aware inference does.

`training_flights(n, seed)` is the schedule `prepare_synthetic_data(..., flights=n)` renders (scenario, camera,
seed per flight); its seeds start at `TRAINING_FLIGHT_SEED_BASE`, away from the benchmark flights' seeds
(`python -m benchmarks.descent`: test flight seed 0, validation flights seeds 1-4).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Dict, List, NamedTuple, Optional, Union

from ...classes import coco_categories
from ...meta import GIMBAL_PITCH_KEYS, RAW_ALTITUDE_KEYS
from ...validation import check_int, check_positive_int

__all__ = ["FLIGHT_JPEG_QUALITY", "TRAINING_FLIGHT_SEED_BASE", "TRAINING_FLIGHT_SCHEDULE", "TRAINING_FLIGHT_FRAMES",
           "TrainingFlight", "training_flights", "flight_frames_coco", "training_flight_frames"]

PathLike = Union[str, Path]

#: JPEG quality of the written flight frames (high: the MP4 encoding is the frames' compression).
FLIGHT_JPEG_QUALITY = 95
#: First seed of the training flights: `TRAINING_FLIGHT_SEED_BASE + 100 * seed + k` for flight k of data seed
#: `seed` (the benchmark flights use seeds 0-4).
TRAINING_FLIGHT_SEED_BASE = 1000
#: (scenario, camera) of training flight k: entry k modulo its length. Sweeps and descents in both M210 cameras
#: (the tracking and descent benchmarks' flights), then a hover (boat, life ring, buoy beside two swimmers).
TRAINING_FLIGHT_SCHEDULE = (("sweep", "dji_m210_1080p"), ("descent", "dji_m210_4k"), ("sweep", "dji_m210_4k"),
                            ("descent", "dji_m210_1080p"), ("hover", "dji_m210_1080p"))
#: Frames rendered per training flight, by scenario (the path is the flight's whatever the number: fewer frames
#: are larger steps along it).
TRAINING_FLIGHT_FRAMES: Dict[str, int] = {"sweep": 60, "descent": 30, "hover": 20}


class TrainingFlight(NamedTuple):
    """One flight of `training_flights`: `plan_flight(scenario, frames=frames, seed=seed, camera=camera)`."""

    index: int
    scenario: str
    camera: str
    seed: int
    frames: int

    @property
    def name(self) -> str:
        """Folder / file-name stem: ``flight03_sweep_dji_m210_4k_s2403``."""
        return f"flight{self.index:02d}_{self.scenario}_{self.camera}_s{self.seed}"


def training_flights(count: int, seed: int = 0) -> List[TrainingFlight]:
    """The first `count` training flights of data seed `seed` (scenario and camera from
    `TRAINING_FLIGHT_SCHEDULE`, frames from `TRAINING_FLIGHT_FRAMES`, seed `TRAINING_FLIGHT_SEED_BASE + 100 * seed +
    k`). `count` 0 gives none."""
    count = check_int("flights", count, minimum=0, what="a non-negative int")
    seed = check_int("seed", seed, minimum=0, what="a non-negative int")
    out = []
    for k in range(count):
        scenario, camera = TRAINING_FLIGHT_SCHEDULE[k % len(TRAINING_FLIGHT_SCHEDULE)]
        out.append(TrainingFlight(k, scenario, camera, TRAINING_FLIGHT_SEED_BASE + 100 * seed + k,
                                  TRAINING_FLIGHT_FRAMES[scenario]))
    return out


def flight_frames_coco(flight_dir: PathLike, image_dir: PathLike, every: int = 1,
                       prefix: Optional[str] = None) -> dict:
    """Write every `every`-th frame of a written flight as a JPEG and return the frames as a COCO dict.

    Args:
        flight_dir: a folder written by `maritime_sod.data.synthetic.flight.write_flight` (`flight.json`,
            `flight.mp4`, `flight.srt`, `truth.csv`).
        image_dir: where the JPEGs go (created), named `<prefix>_<frame:05d>.jpg`; an existing file of that name
            is replaced (atomically).
        every: keep frames 1, 1 + every, 1 + 2 * every, ... (1: all); the others are skipped undecoded.
        prefix: file-name stem (default the flight folder's name).

    Returns:
        {"images", "annotations", "categories"}, ids from 1 (`maritime_sod.data.coco.merge_coco` appends it to
        another set): images with `file_name`, `width`, `height`, `source` (the
        flight's camera), `meta` (raw SeaDronesSee keys, see the module docstring), `flight` and `frame`;
        annotations with `bbox` (x, y, w, h pixels), `category_id`, `kind`, `area` (mask pixels), `iscrowd` 0.

    Raises:
        FileNotFoundError: a flight file is missing; ValueError: a bad argument, or the video, SRT and truth
        disagree (frame counts, frame size), naming the file.
    """
    from ...telemetry import read_srt
    from ...video import FrameSource
    from ..image import save_image
    from .flight import FLIGHT_FILES, read_truth

    flight_dir = Path(flight_dir)
    every = check_positive_int("every", every)
    files = {role: flight_dir / FLIGHT_FILES[role] for role in ("meta", "video", "srt", "truth")}
    for path in files.values():
        if not path.is_file():
            raise FileNotFoundError(f"flight_dir: {str(path)!r} is missing (not a folder written by write_flight)")
    meta = json.loads(files["meta"].read_text())
    width, height, camera = int(meta["width"]), int(meta["height"]), str(meta["camera"])
    records = read_srt(files["srt"])
    truth = read_truth(files["truth"])
    prefix = flight_dir.name if prefix is None else str(prefix)
    image_dir = Path(image_dir)
    image_dir.mkdir(parents=True, exist_ok=True)

    source = FrameSource(files["video"], every=every, option="flight_dir")  # the video as `track` reads it
    if (source.width, source.height) != (width, height):
        raise ValueError(f"{files['video']}: frames are {source.width}x{source.height}, {files['meta'].name} says "
                         f"{width}x{height}")
    if source.num_frames is not None and source.num_frames != len(records):
        raise ValueError(f"{files['srt']}: {len(records)} records for {source.num_frames} video frames")
    images: List[dict] = []
    annotations: List[dict] = []
    for vf in source:
        frame = vf.number
        if frame > len(records):  # a container that does not say its frame count
            raise ValueError(f"{files['srt']}: {len(records)} records, the video has frame {frame}")
        name = f"{prefix}_{frame:05d}.jpg"
        save_image(image_dir / name, vf.image, quality=FLIGHT_JPEG_QUALITY)  # checked encode, atomic write
        image_id = len(images) + 1
        rec = records[frame - 1]
        pitch = None if rec.gimbal_pitch_deg is None else -float(rec.gimbal_pitch_deg)
        images.append({"id": image_id, "file_name": name, "width": width, "height": height, "source": camera,
                       "sea_condition": meta.get("sea_condition"), "flight": prefix, "frame": frame,
                       "meta": {RAW_ALTITUDE_KEYS[0]: rec.rel_altitude_m, GIMBAL_PITCH_KEYS[0]: pitch,
                                "sea_condition": meta.get("sea_condition")}})
        for t in truth.get(frame, []):
            if t.box is None:
                continue
            x1, y1, x2, y2 = t.box
            annotations.append({"id": len(annotations) + 1, "image_id": image_id,
                                "category_id": t.category_id, "bbox": [x1, y1, x2 - x1, y2 - y1],
                                "area": float(t.area), "iscrowd": 0, "kind": t.kind})
    if not images:
        raise ValueError(f"{files['video']}: no frame could be decoded")
    return {"images": images, "annotations": annotations, "categories": coco_categories()}


def training_flight_frames(count: int, seed: int, flight_root: PathLike, image_dir: PathLike, every: int = 1,
                           show_progress: bool = False,
                           log: Optional[Callable[[str], None]] = None) -> List[dict]:
    """Render the first `count` training flights of data seed `seed` and decode their frames as COCO sets.

    Each flight of `training_flights(count, seed)` is written under ``flight_root/<name>/``
    (`maritime_sod.data.synthetic.flight.write_flight`; a folder that already holds its `flight.json` is reused,
    so an interrupted run resumes), then every `every`-th frame goes to `image_dir` as
    ``<name>_<frame:05d>.jpg`` (`flight_frames_coco`). What `prepare_synthetic_data(..., flights=count)` and
    `maritime-sod synth --flights N` add to their stills.

    Returns:
        one COCO dict per flight, in schedule order (`maritime_sod.data.coco.merge_coco` appends them to a set);
        `[]` for `count` 0.
    """
    from .flight import FLIGHT_FILES, plan_flight, write_flight

    every = check_positive_int("every", every)
    flight_root = Path(flight_root)
    parts = []
    for fl in training_flights(count, seed):
        folder = flight_root / fl.name
        if not (folder / FLIGHT_FILES["meta"]).is_file():
            if log is not None:
                log(f"rendering training flight {fl.index + 1}/{count} ({fl.scenario}, {fl.camera}, seed {fl.seed}, "
                    f"{fl.frames} frames) under {folder}")
            write_flight(plan_flight(fl.scenario, frames=fl.frames, seed=fl.seed, camera=fl.camera), folder,
                         progress=show_progress)
        parts.append(flight_frames_coco(folder, image_dir, every=every, prefix=fl.name))
    return parts
