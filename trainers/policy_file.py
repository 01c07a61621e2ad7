"""The policy file: network weights and observation statistics as arrays, config as JSON.

A policy is two files written by ``write_policy_file``, read back without unpickling
anything (``np.load(..., allow_pickle=False)``, ``json``)::

    policy.json   format, env id, training keywords, run-time keywords, sizes,
                  network layout, normaliser settings, sha256 of the arrays file
                  (the pair is written npz first, JSON last)
    policy.npz    params/<name>       the SB3 MlpPolicy's state_dict (float32)
                  adam/<name>/<slot>  Adam's state per parameter, for fine-tuning
                  action/low, action/high
                  normalizer/mean, normalizer/var, normalizer/training_var (float64)

``normalizer/var`` is the variance inference divides by, VecNormalize's formula
``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``: an input that never
varied in training (variance below ``CONSTANT_INPUT_VAR``, e.g. the terrain samples of a
flat-ground policy) has ``var = inf``, so it normalises to exactly 0 (its training mean)
instead of ``obs / sqrt(epsilon)``, read by weights that never trained. The SB3 export
(``vecnormalize.pkl`` beside ``model.zip``) holds the same ``var``, so SB3's
``VecNormalize.normalize_obs`` gives the same inputs. ``normalizer/training_var`` is the
running variance itself, which fine-tuning (``--init-from``) re-estimates.

``env_kwargs`` are the env keywords the policy was trained under, as trained;
``run_kwargs`` (format version 2) are the settings it plays with on top of them, where
those differ: no training pushes or reset noise, a contact-timing rule turned on at run
time. A policy plays with ``{**env_kwargs, **run_kwargs}`` (one level: a key given
replaces the trained value whole). Version 1 files, which had one ``env_kwargs`` for
both, read with no run-time keywords.
"""

from __future__ import annotations

import copy
import hashlib
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO

from srb_env.atomic import atomic_path

POLICY_FORMAT = "srb-track-policy"
POLICY_FORMAT_VERSION = 2
#: Versions read: 1 is 2 without ``run_kwargs``.
READ_VERSIONS = (1, 2)
#: Training variance below which an observation entry counts as never varied:
#: (1 mm)^2 for a height; VecNormalize starts its variance at 1 and averages it down.
CONSTANT_INPUT_VAR = 1e-6
#: The network layout written and read: SB3's ``MlpPolicy`` with separate policy and
#: value MLPs of tanh layers (supplement 5; ``trainers.train.new_model``).
NETWORK_KIND = "sb3-mlp-policy"
ACTIVATIONS = ("tanh",)
#: Adam's state per parameter (torch names).
ADAM_SLOTS = ("step", "exp_avg", "exp_avg_sq")


class PolicyFormatError(ValueError):
    """A policy file that cannot be used; the message names the file and the field."""


def inference_var(training_var: np.ndarray) -> np.ndarray:
    """The variance to normalise by: ``inf`` (normalised input 0) where the training
    variance is below ``CONSTANT_INPUT_VAR``, the training variance elsewhere."""
    var = np.asarray(training_var, dtype=np.float64)
    return np.where(var < CONSTANT_INPUT_VAR, np.inf, var)


