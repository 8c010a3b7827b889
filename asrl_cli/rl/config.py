"""The trainer's config is the scenario's `training:` block (asrl_cli/scenario/training.py):
one definition, with the paper's defaults, validated with file positions like every other key."""

from asrl_cli.scenario.training import TrainConfig

__all__ = ["TrainConfig"]
