"""The portable policy file: a learned agent's network as numpy arrays (``.npz``).

A policy file is an uncompressed-or-compressed numpy ``.npz`` archive read with
``allow_pickle=False`` (no code is ever loaded), holding:

=====================  ===========  ==============================================
entry                  dtype        shape / content
=====================  ===========  ==============================================
``metadata``           str (0-d)    a JSON object, see below
``layer{i}.weight``    float32      (out, in): ``nn.Linear.weight`` of layer i
``layer{i}.bias``      float32      (out,)
``obs_mean``           float64      (obs_dim,): ``VecNormalize.obs_rms.mean``
``obs_var``            float64      (obs_dim,): ``VecNormalize.obs_rms.var``
=====================  ===========  ==============================================

Layers are numbered from 0 (input side); the hidden activation follows every
layer but the last. ``obs_mean`` and ``obs_var`` are present exactly when
``metadata["normalize_obs"]`` is true.

The metadata record:

* ``format`` (``"oasmc-gym-policy"``) and ``version`` (``1``);
* ``algorithm`` (``"ppo"``, ``"sac"``, ``"td3"``), ``env_id``;
* ``obs_dim``, ``act_dim``, ``n_layers``;
* ``activation`` (``"tanh"`` or ``"relu"``), ``output`` (``"clip"``: the
  action is the last layer clipped to [-1, 1], SB3 PPO; ``"tanh"``: squashed,
  SB3 SAC and TD3);
* ``odd`` (optional, default false): the output transform is applied to
  ``(a(o) − a(−o)) / 2``, the odd part of the last layer's output over the raw
  observation and its mirror image (:mod:`oasmc_gym.agents.symmetric`);
* ``normalize_obs``, ``clip_obs``, ``epsilon``: the frozen ``VecNormalize``
  transform ``clip((obs − mean)/sqrt(var + epsilon), −clip_obs, clip_obs)``;
* ``training``: a free record of how the agent was made (seed, config, budget,
  library versions, or what it was converted from).
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FORMAT", "VERSION", "PolicyFile", "load_policy_file", "save_policy_file"]

FORMAT = "oasmc-gym-policy"
VERSION = 1
_ACTIVATIONS = ("tanh", "relu")
_OUTPUTS = ("clip", "tanh")
_REQUIRED = ("algorithm", "env_id", "obs_dim", "act_dim", "n_layers", "activation", "output", "normalize_obs")


@dataclass(frozen=True)
class PolicyFile:
    """The validated content of a policy file."""

    #: ``[(weight (out, in) float32, bias (out,) float32), ...]``, input layer first.
    layers: list[tuple[NDArray[np.float32], NDArray[np.float32]]]
    #: The metadata record (see the module documentation).
    metadata: dict[str, Any]
    obs_mean: NDArray[np.float64] | None = None
    obs_var: NDArray[np.float64] | None = None
    #: Where it was read from (None when built in memory).
    path: Path | None = field(default=None, compare=False)

    @property
    def obs_dim(self) -> int:
        """Width of the observation."""
        return int(self.layers[0][0].shape[1])

    @property
    def act_dim(self) -> int:
        """Width of the action."""
        return int(self.layers[-1][0].shape[0])


def _fail(where: str, what: str) -> ValueError:
    return ValueError(f"policy file {where}: {what}")


def _validate(where: str, layers: list[tuple[Any, Any]], meta: Any, mean: Any, var: Any) -> PolicyFile:
    if not isinstance(meta, dict):
        raise _fail(where, f"metadata must be a JSON object, got {type(meta).__name__}")
    fmt, version = meta.get("format"), meta.get("version")
    if fmt != FORMAT or version != VERSION:
        raise _fail(where, f"format {fmt!r} version {version!r} is not {FORMAT!r} version {VERSION}")
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise _fail(where, f"metadata lacks {', '.join(missing)}")
    if meta["activation"] not in _ACTIVATIONS:
        raise _fail(where, f"activation {meta['activation']!r} is not one of {', '.join(_ACTIVATIONS)}")
    if meta["output"] not in _OUTPUTS:
        raise _fail(where, f"output {meta['output']!r} is not one of {', '.join(_OUTPUTS)}")
    if not isinstance(meta.get("odd", False), bool):
        raise _fail(where, f"odd must be true or false, got {meta['odd']!r}")
    if not isinstance(meta["normalize_obs"], bool):
        raise _fail(where, f"normalize_obs must be true or false, got {meta['normalize_obs']!r}")
    if not layers:
        raise _fail(where, "has no layers")
    out: list[tuple[NDArray[np.float32], NDArray[np.float32]]] = []
    for i, (w, b) in enumerate(layers):
        w, b = np.asarray(w), np.asarray(b)
        if w.dtype.kind != "f" or b.dtype.kind != "f":
            raise _fail(where, f"layer{i} must hold floating-point numbers, got {w.dtype} and {b.dtype}")
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise _fail(
                where, f"layer{i}.weight must be (out, in) and layer{i}.bias (out,), got {w.shape} and {b.shape}"
            )
        if i > 0 and w.shape[1] != out[-1][0].shape[0]:
            raise _fail(
                where, f"layer{i}.weight takes {w.shape[1]} inputs but layer{i - 1} gives {out[-1][0].shape[0]}"
            )
        w32, b32 = np.ascontiguousarray(w, dtype=np.float32), np.ascontiguousarray(b, dtype=np.float32)
        if not (np.isfinite(w32).all() and np.isfinite(b32).all()):
            raise _fail(where, f"layer{i} holds non-finite values")
        out.append((w32, b32))
    obs_dim, act_dim = int(out[0][0].shape[1]), int(out[-1][0].shape[0])
    for key, have in (("obs_dim", obs_dim), ("act_dim", act_dim), ("n_layers", len(out))):
        if meta[key] != have:
            raise _fail(where, f"metadata says {key} = {meta[key]!r} but the layers give {have}")
    if meta["normalize_obs"]:
        if mean is None or var is None:
            raise _fail(where, "normalize_obs is true but obs_mean or obs_var is missing")
        mean, var = np.asarray(mean, dtype=np.float64), np.asarray(var, dtype=np.float64)
        for name, arr in (("obs_mean", mean), ("obs_var", var)):
            if arr.shape != (obs_dim,):
                raise _fail(where, f"{name} must have shape ({obs_dim},), got {arr.shape}")
        if not (np.isfinite(mean).all() and np.isfinite(var).all() and (var >= 0).all()):
            raise _fail(where, "obs_mean must be finite and obs_var finite and >= 0")
        for key in ("clip_obs", "epsilon"):
            v = meta.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise _fail(where, f"{key} must be a number > 0, got {v!r}")
    elif mean is not None or var is not None:
        raise _fail(where, "normalize_obs is false but the file holds obs_mean or obs_var")
    return PolicyFile(out, dict(meta), mean, var)


def _layer_keys(n: int) -> list[str]:
    return [f"layer{i}.{p}" for i in range(n) for p in ("weight", "bias")]


def save_policy_file(
    path: str | os.PathLike[str],
    layers: list[tuple[Any, Any]],
    metadata: dict[str, Any],
    *,
    obs_mean: Any = None,
    obs_var: Any = None,
) -> Path:
    """Validate and write a policy file; returns its path.

    ``metadata`` needs every key of the format but ``format``, ``version``,
    ``obs_dim``, ``act_dim`` and ``n_layers``, which are filled in.
    """
    p = Path(path)
    w0 = np.asarray(layers[0][0]) if layers else np.zeros((0, 0))
    meta = {
        "format": FORMAT,
        "version": VERSION,
        **metadata,
        "obs_dim": int(w0.shape[1]) if w0.ndim == 2 else None,
        "act_dim": int(np.asarray(layers[-1][0]).shape[0]) if layers else None,
        "n_layers": len(layers),
    }
    try:
        text = json.dumps(meta, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"policy metadata for {p} is not plain JSON: {exc}") from None
    pf = _validate(str(p), list(layers), json.loads(text), obs_mean, obs_var)
    arrays: dict[str, Any] = {"metadata": np.array(text)}
    for i, (w, b) in enumerate(pf.layers):
        arrays[f"layer{i}.weight"], arrays[f"layer{i}.bias"] = w, b
    if pf.obs_mean is not None and pf.obs_var is not None:
        arrays["obs_mean"], arrays["obs_var"] = pf.obs_mean, pf.obs_var
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "wb") as fh:  # a file handle: np.savez would append ".npz" to other suffixes
        np.savez_compressed(fh, **arrays)
    return p


def load_policy_file(path: str | os.PathLike[str]) -> PolicyFile:
    """Read and validate a policy file.

    Raises:
        ValueError: the file does not exist, is not a readable ``.npz``, lacks
            or has extra entries, is of another format or version, or its
            shapes or values are inconsistent. The message names the file.
    """
    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise _fail(where, "does not exist" if not p.exists() else "is not a file")
    try:
        with np.load(p, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise _fail(where, f"is not a readable .npz archive ({type(exc).__name__}: {exc})") from None
    if "metadata" not in data:
        hint = (
            " (a stable-baselines3 model? convert it with oasmc_gym.agents.export.export_sb3)"
            if p.suffix == ".zip"
            else ""
        )
        raise _fail(
            where, f"has no 'metadata' entry (entries: {', '.join(sorted(data)) or 'none'}): not a {FORMAT} file{hint}"
        )
    raw = data.pop("metadata")
    if raw.dtype.kind != "U" or raw.ndim != 0:
        raise _fail(where, f"'metadata' must be a JSON string, got an array of {raw.dtype} with shape {raw.shape}")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise _fail(where, f"'metadata' is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise _fail(where, "'metadata' must be a JSON object")
    n = meta.get("n_layers")
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise _fail(
            where, f"format {meta.get('format')!r} version {meta.get('version')!r} is not {FORMAT!r} version {VERSION}"
        )
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 64:
        raise _fail(where, f"n_layers must be an integer in [1, 64], got {n!r}")
    expected = set(_layer_keys(n)) | ({"obs_mean", "obs_var"} if meta.get("normalize_obs") is True else set())
    missing, extra = sorted(expected - set(data)), sorted(set(data) - expected)
    if missing or extra:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unexpected {', '.join(extra)}"] if extra else []
        )
        raise _fail(where, "; ".join(parts))
    layers = [(data[f"layer{i}.weight"], data[f"layer{i}.bias"]) for i in range(n)]
    pf = _validate(where, layers, meta, data.get("obs_mean"), data.get("obs_var"))
    return PolicyFile(pf.layers, pf.metadata, pf.obs_mean, pf.obs_var, path=p)
