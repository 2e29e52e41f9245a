"""Fixtures of the bad-input catalogue: a tiny model, the real node in this process, and a pipeline.

Module-scoped: each catalogue module gets its own node (DOMAIN_ID below, loopback only), torn down at its end.
"""

from __future__ import annotations

import pytest

from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.runtime.session import StarMapSession
from starmap_ros.tools.tiny_model import write_tiny_model
from test.reliability.helpers import (
    InProcessNode,
)

DOMAIN_ID = 81  # the catalogue modules import it: one domain, used by one module at a time


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_tiny_model(tmp_path_factory.mktemp("models") / "tiny.onnx")


@pytest.fixture(scope="module")
def node(model):
    running = InProcessNode(DOMAIN_ID, model, sync_slop=0.0)  # exact pairing: each case knows its partner
    yield running
    running.close()


@pytest.fixture(scope="module")
def pipeline(model):
    return StarMapPipeline(StarMapSession(model, threads=1), class_names={"0": "box"})
