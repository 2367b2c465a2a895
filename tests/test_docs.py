"""The docs match the code: the README's example runs, and every relative link resolves."""

import re
from pathlib import Path

import numpy as np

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