@dataclass(frozen=True)
class ObsNormalizer:
    """VecNormalize's observation transform with fixed statistics.

    Attributes:
        mean: (n_obs,) training mean.
        var: (n_obs,) variance divided by (``inference_var`` of ``training_var``).
        training_var: (n_obs,) the running variance of training.
        count: samples the statistics average.
        epsilon: added to ``var`` under the square root.
        clip_obs: bound of the normalised observation.
    """

    mean: np.ndarray
    var: np.ndarray
    training_var: np.ndarray
    count: float
    epsilon: float
    clip_obs: float

    @classmethod
    def of(cls, vec_normalize: Any) -> ObsNormalizer:
        """The statistics of a ``VecNormalize`` (copied), with the never-varied rule."""
        rms = vec_normalize.obs_rms
        # An SB3 export holds inf for the never-varied inputs: their running variance
        # was below CONSTANT_INPUT_VAR, and 0 stands for it.
        training_var = np.where(np.isinf(rms.var), 0.0, rms.var).astype(np.float64)
        return cls(
            mean=np.array(rms.mean, dtype=np.float64),
            var=inference_var(rms.var),
            training_var=training_var,
            count=float(rms.count),
            epsilon=float(vec_normalize.epsilon),
            clip_obs=float(vec_normalize.clip_obs),
        )

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """(n_obs,) normalised observation, computed as ``VecNormalize.normalize_obs``."""
        return np.clip(
            (obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs
        )

    def save_into_vec_normalize(self, vec_normalize: Any, path: Path) -> None:
        """Write ``vec_normalize`` (SB3 pickle, atomically) with these statistics in place
        of its own, for the SB3 export: its ``normalize_obs`` is then this transform.
        ``vec_normalize`` itself is left as it was."""
        own, training = vec_normalize.obs_rms, vec_normalize.training
        exported = copy.deepcopy(own)
        exported.mean, exported.var = self.mean.copy(), self.var.copy()
        vec_normalize.obs_rms, vec_normalize.training = exported, False
        try:
            with atomic_path(path) as tmp:
                vec_normalize.save(str(tmp))
        finally:
            vec_normalize.obs_rms, vec_normalize.training = own, training


@dataclass(frozen=True)
class PolicyFile:
    """A policy's contents.

    Attributes:
        env_id: the Gymnasium id it was trained on.
        env_kwargs: that env's keywords in training.
        samples: samples it was trained on.
        policy_hidden: hidden layer widths of the policy MLP.
        value_hidden: hidden layer widths of the value MLP.
        params: the SB3 policy's ``state_dict`` as float32 arrays.
        action_low: (n_action,) lower bound of the action space.
        action_high: (n_action,) upper bound.
        normalizer: observation statistics, or None for a run without normalisation.
        adam: per parameter name, Adam's state (``ADAM_SLOTS``), or None.
        run_kwargs: env keywords it plays with over ``env_kwargs`` (module docs).
    """

    env_id: str
    env_kwargs: dict[str, Any]
    samples: int
    policy_hidden: tuple[int, ...]
    value_hidden: tuple[int, ...]
    params: dict[str, np.ndarray]
    action_low: np.ndarray
    action_high: np.ndarray
    normalizer: ObsNormalizer | None
    adam: dict[str, dict[str, np.ndarray]] | None
    run_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def obs_size(self) -> int:
        return int(self.params["mlp_extractor.policy_net.0.weight"].shape[1])

    @property
    def action_size(self) -> int:
        return int(self.action_low.shape[0])

    @classmethod
    def of_model(
        cls, model: PPO, vec_normalize: Any, env_id: str, env_kwargs: dict[str, Any]
    ) -> PolicyFile:
        """The contents of an SB3 PPO ``MlpPolicy`` and its ``VecNormalize`` (or None).

        Raises:
            PolicyFormatError: a network this format does not describe.
        """
        policy = model.policy
        if policy.activation_fn is not torch.nn.Tanh:
            raise PolicyFormatError(f"activation {policy.activation_fn.__name__}: only Tanh")
        arch = policy.net_arch
        if not isinstance(arch, dict):  # SB3 takes a list for shared widths
            arch = {"pi": list(arch), "vf": list(arch)}
        params = {k: v.detach().cpu().numpy().copy() for k, v in policy.state_dict().items()}
        names = [name for name, _ in policy.named_parameters()]
        state = policy.optimizer.state_dict()["state"]
        adam = {
            names[i]: {slot: slots[slot].detach().cpu().numpy().copy() for slot in ADAM_SLOTS}
            for i, slots in state.items()
        }
        return cls(
            env_id=env_id,
            env_kwargs=dict(env_kwargs),
            samples=int(model.num_timesteps),
            policy_hidden=tuple(int(w) for w in arch["pi"]),
            value_hidden=tuple(int(w) for w in arch["vf"]),
            params=params,
            action_low=np.array(model.action_space.low, dtype=np.float32),
            action_high=np.array(model.action_space.high, dtype=np.float32),
            normalizer=None if vec_normalize is None else ObsNormalizer.of(vec_normalize),
            adam=adam or None,
        )

    def load_into(self, model: PPO) -> None:
        """Set ``model``'s policy weights (and Adam's state, when held) to these.

        Raises:
            PolicyFormatError: the model's network has other layers or shapes.
        """
        policy = model.policy
        try:
            policy.load_state_dict({k: torch.from_numpy(v) for k, v in self.params.items()})
        except RuntimeError as err:  # torch's missing keys or size mismatch
            raise PolicyFormatError(f"its network does not fit: {err}") from err
        if self.adam is not None:
            optimizer = policy.optimizer.state_dict()  # keeps the run's own param groups
            names = [name for name, _ in policy.named_parameters()]
            optimizer["state"] = {
                i: {slot: torch.from_numpy(v) for slot, v in self.adam[name].items()}
                for i, name in enumerate(names)
            }
            policy.optimizer.load_state_dict(optimizer)


def arrays_path_for(json_path: Path) -> Path:
    """The arrays file of a policy file: ``policy.json`` -> ``policy.npz``."""
    return json_path.with_suffix(".npz")


def expected_param_shapes(
    obs_size: int, action_size: int, policy_hidden: tuple[int, ...], value_hidden: tuple[int, ...]
) -> dict[str, tuple[int, ...]]:
    """State-dict names and shapes of SB3's ``MlpPolicy`` (tanh layers at odd indices)."""
    shapes: dict[str, tuple[int, ...]] = {"log_std": (action_size,)}
    for net, widths in (("policy_net", policy_hidden), ("value_net", value_hidden)):
        previous = obs_size
        for i, width in enumerate(widths):
            shapes[f"mlp_extractor.{net}.{2 * i}.weight"] = (width, previous)
            shapes[f"mlp_extractor.{net}.{2 * i}.bias"] = (width,)
            previous = width
    shapes["action_net.weight"] = (action_size, policy_hidden[-1])
    shapes["action_net.bias"] = (action_size,)
    shapes["value_net.weight"] = (1, value_hidden[-1])
    shapes["value_net.bias"] = (1,)
    return shapes


def write_policy_file(path: str | Path, policy: PolicyFile) -> Path:
    """Write ``policy`` as ``path`` (JSON) and its arrays file, each atomically, the JSON
    last (it holds the arrays' hash, so a pair from two different saves is refused)."""
    path = Path(path)
    arrays = {f"params/{k}": v for k, v in policy.params.items()}
    arrays["action/low"], arrays["action/high"] = policy.action_low, policy.action_high
    for name, slots in (policy.adam or {}).items():
        arrays.update({f"adam/{name}/{slot}": v for slot, v in slots.items()})
    norm = policy.normalizer
    if norm is not None:
        arrays["normalizer/mean"] = norm.mean
        arrays["normalizer/var"] = norm.var
        arrays["normalizer/training_var"] = norm.training_var
    npz = arrays_path_for(path)
    with atomic_path(npz) as tmp:
        with tmp.open("wb") as f:
            np.savez(f, **arrays)
        digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
    doc = {
        "format": POLICY_FORMAT,
        "format_version": POLICY_FORMAT_VERSION,
        "arrays": npz.name,
        "arrays_sha256": digest,
        "env_id": policy.env_id,
        "env_kwargs": policy.env_kwargs,
        "run_kwargs": policy.run_kwargs,
        "samples": policy.samples,
        "observation_size": policy.obs_size,
        "action_size": policy.action_size,
        "network": {
            "kind": NETWORK_KIND,
            "activation": "tanh",
            "policy_hidden": list(policy.policy_hidden),
            "value_hidden": list(policy.value_hidden),
        },
        "normalizer": None
        if norm is None
        else {
            "epsilon": norm.epsilon,
            "clip_obs": norm.clip_obs,
            "count": norm.count,
            "constant_input_var": CONSTANT_INPUT_VAR,
        },
    }
    _write_doc(path, doc)
    return path


def _write_doc(path: Path, doc: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")


def _get(doc: dict, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    value = doc.get(key)
    if not isinstance(value, kind) or isinstance(value, bool):  # JSON true is no number
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise PolicyFormatError(f"{where}: field {key!r} is {value!r}; expected {names}")
    return value


def _widths(doc: dict, key: str, where: str) -> tuple[int, ...]:
    widths = _get(doc, key, list, where)
    if not widths or not all(
        isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in widths
    ):
        raise PolicyFormatError(f"{where}: field {key!r} is {widths!r}; expected widths > 0")
    return tuple(widths)


def _read_doc(path: Path) -> dict:
    """The policy file's JSON, checked to be this format and version."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PolicyFormatError(f"{path}: not a readable policy JSON file ({err})") from err
    where = str(path)
    if not isinstance(doc, dict) or doc.get("format") != POLICY_FORMAT:
        raise PolicyFormatError(f"{where}: not a {POLICY_FORMAT} file (field 'format')")
    version = _get(doc, "format_version", int, where)
    if version not in READ_VERSIONS:
        raise PolicyFormatError(
            f"{where}: format_version {version}; this version reads {READ_VERSIONS}"
        )
    return doc


def _hidden_widths(doc: dict, where: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(policy, value) hidden layer widths of the field ``network``."""
    network = _get(doc, "network", dict, where)
    net_where = f"{where}: network"
    if network.get("kind") != NETWORK_KIND or network.get("activation") not in ACTIVATIONS:
        raise PolicyFormatError(
            f"{net_where}: kind {network.get('kind')!r}, activation {network.get('activation')!r};"
            f" expected {NETWORK_KIND!r} with one of {ACTIVATIONS}"
        )
    return _widths(network, "policy_hidden", net_where), _widths(network, "value_hidden", net_where)


def _read_arrays(path: Path, doc: dict) -> dict[str, np.ndarray]:
    """The arrays file named by ``doc``, checked to be the one saved with it."""
    where, npz = str(path), arrays_path_for(path)
    if _get(doc, "arrays", str, where) != npz.name:
        raise PolicyFormatError(
            f"{where}: field 'arrays' is {doc['arrays']!r}; expected {npz.name!r}"
        )
    if not npz.is_file():
        raise PolicyFormatError(f"{where}: its arrays file {npz} is missing")
    data = npz.read_bytes()
    if hashlib.sha256(data).hexdigest() != _get(doc, "arrays_sha256", str, where):
        raise PolicyFormatError(
            f"{npz}: does not match {path.name} (arrays_sha256): the two come from different "
            "saves; export the policy again"
        )
    try:
        with np.load(npz, allow_pickle=False) as f:
            return {name: f[name] for name in f.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise PolicyFormatError(f"{npz}: not a readable arrays file ({err})") from err


@dataclass(frozen=True)
class _Arrays:
    """The arrays of one arrays file ``npz``, taken by name with their checks."""

    npz: Path
    arrays: dict[str, np.ndarray]

    def take(self, name: str, shape: tuple[int, ...], allow_inf: bool = False) -> np.ndarray:
        """Array ``name``: floats of ``shape``, finite (no NaN with ``allow_inf``)."""
        if name not in self.arrays:
            raise PolicyFormatError(f"{self.npz}: array {name!r} is missing")
        value = self.arrays[name]
        if value.shape != shape or value.dtype.kind != "f":
            raise PolicyFormatError(
                f"{self.npz}: array {name!r} is {value.dtype} of shape {value.shape}; expected "
                f"floats of shape {shape}"
            )
        bad = np.isnan(value) if allow_inf else ~np.isfinite(value)
        if bad.any():
            raise PolicyFormatError(f"{self.npz}: array {name!r} holds NaN or infinite values")
        return value


def _normalizer(norm_doc: dict, arrays: _Arrays, obs_size: int, where: str) -> ObsNormalizer:
    """The observation normaliser: statistics from ``arrays``, settings from ``norm_doc``."""
    norm_where = f"{where}: normalizer"
    var = arrays.take("normalizer/var", (obs_size,), allow_inf=True)
    training_var = arrays.take("normalizer/training_var", (obs_size,))
    if (var <= 0).any() or (training_var < 0).any():
        raise PolicyFormatError(f"{arrays.npz}: normalizer variances must be >= 0")
    return ObsNormalizer(
        mean=arrays.take("normalizer/mean", (obs_size,)),
        var=var,
        training_var=training_var,
        count=float(_get(norm_doc, "count", (int, float), norm_where)),
        epsilon=float(_get(norm_doc, "epsilon", (int, float), norm_where)),
        clip_obs=float(_get(norm_doc, "clip_obs", (int, float), norm_where)),
    )


def read_policy_file(path: str | Path) -> PolicyFile:
    """Read and check a policy file (JSON and its arrays); nothing is unpickled.

    Raises:
        FileNotFoundError: no such file.
        PolicyFormatError: unreadable, another format or version, arrays from another
            save, a missing field or array, a wrong shape or a NaN; the message names
            the file and the field.
    """
    path = Path(path)
    doc = _read_doc(path)
    where = str(path)
    policy_hidden, value_hidden = _hidden_widths(doc, where)
    obs_size = _get(doc, "observation_size", int, where)
    action_size = _get(doc, "action_size", int, where)
    norm_doc = doc.get("normalizer")
    if norm_doc is not None and not isinstance(norm_doc, dict):
        raise PolicyFormatError(f"{where}: field 'normalizer' must be an object or null")
    arrays = _Arrays(arrays_path_for(path), _read_arrays(path, doc))
    shapes = expected_param_shapes(obs_size, action_size, policy_hidden, value_hidden)
    held = {n.removeprefix("params/") for n in arrays.arrays if n.startswith("params/")}
    if held != set(shapes):
        raise PolicyFormatError(
            f"{arrays.npz}: parameters {sorted(held ^ set(shapes))} do not match the network of "
            f"{path.name} (missing or unexpected)"
        )
    params = {name: arrays.take(f"params/{name}", shape) for name, shape in shapes.items()}
    adam = None
    if any(n.startswith("adam/") for n in arrays.arrays):
        adam = {
            name: {
                slot: arrays.take(f"adam/{name}/{slot}", () if slot == "step" else shape)
                for slot in ADAM_SLOTS
            }
            for name, shape in shapes.items()
        }
    normalizer = None if norm_doc is None else _normalizer(norm_doc, arrays, obs_size, where)
    return PolicyFile(
        env_id=_get(doc, "env_id", str, where),
        env_kwargs=_get(doc, "env_kwargs", dict, where),
        samples=_get(doc, "samples", int, where),
        policy_hidden=policy_hidden,
        value_hidden=value_hidden,
        params=params,
        action_low=arrays.take("action/low", (action_size,)),
        action_high=arrays.take("action/high", (action_size,)),
        normalizer=normalizer,
        adam=adam,
        run_kwargs={} if doc["format_version"] == 1 else _get(doc, "run_kwargs", dict, where),
    )


def write_run_kwargs(path: str | Path, run_kwargs: dict[str, Any]) -> Path:
    """Set the run-time keywords of the policy file ``path`` (atomically, as version 2);
    its training keywords and arrays stay as they are.

    Raises:
        FileNotFoundError, PolicyFormatError: as :func:`read_policy_file`.
    """
    path = Path(path)
    read_policy_file(path)  # the pair is checked before anything is rewritten
    doc: dict[str, Any] = {}
    for key, value in _read_doc(path).items():  # the arrays file and its hash untouched
        if key != "run_kwargs":
            doc[key] = value
        if key == "env_kwargs":
            doc["run_kwargs"] = dict(run_kwargs)
    doc["format_version"] = POLICY_FORMAT_VERSION
    _write_doc(path, doc)
    return path
