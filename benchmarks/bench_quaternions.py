"""A pose dataset given as quaternions trains the same latent pose skill as the rotation vectors
(issue 17's third target).

The bundled `pose` set (R³ × SO(3) in rotation vectors) is written as a folder of CSV files
with xyzw quaternions whose sign is drawn at random for every sample (both covers mixed
along each demo) and the quaternion rates q̇ = ½ ω ⊗ q as velocity columns, read back with
`--quaternion-columns qx,qy,qz,qw --quaternion-order xyzw`, and a latent pose skill (d = 2,
the default latent field) trained from each with the same seed and a short budget (the
question is equality, not accuracy). Reported: the largest difference of the prepared data,
of the two loss curves (VAE and latent field), and of the decoded velocity on every 10th
demonstration sample.
Run alone: python benchmarks/bench_quaternions.py [--epochs 20]
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_dataset, load_demonstrations
from ncds_drake.latent.lie import quat_exp, so3_left_jacobian
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig

HEADER = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "v_x", "v_y", "v_z", "v_qx", "v_qy", "v_qz", "v_qw"]


def quaternion_rates(r, r_dot):
    """q (wxyz) and q̇ = ½ ω ⊗ q with the spatial ω = J_l(r) ṙ."""
    q = quat_exp(r)
    omega = np.einsum("nij,nj->ni", so3_left_jacobian(r), r_dot)
    w, u = q[:, :1], q[:, 1:]
    return q, 0.5 * np.hstack([-np.sum(omega * u, axis=1, keepdims=True), w * omega + np.cross(omega, u)])


def write_quaternion_folder(data, folder: Path) -> Path:
    """The pose set as CSV files, xyzw quaternions with a random sign per sample."""
    rng = np.random.default_rng(0)
    folder.mkdir()
    for k, (p, v, t) in enumerate(zip(data.positions, data.velocities, data.times)):
        q, q_dot = quaternion_rates(p[:, 3:], v[:, 3:])
        sign = rng.choice([-1.0, 1.0], size=(len(q), 1))
        rows = np.column_stack([t, p[:, :3], (sign * q)[:, [1, 2, 3, 0]], v[:, :3], (sign * q_dot)[:, [1, 2, 3, 0]]])
        lines = [",".join(HEADER)] + [",".join("%.17g" % c for c in row) for row in rows]
        (folder / f"demo_{k}.csv").write_text("\n".join(lines) + "\n")
    return folder


def train(data, epochs: int):
    return train_latent_skill(data, 2, None, TrainConfig(epochs=epochs, seed=0),
                              vae_train=TrainConfig(epochs=epochs, seed=0))


def largest(a, b) -> float:
    return max(float(np.abs(np.asarray(x) - np.asarray(y)).max()) for x, y in zip(a, b))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=20, help="epochs of the VAE and of the latent field (default 20)")
    a = p.parse_args()
    torch.set_num_threads(1)
    bundled = load_dataset("pose")
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_quaternion_folder(bundled, Path(tmp) / "pose")
        given = load_demonstrations(folder, quaternion_columns="qx,qy,qz,qw", quaternion_order="xyzw",
                                    units="m, rad", still_speed=0, end_speed=0, log=lambda line: None)
    data_gap = max(largest(given.positions, bundled.positions), largest(given.velocities, bundled.velocities))
    skills = [train(d, a.epochs) for d in (bundled, given)]
    x = np.concatenate([q[::10] for q in bundled.positions])
    vae_loss = largest([skills[0].metadata["vae_loss_history"]], [skills[1].metadata["vae_loss_history"]])
    field_loss = largest([skills[0].latent.metadata["loss_history"]], [skills[1].latent.metadata["loss_history"]])
    velocity = float(np.abs(skills[0].velocity(x) - skills[1].velocity(x)).max())
    scale = float(np.abs(skills[0].velocity(x)).max())
    rows = [["prepared data (positions, velocities)", f"{data_gap:.1e}"],
            ["VAE loss curve", f"{vae_loss:.1e}"], ["latent field loss curve", f"{field_loss:.1e}"],
            [f"decoded velocity at {len(x)} demo samples (largest entry {scale:.3g})", f"{velocity:.1e}"]]
    body = (table(["largest absolute difference, quaternion file vs rotation vectors", "value"], rows)
            + f"\n\n{a.epochs} epochs of the VAE and {a.epochs} of the latent field, seed 0, one torch thread; the "
              "quaternion file's signs are random per sample (both covers mixed along each demo).")
    write_report("quaternions", "Quaternion demonstrations: the same latent pose skill", body,
                 {"data": data_gap, "vae_loss": vae_loss, "field_loss": field_loss, "velocity": velocity,
                  "velocity_scale": scale, "epochs": a.epochs})


if __name__ == "__main__":
    main()
