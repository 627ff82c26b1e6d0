"""The README is a user guide: short, its code examples run as written from the repository root,
and the make targets it names exist."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
EXAMPLES = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)
MAX_LINES = 350
"""The README's length limit: results and the research log live in docs/results.md."""


def test_readme_has_examples():
    assert len(EXAMPLES) >= 2


def test_readme_is_a_short_guide():
    assert len(README.read_text().splitlines()) <= MAX_LINES


@pytest.mark.parametrize("code", EXAMPLES, ids=[f"example{i}" for i in range(len(EXAMPLES))])
def test_readme_example_runs(code, monkeypatch):
    monkeypatch.chdir(README.parent)  # the examples name the shipped files from a clone's root
    exec(compile(code, str(README), "exec"), {"__name__": "readme_example"})


def test_readme_commands_are_make_targets():
    makefile = (README.parent / "Makefile").read_text()
    for target in ("reproduce", "test", "docs"):
        assert f"make {target}" in README.read_text()
        assert re.search(rf"^{target}:", makefile, flags=re.MULTILINE)
    assert "make test" in (README.parent / ".ci" / "run").read_text()
