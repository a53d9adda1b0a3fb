"""The README's Python examples run as written and print what the README shows after each (in
the `text` block that follows it; `…` stands for a figure that depends on the machine)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
SHOWN = re.findall(r"```python\n(.*?)```\n\n```text\n(.*?)```", README.read_text(), flags=re.S)


def test_every_python_example_shows_its_output():
    assert len(BLOCKS) >= 3 and len(SHOWN) == len(BLOCKS)


def expected(line: str) -> re.Pattern:
    """A printed line: the README's, `…` any number."""
    return re.compile(
        "^" + r"\s*[-+0-9.e]+".join(re.escape(part.rstrip()) for part in line.rstrip().split("…")) + r"\s*$"
    )


@pytest.mark.parametrize("index", range(len(SHOWN)))
def test_readme_example_prints_what_the_readme_shows(index, capsys):
    code, shown = SHOWN[index]
    exec(compile(code, f"README.md python block {index}", "exec"), {})
    printed = capsys.readouterr().out.rstrip("\n").splitlines()
    lines = shown.rstrip("\n").splitlines()
    assert len(printed) == len(lines), printed
    for got, want in zip(printed, lines):
        assert expected(want).match(got), f"README shows\n{want}\nthe example printed\n{got}"
