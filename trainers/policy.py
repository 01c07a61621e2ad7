"""Trained policies as plain ``obs -> action`` callables, found by name or path.

A policy is a policy file (``policy.json`` + ``policy.npz``, ``trainers.policy_file``):
arrays and JSON, loaded without unpickling anything. Names:

- ``"zero"``: the built-in policy that always acts 0 (the reference tracked by the PD
  law and the foot offsets alone), a baseline;
- a shipped policy's name (``walk``: ``assets/policies/walk/policy.json``). A bare
  name that is a shipped policy always means it, whatever the working directory holds;
  write ``./walk`` for a folder of that name;
- a run directory, a ``policy.json`` / ``policy_<steps>.json`` (or its ``.npz``), or an
  SB3 ``model.zip`` / ``model_<steps>.zip`` whose policy file lies beside it.

An SB3 ``model.zip`` without a policy file (a run from before the format, or from
plain SB3) is only read with ``trust_pickle`` (``--trust-pickle``): SB3 pickles part of
it, and unpickling runs whatever code its author put in.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from srb_env.locations import policies_dir
from trainers.checkpoints import CHECKPOINT_DIR, policy_path_for
from trainers.policy_file import ObsNormalizer, PolicyFile, read_policy_file

#: Shipped policies: ``assets/policies/<name>/policy.json`` (package data when installed).
POLICY_DIR = policies_dir()
ZERO_POLICY = "zero"
#: The env of policies that do not say where they were trained (the zero policy).
DEFAULT_ENV_ID = "SRBTrack-Walk-v0"
POLICY_FILE = "policy.json"


class UntrustedPickleError(ValueError):
    """An SB3 pickle that was not trusted explicitly; the message says why and what to do."""


class Policy:
    """Deterministic action of a PPO policy (or of the zero policy when ``actor`` is None).

    Args:
        name: what to call it (stored in rollout files and reports).
        actor: the policy MLP, or None for the zero policy.
        normalizer: the observation transform, or None when training did not normalise.
        trained_on: (env id, env keywords) of its training run, when known.
        run_kwargs: env keywords it plays with over its training keywords (its policy
            file's ``run_kwargs``: e.g. no training pushes, a clock rule turned on).
    """

    def __init__(
        self,
        name: str,
        actor: MlpActor | None = None,
        normalizer: ObsNormalizer | None = None,
        trained_on: tuple[str, dict[str, Any]] | None = None,
        run_kwargs: dict[str, Any] | None = None,
    ):
        self.name, self.actor, self.normalizer, self.trained_on = (
            name,
            actor,
            normalizer,
            trained_on,
        )
        self.run_kwargs = dict(run_kwargs or {})

    @classmethod
    def of_file(cls, name: str, contents: PolicyFile) -> Policy:
        """The policy a policy file holds."""
        return cls(
            name,
            MlpActor(contents),
            contents.normalizer,
            (contents.env_id, contents.env_kwargs),
            contents.run_kwargs,
        )

    @classmethod
    def load(cls, name_or_path: str | Path, trust_pickle: bool = False) -> Policy:
        """A policy by name or path (module docs).

        Args:
            name_or_path: the name or path.
            trust_pickle: read an SB3 ``model.zip`` that has no policy file beside it
                (unpickling it runs any code its author put in).

        Raises:
            FileNotFoundError: nothing of that name; the message lists the shipped policies.
            UntrustedPickleError: only SB3 pickles there, and ``trust_pickle`` is False.
            PolicyFormatError: a policy file that cannot be used (message names it).
        """
        name = str(name_or_path)
        if name == ZERO_POLICY:
            return cls(name)
        return cls.of_file(name, read_policy(name_or_path, trust_pickle))

    def env_for(self, env_id: str | None, env_kwargs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        """The env to run it on: ``env_id`` or the one it was trained on (or the walk), with
        (when the env is its training env) its training keywords updated by its run-time
        keywords, then by ``env_kwargs``."""
        trained_id, trained_kwargs = self.trained_on or (DEFAULT_ENV_ID, {})
        chosen = env_id or trained_id
        base = {**trained_kwargs, **self.run_kwargs} if chosen == trained_id else {}
        return chosen, {**base, **env_kwargs}

    @classmethod
    def from_model(cls, model: PPO, env: VecEnv) -> Policy:
        """The policy being trained, normalising as ``env`` does now (if it does)."""
        normalizer = env if isinstance(env, VecNormalize) else None
        return cls.of_file("training", PolicyFile.of_model(model, normalizer, "", {}))

    def __call__(self, obs: np.ndarray, action_dim: int) -> np.ndarray:
        """Action (float32) for one observation.

        Raises:
            ValueError: an observation or action of another size than the policy's.
        """
        if self.actor is None:
            return np.zeros(action_dim, dtype=np.float32)
        if obs.shape != (self.actor.obs_size,) or action_dim != self.actor.action_size:
            raise ValueError(
                f"policy {self.name!r} maps {self.actor.obs_size} observations to "
                f"{self.actor.action_size} actions; this env has {obs.shape} and {action_dim}"
            )
        if self.normalizer is not None:
            obs = self.normalizer(obs)
        return self.actor(obs).astype(np.float32)


class MlpActor:
    """The deterministic action of an SB3 ``MlpPolicy`` with tanh layers, in numpy.

    The Gaussian's mean through the policy MLP and ``action_net``, clipped to the action
    space as ``PPO.predict`` does. It computes what ``model.predict(obs,
    deterministic=True)`` does (tested) in about a tenth of the time here, which is what
    the runtime figures of the paper's Table 1 measure.
    """

    def __init__(self, contents: PolicyFile):
        names = [f"mlp_extractor.policy_net.{2 * i}" for i in range(len(contents.policy_hidden))]
        names.append("action_net")
        p = contents.params
        self.layers = [
            (p[f"{n}.weight"].T.astype(np.float32), p[f"{n}.bias"].astype(np.float32))
            for n in names
        ]
        self.low, self.high = contents.action_low, contents.action_high
        self.obs_size, self.action_size = contents.obs_size, contents.action_size

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        for weight, bias in self.layers[:-1]:
            x = np.tanh(x @ weight + bias)
        weight, bias = self.layers[-1]
        return np.clip(x @ weight + bias, self.low, self.high)


def read_policy(name_or_path: str | Path, trust_pickle: bool = False) -> PolicyFile:
    """The contents of a policy named as ``Policy.load`` takes it (but not ``"zero"``).

    Raises:
        FileNotFoundError, UntrustedPickleError, PolicyFormatError: as ``Policy.load``.
    """
    path = resolve_policy(name_or_path)
    if path.suffix != ".zip":
        return read_policy_file(path)
    if not trust_pickle:
        raise UntrustedPickleError(
            f"{path}: an SB3 model without a policy file ({policy_path_for(path).name}) "
            "beside it. Loading it unpickles, and unpickling runs any code its author put "
            "in it. If you trust where it comes from, pass --trust-pickle, or convert it "
            f"once: srb-export-policy {path} --trust-pickle"
        )
    from trainers.export_policy import read_sb3_policy  # the one place that unpickles

    return read_sb3_policy(path)


def shipped_policies() -> list[str]:
    """Names of the policies under ``assets/policies``."""
    return sorted(p.parent.name for p in POLICY_DIR.glob(f"*/{POLICY_FILE}"))


def newest_checkpoint_policy(run_dir: Path) -> Path | None:
    """The policy file of a run directory's newest checkpoint
    (``checkpoints/policy_<steps>.json`` with the most steps), or None."""
    found = []
    for candidate in (run_dir / CHECKPOINT_DIR).glob("policy_*.json"):
        steps = candidate.stem.removeprefix("policy_")
        if steps.isdigit():
            found.append((int(steps), candidate))
    return max(found)[1] if found else None


def resolve_policy(name_or_path: str | Path) -> Path:
    """The file a policy name or path names: a policy file (``.json``), or an SB3
    ``.zip`` when no policy file lies beside it.

    Raises:
        FileNotFoundError: nothing of that name.
    """
    name = str(name_or_path)
    if name in shipped_policies():  # a built-in name is never shadowed by a local folder
        return POLICY_DIR / name / POLICY_FILE
    path = Path(name_or_path)
    if path.is_dir():
        for candidate in (path / POLICY_FILE, path / "model.zip"):
            if candidate.is_file():
                return candidate
        newest = newest_checkpoint_policy(path)
        if newest is not None:
            print(
                f"srb-track: {path} has no {POLICY_FILE} or model.zip (stopped early?): using "
                f"its newest checkpoint {newest} (trained on its run's env)",
                file=sys.stderr,
            )
            return newest
    elif path.is_file():
        if path.suffix == ".npz":
            return path.with_suffix(".json")
        if path.suffix == ".zip" and policy_path_for(path).is_file():
            return policy_path_for(path)
        if path.suffix in (".json", ".zip"):
            return path
    raise FileNotFoundError(
        f"policy {name!r}: no {POLICY_FILE} or model.zip there; shipped policies: "
        f"{shipped_policies()} (or {ZERO_POLICY!r}, or a run directory)"
    )
