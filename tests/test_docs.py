"""The docs match the code: the README's example runs, and every relative link resolves."""

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_the_readme_example_composes_a_skill_and_reaches_its_target(capsys, monkeypatch):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## A skill in your own Diagram.*?```python\n(.*?)```", text, re.S).group(1)
    assert len([line for line in block.splitlines() if line.strip()]) <= 15
    monkeypatch.chdir(ROOT)
    scope = {}
    exec(compile(block, "README.md", "exec"), scope)
    skill, x = scope["skill"], scope["x"]
    final = x.get_output_port().Eval(scope["context"])
    assert np.linalg.norm(final - skill.target) < 1.0          # mm: the integral curve reached the target
    assert "→" in capsys.readouterr().out


@pytest.mark.slow
def test_the_data_example_writes_a_file_and_trains_on_it(tmp_path, monkeypatch, capsys):
    text = (ROOT / "docs" / "data.md").read_text()
    block = re.search(r"## Example: write a file, train on it.*?```python\n(.*?)```", text, re.S).group(1)
    assert len([line for line in block.splitlines() if line.strip()]) <= 10
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(block, "docs/data.md", "exec"), scope)
    assert (tmp_path / "my_demos.npz").is_file() and (tmp_path / "my.skill").is_file()
    assert capsys.readouterr().out.count("data: ") >= 6
    skill, start = scope["skill"], scope["dataset"].positions[0][0]
    path = skill.rollout(start, 400)                       # twice the demonstrations' duration
    assert np.linalg.norm(path[-1] - skill.target) < 0.05 * np.linalg.norm(start - skill.target)


def test_relative_links_resolve():
    for page in [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *(ROOT / "docs").glob("*.md")]:
        text = page.read_text()
        for target in re.findall(r"\]\(([^)#]+)\)", text) + re.findall(r'<img src="([^"]+)"', text):
            if "://" in target:
                continue
            assert (page.parent / target).exists(), f"{page.name} links to a missing {target}"


def test_the_readme_is_a_front_door():
    text = (ROOT / "README.md").read_text()
    assert len(text.encode()) < 12000
    assert "make demo" in text and "make test" in text and "../shared" not in text
