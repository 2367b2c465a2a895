"""Training loops: the shared optimiser loop (``loop``), plain skills (``plain``), latent
skills through a VAE (``latent``) and conditional skills (``conditional``)."""

from ncds_drake.training.conditional import train_conditional_latent_skill, train_conditional_skill
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig, TrainingError
from ncds_drake.training.plain import train_skill

__all__ = ["TrainConfig", "TrainingError", "train_conditional_latent_skill", "train_conditional_skill",
           "train_latent_skill", "train_skill"]
