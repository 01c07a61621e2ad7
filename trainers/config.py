"""Training configuration: defaults from the supplement, overridable by a TOML file and flags.

Supplement section 5: separate policy and value MLPs of two 64-unit tanh layers, an
update every m = 1024 samples, minibatches of n = 256, gamma = 0.995. The authors'
released code adds lambda = 0.95, clip 0.2, learning rate 1e-4, entropy 0.01 and
running mean/std observation normalisation. One default departs from the
supplement: an update every 16 x 1024 samples, as in the authors' code (measured better,
docs/training.md).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

VEC_ENV_KINDS = ("batched", "subproc", "dummy")
#: Values of ``TrainConfig.backend``: Stable-Baselines3 on this machine, or Ray RLlib
#: (``trainers.rllib_backend``) on its env runners, local or on a Ray cluster.
BACKENDS = ("sb3", "rllib")
#: Values of ``PpoConfig.lr_schedule``.
LR_SCHEDULES = ("constant", "linear")


class ConfigError(ValueError):
    """A configuration value or file that cannot be used; the message names it."""


#: What a field of each annotated type accepts (bools are no numbers: TOML and JSON
#: tell them apart, and ``normalize_obs = "no"`` must not read as true).
_TYPE_CHECKS = {
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "float": (lambda v: isinstance(v, int | float) and not isinstance(v, bool), "a number"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "str | None": (lambda v: v is None or isinstance(v, str), "a string or null"),
    "float | None": (
        lambda v: v is None or (isinstance(v, int | float) and not isinstance(v, bool)),
        "a number or null",
    ),
    "dict[str, Any]": (lambda v: isinstance(v, dict), "a table (JSON object)"),
}


def _check_types(obj: Any, prefix: str = "") -> None:
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        accepts, what = _TYPE_CHECKS.get(f.type, (None, None))
        if accepts is not None and not accepts(value):
            raise ConfigError(f"{prefix}{f.name} = {value!r} must be {what}")


@dataclass(frozen=True)
class PpoConfig:
    """PPO hyperparameters (Stable-Baselines3 names where they exist).

    Attributes:
        samples_per_update: samples collected per update over all envs. The supplement's
            m is 1024; the default is the authors' code's 16 envs x 1024 steps, measured
            to learn the walk stably where 1024 did not (docs/training.md).
        batch_size: minibatch size (supplement n).
        n_epochs: passes over each batch.
        gamma: discount factor.
        gae_lambda: GAE lambda.
        clip_range: PPO ratio clip.
        learning_rate: Adam step size (at the start, for a schedule).
        lr_schedule: "constant" (the authors' setting), or "linear": from learning_rate at
            the first sample to 0 at ``total_steps``.
        ent_coef: entropy bonus.
        vf_coef: value loss weight.
        max_grad_norm: gradient clip.
        hidden_units: units per hidden layer, policy and value alike.
        hidden_layers: hidden layers per network.
        log_std_init: initial log standard deviation of the Gaussian policy.
    """

    samples_per_update: int = 16384
    batch_size: int = 256
    n_epochs: int = 10
    gamma: float = 0.995
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    learning_rate: float = 1e-4
    lr_schedule: str = "constant"
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden_units: int = 64
    hidden_layers: int = 2
    log_std_init: float = 0.0


@dataclass(frozen=True)
class CurriculumConfig:
    """A curriculum over the env's episode randomisation (``env_kwargs["randomize"]``,
    docs/robustness.md): its level rises by ``level_step`` whenever the last
    ``window_episodes`` training episodes survived (reached the time limit) at a rate of
    at least ``survival``; the window then starts afresh at the new level.

    Attributes:
        enabled: whether the run has a curriculum.
        window_episodes: training episodes the rolling survival is taken over, >= 1.
        survival: the rate that raises the level, in [0, 1].
        level_step: how much the level rises, in (0, 1].
        start_level: the first level, in [0, 1]; None: the env's ``randomize.level``.
    """

    enabled: bool = False
    window_episodes: int = 200
    survival: float = 0.8
    level_step: float = 0.1
    start_level: float | None = None

    def check(self) -> None:
        """Raises ConfigError naming a bad field."""
        _check_types(self, "curriculum.")
        if self.window_episodes < 1:
            raise ConfigError(f"curriculum.window_episodes = {self.window_episodes} must be >= 1")
        if not 0 <= self.survival <= 1:
            raise ConfigError(f"curriculum.survival = {self.survival} must be in [0, 1]")
        if not 0 < self.level_step <= 1:
            raise ConfigError(f"curriculum.level_step = {self.level_step} must be in (0, 1]")
        if self.start_level is not None and not 0 <= self.start_level <= 1:
            raise ConfigError(f"curriculum.start_level = {self.start_level} must be in [0, 1]")


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes:
        env_id: registered Gymnasium id.
        env_kwargs: keywords for ``gym.make``.
        n_envs: environments stepped in parallel per policy call.
        vec_env: how they run: "batched" (``n_workers`` blocks, each stepping its share
            in turn: the first in the main process, the others in a process each; see
            ``trainers.batched_vec_env``), "subproc" (one process per env) or "dummy"
            (all in the main process).
        n_workers: blocks for "batched" (the main process steps one); 0 means one per
            core.
        seed: seeds the policy, the envs (seed + i) and torch.
        total_steps: samples to train for, over all envs.
        checkpoint_every: samples between checkpoints.
        normalize_obs: running mean/std observation normalisation, saved with the model.
        eval_every: samples between evaluations (``eval.csv``, TensorBoard ``eval/``).
        eval_episodes: seeded episodes per evaluation.
        eval_episode_s: length of an evaluation episode (s).
        init_from: a policy (shipped name, run directory or ``model.zip``) whose network
            weights and observation statistics start a new run: fine-tuning, e.g. the
            flat-ground walk under pushes. None: from scratch. A resumed run ignores it
            (its checkpoint holds both).
        backend: "sb3" (Stable-Baselines3, the vector envs above) or "rllib" (Ray
            RLlib's PPO with the same networks, normalisation and PPO settings,
            ``trainers.rllib_backend``; needs the ``ray`` extra).
        env_runners: RLlib env runner processes (0: one per core of this machine); the
            ``n_envs`` envs are shared out evenly among them.
        ray_address: the Ray cluster to join ("auto": the one ``ray start`` began on
            this machine), or None for a Ray of this process's own on this machine.
        ppo: PPO hyperparameters.
        curriculum: a curriculum over the env's ``randomize`` level
            (:class:`CurriculumConfig`; off by default).
    """

    env_id: str = "SRBTrack-Walk-v0"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    n_envs: int = 16
    vec_env: str = "batched"
    n_workers: int = 0
    seed: int = 0
    total_steps: int = 3_000_000
    checkpoint_every: int = 100_000
    normalize_obs: bool = True
    eval_every: int = 100_000
    eval_episodes: int = 10
    eval_episode_s: float = 10.0
    init_from: str | None = None
    backend: str = "sb3"
    env_runners: int = 0
    ray_address: str | None = None
    ppo: PpoConfig = field(default_factory=PpoConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.ppo, PpoConfig):
            raise ConfigError(f"ppo = {self.ppo!r} must be a table of PPO settings")
        if not isinstance(self.curriculum, CurriculumConfig):
            raise ConfigError(f"curriculum = {self.curriculum!r} must be a table of its settings")
        _check_types(self)
        _check_types(self.ppo, "ppo.")
        self.curriculum.check()
        self._check_curriculum()
        self._check_choices()
        self._check_ranges()
        self._check_multiples()

    def _check_curriculum(self) -> None:
        if not self.curriculum.enabled:
            return
        if self.env_kwargs.get("randomize") is None:
            raise ConfigError(
                "curriculum.enabled needs env_kwargs.randomize (the episode randomisation "
                'whose level it raises), e.g. --env-kwargs \'{"randomize": {"level": 0}}\''
            )
        if self.backend != "sb3":
            raise ConfigError("curriculum.enabled is supported with backend = 'sb3' only (yet)")

    def _check_choices(self) -> None:
        if self.ppo.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(
                f"ppo.lr_schedule = {self.ppo.lr_schedule!r}; choose one of {LR_SCHEDULES}"
            )
        if self.vec_env not in VEC_ENV_KINDS:
            raise ConfigError(f"vec_env = {self.vec_env!r}; choose one of {VEC_ENV_KINDS}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend = {self.backend!r}; choose one of {BACKENDS}")
        if self.backend == "rllib" and self.init_from is not None:
            raise ConfigError("init_from is not supported with backend = 'rllib' (yet)")

    def _check_ranges(self) -> None:
        if self.env_runners < 0:
            raise ConfigError(f"env_runners = {self.env_runners} must be >= 0 (0: one per core)")
        if self.n_workers < 0:
            raise ConfigError(f"n_workers = {self.n_workers} must be >= 0 (0: one per core)")
        positive = {
            "n_envs": self.n_envs,
            "total_steps": self.total_steps,
            "checkpoint_every": self.checkpoint_every,
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "eval_episode_s": self.eval_episode_s,
            "ppo.samples_per_update": self.ppo.samples_per_update,
            "ppo.batch_size": self.ppo.batch_size,
            "ppo.n_epochs": self.ppo.n_epochs,
            "ppo.learning_rate": self.ppo.learning_rate,
            "ppo.hidden_units": self.ppo.hidden_units,
            "ppo.hidden_layers": self.ppo.hidden_layers,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ConfigError(f"{name} = {value} must be > 0")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self.ppo, name)
            if not 0 < value <= 1:
                raise ConfigError(f"ppo.{name} = {value} must be in (0, 1]")

    def _check_multiples(self) -> None:
        if self.ppo.samples_per_update % self.n_envs:
            raise ConfigError(
                f"ppo.samples_per_update = {self.ppo.samples_per_update} must be a multiple "
                f"of n_envs = {self.n_envs}"
            )
        if self.ppo.samples_per_update % self.ppo.batch_size:
            raise ConfigError(
                f"ppo.samples_per_update = {self.ppo.samples_per_update} must be a multiple "
                f"of ppo.batch_size = {self.ppo.batch_size}"
            )
        if self.env_runners and self.n_envs % self.env_runners:
            raise ConfigError(
                f"n_envs = {self.n_envs} must be a multiple of env_runners = {self.env_runners}"
                " (the envs are shared out evenly)"
            )

    @property
    def n_steps_per_env(self) -> int:
        """Rollout length per env between updates."""
        return self.ppo.samples_per_update // self.n_envs

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with top-level fields and ``ppo.<name>`` / ``curriculum.<name>`` keys
        changed."""
        nested = {"ppo": {}, "curriculum": {}}
        top = {}
        for key, value in changes.items():
            table, _, name = key.partition(".")
            if name and table in nested:
                nested[table][name] = value
            else:
                top[key] = value
        return dataclasses.replace(
            self,
            **top,
            ppo=dataclasses.replace(self.ppo, **nested["ppo"]),
            curriculum=dataclasses.replace(self.curriculum, **nested["curriculum"]),
        )


def config_from_dict(data: dict[str, Any], source: str) -> TrainConfig:
    """Build a config from a nested dict (a TOML or JSON document), naming unknown keys."""
    data = dict(data)
    tables = {"ppo": PpoConfig, "curriculum": CurriculumConfig}
    nested = {name: data.pop(name, {}) for name in tables}
    for name, value in nested.items():
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {name} = {value!r} must be a table")
    known = {f.name for f in dataclasses.fields(TrainConfig)} - set(tables)
    unknown = [k for k in data if k not in known]
    valid = [f"{sorted(known)}"]
    for name, record in tables.items():
        fields = {f.name for f in dataclasses.fields(record)}
        unknown += [f"{name}.{k}" for k in nested[name] if k not in fields]
        valid.append(f"{name}.{{{', '.join(sorted(fields))}}}")
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown}; valid: {' and '.join(valid)}")
    try:
        return TrainConfig(
            **data,
            ppo=PpoConfig(**nested["ppo"]),
            curriculum=CurriculumConfig(**nested["curriculum"]),
        )
    except TypeError as err:
        raise ConfigError(f"{source}: {err}") from err


def load_config_file(path: str | Path) -> TrainConfig:
    """Read a ``.toml`` or ``.json`` training config."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot parse ({err})") from err
    return config_from_dict(data, str(path))
