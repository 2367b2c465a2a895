"""Smoke test of the safety-region figures (ncds_drake.safety_plots) on the bundled pose skill:
both write non-empty PNGs on small grids, in a few seconds."""

import numpy as np
import pytest
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.plots import safety as sp
from ncds_drake.safety.field import SafetyConfig, SafetyField
from ncds_drake.safety.guides import Guide
from ncds_drake.safety.riemann import GaussianObstacle, fit_decoder_variance
from ncds_drake.skills.plain import Skill

SKILL = "models/skills/pose.skill"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def pose():
    torch.set_num_threads(1)
    return Skill.load(SKILL)


@pytest.fixture(scope="module")
def fields(pose):
    """A safety field per panel of the toy figure, one obstacle on the first demo's middle."""
    variance = pose.variance if pose.variance is not None else fit_decoder_variance(pose)
    demo = pose.dataset.positions[0]
    obstacle = GaussianObstacle(tuple(pose.decode(pose.encode(demo[len(demo) // 2]))[:3]), radius=0.01)
    off = SafetyField(pose, [obstacle], SafetyConfig(tangential=False), variance=variance)
    on = [SafetyField(pose, [obstacle], SafetyConfig(tangential=True), variance=variance, alphas=off.alphas)
          for _ in range(2)]
    line = np.linspace(pose.encode(demo[0]), pose.encode(pose.target), 9)
    on[0].guide = Guide(line)
    on[1].guide = Guide(line + np.array([0.0, 0.3]) * np.sin(np.linspace(0, np.pi, 9))[:, None])   # a bent one
    return off, on


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data.startswith(PNG)


def test_obstacle_definition_writes_a_png(fields, tmp_path):
    off, _ = fields
    path = sp.plot_obstacle_definition(off, tmp_path / "obstacle_definition.png", n=12)
    assert _is_png(path)


def test_toy_example_writes_a_png_and_keeps_the_rollouts(fields, pose, tmp_path):
    off, on = fields
    starts = np.stack([pose.encode(p[0]) for p in pose.dataset.positions[:3]])
    panels = [dict(field=off, title="(a)", starts=starts), dict(field=off, title="(b)", starts=starts),
              dict(field=on[0], title="(c)", starts=starts), dict(field=on[1], title="(d)", starts=starts)]
    path = sp.plot_toy_example(panels, tmp_path / "toy_example.png", n=10, steps=3, dt=0.05)
    assert _is_png(path)
    for panel in panels:
        assert panel["paths"].shape == (3, 4, 2) and np.all(np.isfinite(panel["paths"]))
        assert panel["reached"].shape == (3,)


def test_toy_example_refuses_no_panels(tmp_path):
    with pytest.raises(NCDSError):
        sp.plot_toy_example([], tmp_path / "none.png")
