"""DistributedDataParallel training launched by torchrun: 2 CPU processes on gloo for a few steps."""

import csv
import os
import socket
import subprocess
import sys

import pytest
import torch

from test.training.test_train_e2e import make_fake_cache
from training.checkpoint import load_checkpoint


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_two_processes(tmp_path):
    cache = make_fake_cache(str(tmp_path / "cache"), {"train": 24, "val": 4})
    run = tmp_path / "run"
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
               f"--master_port={_free_port()}", "-m", "training.train", "--data", cache, "--out", str(run),
               "--preset", "tiny", "--stage-steps", "2,2,2", "--batch-size", "4", "--workers", "0", "--threads", "1",
               "--val-every", "0", "--val-samples", "4", "--log-every", "1", "--no-progress", "--device", "cpu"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    result = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    checkpoint = load_checkpoint(str(run / "last.pt"))
    assert checkpoint["train_config"]["world_size"] == 2
    assert checkpoint["progress"]["step"] == 6 and checkpoint["progress"]["stage"] == 3
    assert not any(k.startswith("module.") for k in checkpoint["model"])
    assert all(torch.isfinite(v).all() for v in checkpoint["model"].values() if v.is_floating_point())
    with open(run / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]  # rank 0 alone writes: no duplicate rows
