"""benchmarks._common: the plot writer and the default output of runs on the user's own annotations."""
from pathlib import Path

import pytest

from benchmarks._common import default_output, pyplot, save_figure


def test_save_figure_writes_a_png_atomically_and_closes_the_figure(tmp_path):
    plt = pyplot()
    if plt is None:
        pytest.skip("matplotlib is not installed")
    out = tmp_path / "plot.png"
    out.write_bytes(b"previous plot")
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    assert save_figure(fig, out, dpi=50) == out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the PNG signature replaced the old content
    assert not plt.fignum_exists(fig.number)
    assert [p.name for p in out.parent.iterdir()] == ["plot.png"]  # no temporary file left
    new = save_figure(plt.figure(), tmp_path / "new" / "deeper" / "plot.png", dpi=20)  # missing folders are made
    assert new.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_default_output():
    shipped_dir, shipped_file = Path("benchmarks/results"), Path("benchmarks/results/x.json")
    assert default_output("mine", shipped_dir, "fps_vs_map", "a/val.json") == Path("mine")
    assert default_output(None, shipped_dir, "fps_vs_map", None) == shipped_dir
    assert default_output(None, shipped_dir, "fps_vs_map", "a/val.json") == Path("runs/fps_vs_map_val")
    assert default_output(None, shipped_file, "diag", "b/test.json") == Path("runs/diag_test/x.json")


def test_markdown_table_by_hand():
    from benchmarks._common import markdown_table

    assert markdown_table(["a", "b"], [(1, "x"), (2.5, None)]) == "| a | b |\n|---|---|\n| 1 | x |\n| 2.5 | None |"
    assert markdown_table(["only"], []) == "| only |\n|---|"
