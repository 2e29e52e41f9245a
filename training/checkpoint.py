"""Training checkpoints as plain dicts of tensors and JSON-able values, loadable with ``weights_only=True``.

Layout (``FORMAT`` = "starmap_ros.checkpoint/1"):

- ``model``: the network's state dict (never a DDP wrapper's: no ``module.`` prefix);
- ``optimizer``: the optimiser state dict, or None;
- ``model_config``, ``loss_config``, ``train_config``: plain dicts (``model_config`` is the network's config,
  read back by ``training.model.config_from_dict``; ``train_config`` holds the CLI arguments, including
  ``data``, the synthetic cache the model was trained on);
- ``progress``: dict(step, stage, stage_step, stage_elapsed_s, epoch, elapsed_s) so a resumed run continues
  where it stopped; ``metrics``: the last validation figures, or {}.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch import nn

from training.model import build_model, config_from_dict, is_network

FORMAT = "starmap_ros.checkpoint/1"
REQUIRED_KEYS = ("format", "model", "model_config", "progress")


def unwrap(model: nn.Module) -> nn.Module:
    """The bare model inside a DistributedDataParallel / DataParallel wrapper (or the model itself)."""
    return model.module if hasattr(model, "module") else model


def make_checkpoint(
    model: nn.Module,
    optimizer: torch.optim.Optimizer | None,
    progress: dict[str, Any],
    train_config: dict[str, Any] | None = None,
    loss_config: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
) -> dict[str, Any]:
    bare = unwrap(model)
    if not is_network(bare):
        raise TypeError(f"make_checkpoint: expected a network of training.model.NETWORKS, got {type(bare).__name__}")
    return {
        "format": FORMAT,
        "model": {k: v.detach().cpu() for k, v in bare.state_dict().items()},
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "model_config": bare.config.to_dict(),
        "loss_config": dict(loss_config or {}),
        "train_config": dict(train_config or {}),
        "progress": dict(progress),
        "metrics": dict(metrics or {}),
    }


def save_checkpoint(path: str, checkpoint: dict[str, Any]) -> None:
    """Write atomically (temporary file + rename) so a crash never leaves a truncated checkpoint."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    torch.save(checkpoint, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load with ``weights_only=True``; a missing file or a foreign format raises ValueError."""
    if not os.path.isfile(path):
        raise ValueError(f"checkpoint {path!r} does not exist; pass a .pt file written by training.train")
    if path.endswith(".onnx"):
        raise ValueError(f"checkpoint {path!r} is an exported model, not a checkpoint; rebuild one from it with "
                         f"python -m training.onnx_import --model {path} --data DATA --out RUN/last.pt")
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or unsafe pickles
        raise ValueError(f"checkpoint {path!r} could not be loaded with weights_only=True: {exc}") from exc
    missing = [k for k in REQUIRED_KEYS if not isinstance(checkpoint, dict) or k not in checkpoint]
    if missing or checkpoint.get("format") != FORMAT:
        raise ValueError(f"{path!r} is not a {FORMAT} checkpoint (missing {missing or 'format tag'})")
    return checkpoint


def model_from_checkpoint(checkpoint: dict[str, Any]) -> nn.Module:
    """The network built from the checkpoint's ``model_config``, with its weights, in eval mode."""
    model = build_model(config_from_dict(checkpoint["model_config"]), weights_follow=True)
    model.load_state_dict(checkpoint["model"])
    return model.eval()
