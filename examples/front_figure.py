"""The README's picture: the bundled Angle skill's field and demonstrations, and the path the
simulated Panda's tool centre point drew from demo 0's start (``draw_lasa``), mapped back
to the skill's plane; with a headless Chromium, also a still of the Meshcat replay.

    python examples/front_figure.py            # → docs/figures/draw_lasa.png (+ draw_lasa_replay.png)
"""

import shutil
import subprocess
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from ncds_drake import load_skill  # noqa: E402
from ncds_drake.plots.fields import draw_field  # noqa: E402
from ncds_drake.plots.figure import save_figure  # noqa: E402
from ncds_drake.systems import TableMap, load_scenario, simulate  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "figures"


def field_figure(skill, result, path: Path) -> Path:
    sp = load_scenario("draw_lasa").space
    tm = TableMap.centred(*skill.dataset.bounds(), centre_W=sp.centre, width=sp.width, yaw=sp.yaw, height=sp.height)
    drawn = tm.to_skill(np.asarray(result["tcp_path"]))
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    draw_field(ax, skill, n=50, title="LASA Angle: the learned field, and the Panda's drawing", legend=False)
    ax.plot(drawn[:, 0], drawn[:, 1], color="tab:blue", lw=2.4, label="Panda TCP (Drake, 10 s)")
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, path)


def replay_still(html: Path, path: Path) -> Path | None:
    """A screenshot of the standalone replay in headless Chromium (None without one)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        return None
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                        "--disable-background-networking", "--disable-component-update", "--disable-sync",
                        f"--user-data-dir={profile}", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                        "--window-size=960,640", "--virtual-time-budget=15000", f"--screenshot={path}",
                        html.as_uri()], capture_output=True, timeout=120, check=False)
    return path if path.is_file() else None


def main() -> None:
    torch.set_num_threads(1)
    skill = load_skill(ROOT / "models" / "skills" / "angle.skill")
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        html = Path(tmp) / "draw_lasa.html"
        result = simulate("draw_lasa", skill, html=html)
        print(field_figure(skill, result, OUT / "draw_lasa.png"))
        print(replay_still(html, OUT / "draw_lasa_replay.png") or "no Chromium: replay still skipped")


if __name__ == "__main__":
    main()
