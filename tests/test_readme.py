"""The README's Python example runs and prints what its comments say."""
import contextlib
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_a_test_and_install_command():
    text = README.read_text()
    assert 'pip install -e ".[dev]"' in text
    assert "\npytest" in text


def test_readme_python_examples_run_and_match_their_comments():
    from maritime_sod.models import default_weights_path

    if not Path(default_weights_path()).exists():
        pytest.fail("the shipped detector weights are missing: maritime_sod/weights/detector.pt")
    code = "\n".join(_python_blocks())  # the blocks build on each other
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), {"__name__": "readme_example"})
    printed = out.getvalue().splitlines()
    prints = re.findall(r"^print\(.*?\)(?:\s+#\s*(.+))?$", code, flags=re.M)
    assert len(printed) == len(prints) >= 5
    # A print whose comment starts with a value documents its output: that value must be what it printed.
    checked = 0
    for line, comment in zip(printed, prints):
        value = comment.split(":")[0].split(" px")[0].strip()
        if value and (value[0].isdigit() or value[0] == "(" or value.startswith("torch.")):
            assert value in line, f"README says {comment!r}, the code printed {line!r}"
            checked += 1
    assert checked == 4
