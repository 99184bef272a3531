"""Checkpoints: model + optimiser + config + step + RNG state in one safetensors file, written atomically.

Loading never unpickles: tensors come from safetensors, everything else from JSON in its metadata. A missing
or corrupt file raises CheckpointError with one line naming it.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from visirl_compute.files import atomic_path


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt or of the wrong kind; the message names the file."""


def _flatten_optimizer(state: dict) -> tuple[dict[str, torch.Tensor], dict]:
    tensors, scalars = {}, {}
    for idx, entry in state["state"].items():
        for name, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"optim/{idx}/{name}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{idx}/{name}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith("optim/"):
            _, idx, name = key.split("/", 2)
            state.setdefault(int(idx), {})[name] = value
    for key, value in meta["scalars"].items():
        idx, name = key.split("/", 1)
        state.setdefault(int(idx), {})[name] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def rng_state() -> dict[str, Any]:
    """Python, NumPy (legacy global) and torch RNG states as JSON-able data + a tensor."""
    return {"python": list(random.getstate()[1]) + [random.getstate()[2]],
            "numpy": np.random.get_state()[1].tolist(), "numpy_pos": int(np.random.get_state()[2])}


def _write(path: Path, tensors: dict[str, torch.Tensor], meta: dict, extra_tensors: dict | None) -> None:
    """Add the RNG state and the extra tensors, then write atomically (temp file + rename)."""
    tensors["rng/torch"] = torch.get_rng_state()
    for k, v in (extra_tensors or {}).items():
        tensors[f"extra/{k}"] = v.detach().cpu().contiguous()
    meta["rng"] = rng_state()
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"visirl": json.dumps(meta)})


def _restore_rng(tensors: dict[str, torch.Tensor], meta: dict) -> None:
    torch.set_rng_state(tensors["rng/torch"])
    r = meta["rng"]
    random.setstate((3, tuple(r["python"][:-1]), r["python"][-1]))
    np.random.set_state(("MT19937", np.array(r["numpy"], dtype=np.uint32), r["numpy_pos"], 0, 0.0))


def save_checkpoint(path: str | Path, kind: str, model: torch.nn.Module, config: dict, step: int,
                    optimizer: torch.optim.Optimizer | None = None, extra: dict | None = None,
                    extra_tensors: dict[str, torch.Tensor] | None = None) -> None:
    """Write atomically (temp file + rename): a crash never leaves a half-written checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta: dict[str, Any] = {"kind": kind, "config": config, "step": int(step), "extra": extra or {}}
    if optimizer is not None:
        opt_tensors, meta["optimizer"] = _flatten_optimizer(optimizer.state_dict())
        tensors.update(opt_tensors)
    _write(path, tensors, meta, extra_tensors)


def load_checkpoint(path: str | Path, kind: str | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, metadata) of a checkpoint; CheckpointError (one line, naming the file) if unusable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        tensors = load_file(str(path))
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            meta = json.loads((f.metadata() or {})["visirl"])
    except (SafetensorError, KeyError, json.JSONDecodeError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path}: not a readable visirl checkpoint ({str(exc).splitlines()[0][:120]})") from None
    if kind is not None and meta.get("kind") != kind:
        raise CheckpointError(f"{path}: a '{meta.get('kind')}' checkpoint, expected '{kind}'")
    return tensors, meta


def restore(tensors: dict[str, torch.Tensor], meta: dict, model: torch.nn.Module,
            optimizer: torch.optim.Optimizer | None = None, restore_rng: bool = True) -> int:
    """Load model (and optimiser, RNG) state from a loaded checkpoint; returns its step."""
    model.load_state_dict({k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")})
    if optimizer is not None and "optimizer" in meta:
        optimizer.load_state_dict(_unflatten_optimizer(tensors, meta["optimizer"]))
    if restore_rng:
        _restore_rng(tensors, meta)
    return int(meta["step"])


def save_bundle(path: str | Path, kind: str, modules: dict[str, torch.nn.Module],
                optimizers: dict[str, torch.optim.Optimizer], config: dict, step: int, extra: dict | None = None,
                extra_tensors: dict[str, torch.Tensor] | None = None) -> None:
    """Like save_checkpoint for several models and optimisers at once (tensors under '<name>/...'), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, torch.Tensor] = {}
    for name, module in modules.items():
        tensors.update({f"{name}/{k}": v.detach().cpu().contiguous() for k, v in module.state_dict().items()})
    meta: dict[str, Any] = {"kind": kind, "config": config, "step": int(step), "extra": extra or {},
                            "optimizers": {}}
    for name, opt in optimizers.items():
        opt_tensors, meta["optimizers"][name] = _flatten_optimizer(opt.state_dict())
        tensors.update({f"{name}/{k}": v for k, v in opt_tensors.items()})
    _write(path, tensors, meta, extra_tensors)


load_bundle = load_checkpoint
"""(tensors, metadata) of a bundle written by save_bundle; CheckpointError naming the file if unusable."""


def restore_bundle(tensors: dict[str, torch.Tensor], meta: dict, modules: dict[str, torch.nn.Module],
                   optimizers: dict[str, torch.optim.Optimizer] | None = None, restore_rng: bool = True) -> int:
    """Load the modules (and optimisers, RNG) of a bundle; returns its step."""
    for name, module in modules.items():
        prefix = f"{name}/"
        module.load_state_dict({k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)
                                and not k.startswith(f"{prefix}optim/")})
    for name, opt in (optimizers or {}).items():
        prefix = f"{name}/"
        sub = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix + "optim/")}
        opt.load_state_dict(_unflatten_optimizer(sub, meta["optimizers"][name]))
    if restore_rng:
        _restore_rng(tensors, meta)
    return int(meta["step"])
