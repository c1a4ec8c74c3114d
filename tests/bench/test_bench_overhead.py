"""benchmarks.bench_overhead: the conversion timings it reports."""
import torch

from benchmarks import bench_overhead


def test_time_conversions_reports_each_job():
    out = bench_overhead.time_conversions(torch.device("cpu"), repeat=1)
    assert set(out) == {"resize_float32", "resize_uint8", "resize_uint8_channels_last", "to_float_image_uint8"}
    assert all(v > 0 for v in out.values())


def test_run_times_sliced_detector_itself_next_to_the_naive_loop():
    out = bench_overhead.run([100], torch.device("cpu"), repeat=1, naive_repeat=1, batch_size=8, slicers=False)
    by = {r["variant"]: r for r in out["rows"]}
    assert set(by) == {"SlicedDetector", "SlicedDetector validate=False", "SlicedDetector fragments=False", "naive"}
    # 32 tiles x 100 boxes go in; without the fragment filter SlicedDetector and the naive loop merge them alike
    # (greedy NMM, IoS 0.5); the filter (default) only removes boxes
    assert by["SlicedDetector"]["boxes_in"] == by["naive"]["boxes_in"] == 3200
    assert by["SlicedDetector fragments=False"]["boxes_out"] == by["naive"]["boxes_out"]
    assert by["SlicedDetector"]["boxes_out"] == by["SlicedDetector validate=False"]["boxes_out"]
    assert by["SlicedDetector"]["boxes_out"] < by["naive"]["boxes_out"]
    assert set(out["ratio_naive"]) == {"SlicedDetector", "SlicedDetector validate=False",
                                       "SlicedDetector fragments=False"}


def test_stand_in_model_is_what_sliced_detector_calls():
    preds = bench_overhead.make_predictions(num_tiles=2, k=3, seed=0, device=torch.device("cpu"))
    model = bench_overhead.StandInModel(preds)
    det = bench_overhead.SlicedDetector(model, tile_size=640, overlap=0.2, merge="none")
    stats = bench_overhead.sliced_detector_run(det, torch.rand(3, 640, 1152))  # 2 tiles of 640, step 512
    assert stats["boxes_in"] == 6 and stats["boxes_out"] == 6 and stats["total"] >= 0
