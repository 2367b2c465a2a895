"""Conditional NCDS in latent space: one VAE for all tasks, a conditional NCDS on the codes.

The VAE (injective-flow decoder, ``latent.py``) is trained on every task's demonstrations;
each task is encoded (``latent_skill.latent_dataset``: its own target becomes its own code
z*_k = m(x*_k)), and one conditional NCDS (``conditional.py``) learns ż = f(z; ϖ) on the
codes. At a fixed condition this is exactly a latent skill: :meth:`ConditionalLatentSkill.bind`
returns the :class:`~ncds_drake.latent_skill.LatentSkill` of that condition, so contraction
survives decoding as for any latent NCDS. The equilibrium must be ``common`` or ``task``:
a raw target in the condition (``condition``) is an ambient point, not a code.
"""

import time
from dataclasses import asdict

import torch

from ncds_drake import __version__
from ncds_drake.conditional_skill import ConditionalSkill
from ncds_drake.data.conditional import ConditionalDataset
from ncds_drake.data.dataset import Dataset
from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.files import atomic_write
from ncds_drake.latent import LatentVAE, VAEConfig
from ncds_drake.latent_skill import LatentSkill, default_transition_rate, latent_dataset
from ncds_drake.ncds import NCDSConfig
from ncds_drake.skill import SKILL_FORMAT, SKILL_VERSION, _arrays, _tensors
from ncds_drake.train import TrainConfig


class ConditionalLatentSkill:
    """ẋ = J_Φ(u) u̇ with ż = f(z; ϖ): one latent skill per condition (see the module docstring)."""

    def __init__(self, vae: LatentVAE, latent: ConditionalSkill, tasks: list[Dataset], metadata: dict,
                 transition: dict):
        self.vae = vae.eval()
        self.latent = latent
        self.tasks = list(tasks)
        self.metadata = dict(metadata)
        self.transition = dict(transition)
        if latent.dim != vae.latent_dim:
            raise NCDSError(f"the latent field has D={latent.dim}, the VAE's latent dimension is {vae.latent_dim}")

    @property
    def dim(self) -> int:
        return self.vae.config.dim

    @property
    def latent_dim(self) -> int:
        return self.vae.latent_dim

    @property
    def condition_config(self):
        return self.latent.condition_config

    def bind(self, condition) -> LatentSkill:
        """The latent skill of one condition: its field is f(·; ϖ), its dataset the nearest task's."""
        bound = self.latent.bind(condition)
        return LatentSkill(self.vae, bound, self.tasks[bound.task], {**self.metadata, "bound_task": bound.task},
                           self.transition)

    def velocity(self, x, condition):
        """ẋ for one state (D,) or a batch (B, D) at one condition."""
        return self.bind(condition).velocity(x)

    def rollout(self, x0, steps: int, condition, dt=None, method: str = "rk4"):
        """Integral curves at one condition (in the chart, decoded)."""
        return self.bind(condition).rollout(x0, steps, dt, method)

    def to_dict(self) -> dict:
        return {"format": SKILL_FORMAT, "version": SKILL_VERSION, "kind": "conditional-latent",
                "ncds_drake_version": __version__, "vae_config": self.vae.config.to_dict(),
                "vae_state": {k: v.detach().cpu().float() for k, v in self.vae.state_dict().items()},
                "latent": self.latent.to_dict(), "tasks": [_tensors(t.to_arrays()) for t in self.tasks],
                "metadata": self.metadata, "transition": self.transition}

    def save(self, path):
        return atomic_write(path, lambda f: torch.save(self.to_dict(), f), binary=True)

    @classmethod
    def from_dict(cls, d: dict, path) -> "ConditionalLatentSkill":
        try:
            vae = LatentVAE(VAEConfig(**d["vae_config"]))
            vae.load_state_dict(d["vae_state"])
            latent = ConditionalSkill.from_dict(d["latent"], path)
            tasks = [Dataset.from_arrays(_arrays(t)) for t in d["tasks"]]
            return cls(vae, latent, tasks, d["metadata"], d["transition"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise SkillFileError(path, f"conditional latent skill file is incomplete or inconsistent: {exc}") from None


def train_conditional_latent_skill(data: ConditionalDataset, latent_dim: int, model_config: NCDSConfig | None = None,
                                   train_config: TrainConfig | None = None, vae_train: TrainConfig | None = None,
                                   vae_options: dict | None = None, equilibrium: str | None = None):
    """Train the VAE on all tasks, encode each, and one conditional NCDS on the codes."""
    from ncds_drake.train import fit_latent_vae
    from ncds_drake.train_conditional import default_equilibrium, train_conditional_skill
    equilibrium = equilibrium or default_equilibrium(data)
    if equilibrium == "condition":
        raise NCDSError("in latent space the equilibrium must be 'common' or 'task' (a target in the condition "
                        "is an ambient point, not a latent code); use a label condition for per-task targets")
    started = time.perf_counter()
    cfg = train_config or TrainConfig()
    combined = data.combined()
    vae, vae_history = fit_latent_vae(combined, latent_dim, vae_train or cfg, vae_options)
    codes = ConditionalDataset(f"latent:{data.name}", [latent_dataset(vae, t) for t in data.tasks], data.kind,
                               data.conditions, data.task_names, data.images, data.image_labels)
    mcfg = model_config or NCDSConfig(dim=latent_dim)
    if mcfg.dim != latent_dim:
        mcfg = NCDSConfig(**{**asdict(mcfg), "dim": latent_dim})
    latent = train_conditional_skill(codes, mcfg, cfg, equilibrium=equilibrium)
    with torch.no_grad():
        r = torch.cat([vae.encode(torch.as_tensor(p, dtype=torch.float32))[1].norm(dim=-1)
                       for t in data.tasks for p in t.positions])
    transition = {"rate": default_transition_rate(combined), "tolerance": max(float(r.max()), 1e-6)}
    metadata = {"dataset": data.name, "units": data.units, "kind": "conditional-latent", "latent_dim": latent_dim,
                "vae_seconds": float(vae_history["seconds"]), "vae_epochs": int(vae_history["epochs"]),
                "training_seconds": time.perf_counter() - started,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    return ConditionalLatentSkill(vae, latent, data.tasks, metadata, transition)
