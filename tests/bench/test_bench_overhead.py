"""benchmarks.bench_overhead: the conversion timings it reports."""
import torch

from benchmarks import bench_overhead


def test_time_conversions_reports_each_job():
    out = bench_overhead.time_conversions(torch.device("cpu"), repeat=1)
    assert set(out) == {"resize_float32", "resize_uint8", "to_float_image_uint8"}
    assert all(v > 0 for v in out.values())
