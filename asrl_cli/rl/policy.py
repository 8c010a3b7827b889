"""Running a trained policy: ``LoadedPolicy.load(path).act(obs_batch)``.

Frame stacking is *not* done here: it is an env wrapper (``FrameStack``), because it needs the
episode boundaries that only the env sees. Re-create it from the card::

    policy = LoadedPolicy.load("runs/nav/checkpoints/best.pt")
    env = policy.wrap_env(make_my_env())     # FrameStack(env, card["config"]["frame_stack"])
    policy.check_spaces(env.observation_space, env.action_space)
    obs, _ = env.reset(seed=0)
    action = policy.act(obs[None])[0]

``act`` applies the saved, frozen observation normalisation (the authors' loader silently
skipped it, reference notes 5.1 / 8.13), takes the mean action (or a sample) and clips it to
[-1, 1].
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from asrl_cli.rl.algorithms import algorithm_class
from asrl_cli.rl.checkpoint import PolicyFileError, describe_space, load_policy_file
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.frame_stack import FrameStack
from asrl_cli.rl.normalize import ObsNormalizer


class SpaceMismatchError(ValueError):
    """The env's spaces are not the ones the policy was trained on."""


class LoadedPolicy:
    """A trained ASRL policy with its frozen observation normaliser and training card.

    Build it with ``LoadedPolicy.load(path)``.

    :param model: the policy network (the actor-critic; off-policy: the deterministic actor).
    :param normalizer: frozen observation normaliser.
    :param card: the training card (see ``asrl_cli.rl.checkpoint``).
    :param config: the card's config, validated (default: read from the card).
    """

    def __init__(
        self,
        model: nn.Module,
        normalizer: ObsNormalizer,
        card: dict[str, Any],
        config: TrainConfig | None = None,
    ):
        self.model = model.eval()
        self.normalizer = normalizer
        self.card = card
        self.config = config if config is not None else TrainConfig.from_dict(card["config"])

    @classmethod
    def load(cls, path: str | Path) -> LoadedPolicy:
        """Load a policy file written by the trainer (``last.pt`` / ``best.pt``).

        :param path: the ``.pt`` file.
        :raises PolicyFileError: if the file is unsafe (anything beyond tensors and plain
            Python types), unreadable, or not an asrl policy.
        """
        data = load_policy_file(path)
        card = data["card"]
        try:
            config = TrainConfig.from_dict(card["config"])
            algorithm = algorithm_class(config.algorithm.name)
            obs_dim = int(np.prod(card["observation_space"]["shape"]))
            model = algorithm.build_network(config, obs_dim, card["action_heads"])
            model.load_state_dict(data["state_dict"], strict=True)
            normalizer = algorithm.make_normalizer(config, obs_dim)
            normalizer.load_state_dict(data["obs_normalizer"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise PolicyFileError(f"{path}: policy does not match its card: {err}") from None
        return cls(model, normalizer, card, config)

    # --- metadata ---
    @property
    def frame_stack(self) -> int:
        """Frames the policy expects (``card["config"]["frame_stack"]``)."""
        return int(self.card["config"]["frame_stack"])

    @property
    def action_heads(self) -> dict[str, int]:
        """Ordered head sizes, e.g. ``{"action": 2, "gamma": 1}``."""
        return dict(self.card["action_heads"])

    @property
    def obs_dim(self) -> int:
        """Size of the frame-stacked observation the network takes."""
        return self.model.obs_dim

    @property
    def algorithm(self) -> str:
        """The algorithm that trained it (``asrl`` for cards older than that choice)."""
        return self.config.algorithm.name

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """Wrap an env with the frame stacking this policy was trained with, and its
        algorithm's observation wrapper if it has one (PPO-Saute's budget feature)."""
        stacked = FrameStack(env, self.frame_stack)
        return algorithm_class(self.algorithm).wrap_env(stacked, self.config, False)

    def check_spaces(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        action_heads: dict[str, int] | None = None,
    ) -> None:
        """Raise ``SpaceMismatchError`` (a ``ValueError``) with an explanation if the spaces
        differ from the training ones in type, shape or bounds of the action space.

        :param observation_space: observation space of the (frame-stacked) env.
        :param action_space: action space of the env.
        :param action_heads: the env's ``action_heads``, if known: a gamma head the policy
            does not output (a baseline trained without the safety layer) is named.
        """
        problems: list[str] = []
        want_obs = self.card["observation_space"]
        want_act = self.card["action_space"]
        if not isinstance(observation_space, gym.spaces.Box):
            problems.append(f"observation space is {observation_space}, expected a Box")
        elif list(observation_space.shape) != list(want_obs["shape"]):
            got = int(np.prod(observation_space.shape))
            msg = (
                f"observation shape is {tuple(observation_space.shape)}, the policy expects "
                f"{tuple(want_obs['shape'])} (frame_stack={self.frame_stack})"
            )
            frame = self.card.get("frame_observation_space", {}).get("shape")
            if frame is not None and list(observation_space.shape) == list(frame):
                msg += f"; wrap the env with policy.wrap_env(env) (FrameStack k={self.frame_stack})"
            elif self.frame_stack > 1 and got * self.frame_stack == want_obs["shape"][0]:
                msg += "; the env looks un-stacked: use policy.wrap_env(env)"
            problems.append(msg)
        if not isinstance(action_space, gym.spaces.Box):
            problems.append(f"action space is {action_space}, expected a Box")
        else:
            got_act = describe_space(action_space)
            if got_act["shape"] != list(want_act["shape"]):
                heads = ", ".join(f"{k}={v}" for k, v in self.action_heads.items())
                msg = (
                    f"action shape is {tuple(got_act['shape'])}, the policy outputs "
                    f"{tuple(want_act['shape'])} ({heads})"
                )
                env_gamma = (action_heads or {}).get("gamma", 0)
                if env_gamma and not self.action_heads.get("gamma", 0):
                    msg += (
                        f"; the env's safety layer has a gamma head ({env_gamma} dims, adaptive "
                        f"gamma) that this {self.algorithm} policy, trained without a safety "
                        "layer, does not output: evaluate it on the scenario without the filter "
                        "(agents.ego.safety.filter: false), or shield it with a fixed gamma "
                        "(--set safety.class_k.gamma=fixed --set safety.class_k.value=G)"
                    )
                problems.append(msg)
            elif not (
                np.allclose(got_act["low"], want_act["low"])
                and np.allclose(got_act["high"], want_act["high"])
            ):
                problems.append(
                    f"action bounds differ: env low/high {got_act['low']}/{got_act['high']}, "
                    f"trained with {want_act['low']}/{want_act['high']}"
                )
        if problems:
            raise SpaceMismatchError(
                "policy/env space mismatch (scenario sha256 "
                f"{self.card.get('scenario', {}).get('sha256', '?')[:12]}): " + "; ".join(problems)
            )

    # --- inference ---
    @torch.inference_mode()
    def act(
        self,
        obs_batch: np.ndarray,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Actions for a batch of frame-stacked observations.

        :param obs_batch: (B, obs_dim) raw observations (or one (obs_dim,) observation).
        :param deterministic: mean action (True) or a sample from the policy.
        :param generator: the sample's noise source (default: torch's global RNG).
        :return: float32 actions (B, action_dim) (or (action_dim,)), clipped to [-1, 1].
        """
        obs = np.asarray(obs_batch, dtype=np.float64)
        single = obs.ndim == 1
        if single:
            obs = obs[None]
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise SpaceMismatchError(
                f"act() needs observations of shape (B, {self.obs_dim}), got {obs_batch.shape}"
                f" (frame_stack={self.frame_stack}; did you wrap the env with wrap_env?)"
            )
        x = torch.from_numpy(self.normalizer(obs, update=False))
        if deterministic:
            action = self.model.mean_action(x)
        else:
            action = self.model.sample(x, generator)
        out = action.clamp(-1.0, 1.0).numpy().astype(np.float32)
        return out[0] if single else out
