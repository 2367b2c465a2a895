"""Meshcat replay and the `simulate` command, with real Drake and a real trained skill."""

import base64
import json
import re
import shutil
import subprocess
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pydrake.geometry import Meshcat  # noqa: E402

from ncds_drake.cli import main
from ncds_drake.systems import simulate
from ncds_drake.systems.stations.scenario import Push, Scenario


def replay_commands(html: str) -> bytes:
    """The Meshcat commands a StaticHtml file replays (msgpack, base64 in data URLs)."""
    blobs = re.findall(r"octet-binary;base64,([A-Za-z0-9+/=]+)\"", html)
    return b"".join(base64.b64decode(b) for b in blobs)


def test_replay_html_holds_the_recording(line_skill, tmp_path):
    meshcat = Meshcat(port=0)
    result = simulate(Scenario(duration=1.0), line_skill, html=tmp_path / "replay.html", meshcat=meshcat)
    html = (tmp_path / "replay.html").read_text()
    assert html.startswith("<!DOCTYPE html>")
    commands = replay_commands(html)
    assert b"set_animation" in commands          # the recorded motion
    assert b"/ncds/trace/0" in commands and b"/ncds/demos/0" in commands and b"/ncds/field" in commands
    assert b"panda_link7" in commands
    assert result["html"].endswith("replay.html")


def test_simulate_command(line_skill_file, tmp_path, capsys):
    out = tmp_path / "sim.json"
    start = time.perf_counter()
    assert main(["simulate", "--skill", str(line_skill_file), "--scenario", "draw_lasa", "--duration", "0.5",
                 "--json", str(out)]) == 0
    elapsed = time.perf_counter() - start
    r = json.loads(out.read_text())
    assert r["scenario"] == "draw_lasa" and r["duration"] == 0.5 and r["kind"] == "plain"
    path = np.array(r["tcp_path"])
    assert path.shape == (51, 3) and 0 < r["wall_seconds"] <= elapsed    # the simulation's own wall time
    assert r["real_time_factor"] == pytest.approx(r["duration"] / r["wall_seconds"])
    assert abs(path[:, 2] - 0.03).max() < 0.005             # drawn at the scenario's height
    out = capsys.readouterr().out
    assert "real-time factor" in out and f"final error {r['final_error_mm']:.1f} mm" in out


@pytest.mark.parametrize("argv, match", [
    (["--scenario", "juggle"], "unknown scenario"),
    (["--duration", "-1"], "duration must be a positive"),
])
def test_simulate_bad_input(line_skill_file, capsys, argv, match):
    assert main(["simulate", "--skill", str(line_skill_file), *argv]) == 1
    assert match in capsys.readouterr().err


def test_push_is_answered_by_the_field(line_skill):
    """A push mid-run: the hand is displaced, then heads for the target again."""
    calm = simulate(Scenario(duration=2.0), line_skill)
    pushed = simulate(Scenario(duration=2.0, push=Push(force=[0.0, 30.0, 0.0], start=0.3, duration=0.2)), line_skill)
    gap = np.linalg.norm(np.array(pushed["tcp_path"]) - np.array(calm["tcp_path"]), axis=1)
    t = np.array(pushed["times"])
    peak = int(np.argmax(gap))
    assert 0.3 < t[peak] < 1.0 and gap[peak] > 2e-3     # the push did something
    assert gap[-1] < 0.6 * gap[peak]                     # and the field brought it back


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="needs a headless Chromium (apt-get install chromium)")
def test_replay_renders_in_a_browser(line_skill, tmp_path):
    meshcat = Meshcat(port=0)
    simulate(Scenario(duration=0.5), line_skill, html=tmp_path / "replay.html", meshcat=meshcat)
    shot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                    "--window-size=800,600", "--timeout=8000", f"--screenshot={shot}",
                    (tmp_path / "replay.html").as_uri()], capture_output=True, timeout=90, check=False)
    image = plt.imread(shot)[..., :3]
    assert image.shape[:2] == (600, 800)
    assert image.std() > 0.03                       # not blank
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    table = (r > g) & (g > b) & (r - b > 0.12)      # the table's warm wood, lit from any side
    dark = image.max(axis=-1) < 0.15                # the robot's black drives, the demonstrations
    assert table.mean() > 0.1 and dark.mean() > 0.005
