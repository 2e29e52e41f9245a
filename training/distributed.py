"""The training process's place in a torchrun job, and its device.

Under ``torchrun --nproc_per_node=K`` the environment carries RANK, WORLD_SIZE and LOCAL_RANK; the process
group uses nccl on CUDA and gloo on the CPU. Without torchrun (WORLD_SIZE unset or 1) a run is one process
and no process group is created.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Distributed:
    """This process's rank among ``world_size`` training processes; rank 0 alone writes files."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def pick_device(requested: str = "auto") -> torch.device:
    """``auto`` takes CUDA when available, else the CPU; an explicit CUDA request without CUDA is an error."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(requested)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {requested}: CUDA is not available on this machine; use --device cpu")
    return device


def setup_distributed(device_request: str) -> tuple[Distributed, torch.device]:
    """Join the process group when launched by torchrun (RANK / WORLD_SIZE set); pick this rank's device."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Distributed(), pick_device(device_request)
    d = Distributed(int(os.environ["RANK"]), world_size, int(os.environ.get("LOCAL_RANK", "0")))
    device = pick_device(device_request)
    if device.type == "cuda":
        device = torch.device("cuda", d.local_rank)
        torch.cuda.set_device(device)
    dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return d, device


def teardown_distributed(ddp: Distributed) -> None:
    if ddp.enabled:
        dist.destroy_process_group()


def broadcast_from_main(value: float, ddp: Distributed, device: torch.device) -> float:
    """Rank 0's ``value`` on every rank (``value`` itself without a process group); a collective call."""
    if not ddp.enabled:
        return value
    tensor = torch.tensor([value], dtype=torch.float64, device=device)  # nccl needs CUDA tensors
    dist.broadcast(tensor, src=0)
    return float(tensor.item())


def wrap_model(model: torch.nn.Module, ddp: Distributed, device: torch.device) -> torch.nn.Module:
    """``model`` in DistributedDataParallel under torchrun, else ``model`` itself."""
    if not ddp.enabled:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
