"""The README's Python API example runs as it is written there."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _example() -> str:
    text = README.read_text()
    section = text[text.index("## Python API"):]
    section = section[:section.index("\n## ", 3)]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the Python API section holds one example"
    return blocks[0]


@pytest.mark.slow
def test_readme_api_example_runs(capsys):
    code = _example()
    assert 8 <= len(code.strip().splitlines()) <= 16
    exec(compile(code, str(README), "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3
    assert out[0].startswith("a_v,max ") and " m/s^2, gaps " in out[0]
    assert out[1].startswith("Kp = 50: gain margins ")
    assert out[2].startswith("Z-N: K_cr 125") and "Kp 56.2" in out[2]
    assert out[2].endswith("verdict failed")     # a fourth girder mode: physics-notes s.7
