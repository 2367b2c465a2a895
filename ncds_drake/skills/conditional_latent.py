"""Conditional NCDS in latent space: one VAE for all tasks, a conditional NCDS on the codes.

The VAE (injective-flow decoder, ``latent.vae``) is trained on every task's demonstrations;
each task is encoded (its own target becomes its own code z*_k = m(x*_k)), and one
conditional NCDS (``fields.conditional``) learns ż = f(z; ϖ) on the codes. At a fixed
condition this is exactly a latent skill: :meth:`ConditionalLatentSkill.bind` returns the
:class:`~ncds_drake.skills.latent.LatentSkill` of that condition, so contraction survives
decoding as for any latent NCDS. The equilibrium must be ``common`` or ``task``: a raw
target in the condition (``condition``) is an ambient point, not a code. Queries take one
condition (for all states of a batch).
"""

import copy

import numpy as np
import torch

from ncds_drake.data.conditional import ConditionalDataset
from ncds_drake.data.dataset import Dataset
from ncds_drake.errors import NCDSError
from ncds_drake.latent.vae import LatentVAE, VAEConfig
from ncds_drake.skills.base import Field, SkillBase, arrays_of, tensors_of
from ncds_drake.skills.conditional import ConditionalSkill
from ncds_drake.skills.latent import LatentSkill


class ConditionalLatentSkill(SkillBase, kind="conditional-latent"):
    """ẋ = J_Φ(u) u̇ with ż = f(z; ϖ): one latent skill per condition (see the module docstring)."""

    is_latent = True
    is_conditional = True

    def __init__(self, vae: LatentVAE, latent: ConditionalSkill, tasks: list[Dataset], metadata: dict,
                 transition: dict):
        self.vae = vae.eval()
        self.latent = latent
        self.tasks = list(tasks)
        self.metadata = dict(metadata)
        self.transition = dict(transition)
        self.dataset = ConditionalDataset("tasks", self.tasks, "label").combined()
        self.chart_skill = None     # a bound latent skill whose chart (VAE, gate, transition) every condition shares
        if latent.dim != vae.latent_dim:
            raise NCDSError(f"the latent field has D={latent.dim}, the VAE's latent dimension is {vae.latent_dim}")

    @property
    def dim(self) -> int:
        return self.vae.config.dim

    @property
    def latent_dim(self) -> int:
        return self.vae.latent_dim

    @property
    def dtype(self) -> torch.dtype:
        return self.vae.center.dtype

    @property
    def target(self) -> np.ndarray:
        return self.bind(self.condition_of(0)).target

    @property
    def condition_config(self):
        return self.latent.condition_config

    @property
    def task_names(self) -> list[str]:
        return self.latent.task_names

    @property
    def equilibrium_rule(self) -> str:
        return self.latent.equilibrium_rule

    def condition_of(self, k: int):
        return self.latent.condition_of(k)

    # A control loop keeps the encoded condition while it does not change.
    def encode_condition(self, condition):
        """(encoded, z*) of one raw condition: the latent field's encoding (``velocity_at``)."""
        if self.chart_skill is None:
            self.chart_skill = self.bind(condition)
        return self.latent.encode_condition(condition)

    def velocity_at(self, x, encoded, z_star) -> np.ndarray:
        """ẋ (D,) at one ambient state and an encoded condition: ż = f(z; ϖ) pushed forward
        through the chart, as the bound latent skill computes it."""
        xt, _ = self.states(x)
        chart = self.chart_skill
        with torch.no_grad():
            u = chart.chart_coordinates(xt)
            z = u[:, :self.latent_dim].contiguous()
            lat = self.latent
            z_dot = lat.scale * lat.model.velocity((z - lat.center.to(z.dtype)) / lat.scale, encoded, z_star)
            return chart.push_forward(u, chart.chart_velocity(u, z_dot))[0].double().numpy()

    def equilibrium_of(self, z_star) -> np.ndarray:
        """The decoded equilibrium μ(z*) (D,) from :meth:`encode_condition`'s model-unit z*."""
        with torch.no_grad():
            z = torch.as_tensor(self.latent.equilibrium_of(z_star), dtype=self.dtype)[None]
            return self.vae.decode(z)[0].double().numpy()

    def to(self, dtype: torch.dtype) -> "ConditionalLatentSkill":
        return ConditionalLatentSkill(copy.deepcopy(self.vae).to(dtype), self.latent.to(dtype), self.tasks,
                                      self.metadata, self.transition)

    def bind(self, condition) -> LatentSkill:
        """The latent skill of one condition: its field is f(·; ϖ), its dataset the nearest task's."""
        bound = self.latent.bind(condition)
        return LatentSkill(self.vae, bound, self.tasks[bound.task], {**self.metadata, "bound_task": bound.task},
                           self.transition)

    def default_dt(self, condition) -> float:
        """The sampling interval of the task nearest the condition (the bound skill's)."""
        return self.bind(condition).dataset.dt

    def field_at(self, condition, batch: int) -> Field:
        return self.bind(condition).field

    def chart_rollout(self, x, steps, dt, method, condition) -> torch.Tensor:
        return self.bind(condition).chart_rollout(x, steps, dt, method, None)

    def payload(self) -> dict:
        return {"vae_config": self.vae.config.to_dict(),
                "vae_state": {k: v.detach().cpu().float() for k, v in self.vae.state_dict().items()},
                "latent": self.latent.to_dict(), "tasks": [tensors_of(t.to_arrays()) for t in self.tasks],
                "metadata": self.metadata, "transition": self.transition}

    @classmethod
    def from_payload(cls, d: dict, path) -> "ConditionalLatentSkill":
        vae = LatentVAE(VAEConfig(**d["vae_config"]))
        vae.load_state_dict(d["vae_state"])
        tasks = [Dataset.from_arrays(arrays_of(t)) for t in d["tasks"]]
        return cls(vae, ConditionalSkill.from_payload(d["latent"], path), tasks, d["metadata"], d["transition"])
