"""Shared machinery of the fuzz tests: hypothesis profiles, ``fuzz_pair``, value strategies.

Each property is run twice: in the default suite with the "starmap-ci" hypothesis profile (60 examples,
derandomised so CI is reproducible; STARMAP_FUZZ_EXAMPLES overrides the count) and behind
``@pytest.mark.long`` with "starmap-long" (5000 random examples each; ``make test-long``). The property is
always the same: the function returns a well-formed result or raises one of its documented error types
(ImageConversionError, PointCloudError, ValueError), never anything else.

A converter that always raised would pass that property, so each converter's strategy mixes arbitrary inputs
with valid ones built independently of the converter (pixel bytes laid out by hand, clouds packed with numpy's
own struct layout, settings inside the declared ranges): a valid input must convert, to the values it was built
from, and ``fuzz_pair`` also checks that at least ``min_converted`` of all generated inputs converted. The
``test_fuzz_fails_when_*`` tests show it: with the converter patched to always raise, the property fails.
"""

from __future__ import annotations

import builtins
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

CI_EXAMPLES = int(os.environ.get("STARMAP_FUZZ_EXAMPLES", "60"))
LONG_EXAMPLES = 5000
_COMMON = dict(
    deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
settings.register_profile("starmap-ci", max_examples=CI_EXAMPLES, derandomize=True, **_COMMON)
settings.register_profile("starmap-long", max_examples=LONG_EXAMPLES, **_COMMON)


def fuzz_pair(strategy, check, min_converted: float | None = None):
    """(CI test, long test) running ``check`` on examples of ``strategy`` under the two profiles.

    ``check`` returns True when the input converted and False when it was rejected with a documented error;
    with ``min_converted`` the run fails unless at least that share of the generated inputs converted."""

    def build(profile: str):
        def test():
            outcomes = []

            @settings(settings.get_profile(profile))
            @given(strategy)
            def prop(example):
                outcomes.append(check(example))

            prop()
            if min_converted is not None:
                share = sum(bool(o) for o in outcomes) / max(len(outcomes), 1)
                assert share >= min_converted, (
                    f"only {share:.0%} of {len(outcomes)} generated inputs converted (at least "
                    f"{min_converted:.0%} expected): the converter rejects valid input")

        return test

    return build("starmap-ci"), pytest.mark.long(build("starmap-long"))


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.floats(-1e4, 1e4),
    st.sampled_from([0.0, -0.5, 1e30, -1e30]),
)


def _always(error):
    def convert(*args, **kwargs):
        raise error("patched to reject everything")

    return convert


# hypothesis reports several distinct failures as one group (builtin from Python 3.11)
_EXCEPTION_GROUP = getattr(builtins, "BaseExceptionGroup", AssertionError)


def payload(draw, size: int):
    """Bytes of about ``size`` for a message's data field, in one of the container types messages accept."""
    kind = draw(st.sampled_from(["bytes", "uint8", "other_dtype", "list"]))
    raw = draw(st.binary(min_size=max(0, size - 8), max_size=size + 8))
    if kind == "uint8":
        return np.frombuffer(raw, np.uint8).copy()
    if kind == "other_dtype":
        return np.frombuffer(raw[: len(raw) // 2 * 2], np.uint16).copy()
    if kind == "list":
        return list(raw)
    return raw
