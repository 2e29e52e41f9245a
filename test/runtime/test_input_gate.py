"""The stamp synchroniser, the newest-frame slot and the input gate in front of them: exact, slop, out of
order, overflow, threads; zero and future stamps, jump reset, drop names, swappable pairing."""

from __future__ import annotations

import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from starmap_ros.runtime.frame_slot import LatestFrameSlot
from starmap_ros.runtime.input_gate import (
    DROP_REASONS,
    IMAGE_DROP_REASONS,
    MAX_FUTURE_STAMP_S,
    STAMP_JUMP_S,
    InputGate,
    jump_limit_s,
    jump_message,
    stamp_to_ns,
)
from starmap_ros.runtime.stamp_sync import SYNC_DROP_REASONS, MatchedPair, StampIndexPairing, StampSynchronizer

MS = 1_000_000  # nanoseconds per millisecond


def pairs_of(result):
    return [(image, det, stamp) for image, det, stamp in result]


def drops(sync):
    counters = sync.counters()
    return {k: v for k, v in counters.items() if v and k != "matched"}


def test_exact_match_either_arrival_order():
    sync = StampSynchronizer(slop_s=0.0, queue_size=4)
    assert sync.add_image(100 * MS, "img100") == []
    assert pairs_of(sync.add_detections(100 * MS, "det100")) == [("img100", "det100", 100 * MS)]
    assert sync.add_detections(200 * MS, "det200") == []
    assert pairs_of(sync.add_image(200 * MS, "img200")) == [("img200", "det200", 200 * MS)]
    assert sync.pending() == (0, 0) and sync.counters()["matched"] == 2 and drops(sync) == {}


def test_without_slop_near_stamps_never_match():
    sync = StampSynchronizer(slop_s=0.0, queue_size=4)
    sync.add_image(100 * MS, "img")
    assert sync.add_detections(100 * MS + 1, "det") == []
    assert sync.pending() == (1, 1)


def test_slop_matches_within_and_not_beyond():
    sync = StampSynchronizer(slop_s=0.010, queue_size=4)
    sync.add_image(100 * MS, "img100")
    assert sync.add_detections(111 * MS, "det111") == []  # 11 ms > 10 ms slop
    pairs = pairs_of(sync.add_image(120 * MS, "img120"))
    assert pairs == [("img120", "det111", 120 * MS)]  # stamp is the image's
    assert drops(sync) == {"image_unmatched": 1}  # img100 can no longer get detections


def test_slop_boundary_is_inclusive():
    sync = StampSynchronizer(slop_s=0.010, queue_size=4)
    sync.add_image(0, "img")
    assert len(sync.add_detections(10 * MS, "det")) == 1


def test_exact_stamp_wins_over_an_earlier_near_one():
    sync = StampSynchronizer(slop_s=0.050, queue_size=8)
    sync.add_detections(97 * MS, "det97")
    sync.add_detections(100 * MS, "det100")
    assert pairs_of(sync.add_image(100 * MS, "img100")) == [("img100", "det100", 100 * MS)]
    assert drops(sync) == {"detections_unmatched": 1}


def test_approximate_match_needs_mutual_nearest():
    sync = StampSynchronizer(slop_s=0.020, queue_size=8)
    sync.add_image(100 * MS, "img100")
    sync.add_image(110 * MS, "img110")
    # det 109's nearest image is img110, so img100 must not take it; img110 then does
    pairs = pairs_of(sync.add_detections(109 * MS, "det109"))
    assert pairs == [("img110", "det109", 110 * MS)]
    assert drops(sync) == {"image_unmatched": 1}


def test_nearest_tie_goes_to_the_earlier_detection():
    sync = StampSynchronizer(slop_s=0.010, queue_size=8)
    sync.add_detections(95 * MS, "det95")
    sync.add_detections(105 * MS, "det105")
    assert pairs_of(sync.add_image(100 * MS, "img100")) == [("img100", "det95", 100 * MS)]
    assert sync.pending() == (0, 1)  # det105 is newer than the match and may still pair


def test_out_of_order_images_and_detections():
    sync = StampSynchronizer(slop_s=0.0, queue_size=8)
    sync.add_image(300 * MS, "img300")
    sync.add_image(200 * MS, "img200")  # arrives late
    assert pairs_of(sync.add_detections(200 * MS, "det200")) == [("img200", "det200", 200 * MS)]
    assert pairs_of(sync.add_detections(300 * MS, "det300")) == [("img300", "det300", 300 * MS)]
    assert drops(sync) == {}


def test_detections_out_of_order_drop_the_older_image_and_stale_arrivals():
    sync = StampSynchronizer(slop_s=0.0, queue_size=8)
    sync.add_image(100 * MS, "img100")
    sync.add_image(200 * MS, "img200")
    assert pairs_of(sync.add_detections(200 * MS, "det200")) == [("img200", "det200", 200 * MS)]
    assert sync.add_detections(100 * MS, "det100") == []  # its image was dropped at the match
    assert sync.add_image(150 * MS, "img150") == []       # older than the last matched image
    assert sync.add_image(200 * MS, "dup200") == []       # a duplicate stamp is stale too
    assert drops(sync) == {"image_unmatched": 1, "detections_stale": 1, "image_stale": 2}
    assert sync.pending() == (0, 0)


def test_queued_items_released_together_when_their_counterparts_arrive():
    sync = StampSynchronizer(slop_s=0.0, queue_size=8)
    for t in (1, 2, 3):
        sync.add_detections(t * MS, f"det{t}")
    assert sync.pending() == (0, 3)
    assert [p[2] for p in pairs_of(sync.add_image(2 * MS, "img2"))] == [2 * MS]
    assert drops(sync) == {"detections_unmatched": 1}
    assert pairs_of(sync.add_image(3 * MS, "img3")) == [("img3", "det3", 3 * MS)]


def test_overflow_drops_the_oldest_stamp():
    sync = StampSynchronizer(slop_s=0.0, queue_size=3)
    for t in (1, 2, 3, 4, 5):
        assert sync.add_image(t * MS, f"img{t}") == []
    assert sync.pending() == (3, 0) and drops(sync) == {"image_overflow": 2}
    assert sync.add_detections(1 * MS, "det1") == []  # img1 overflowed away
    assert pairs_of(sync.add_detections(3 * MS, "det3")) == [("img3", "det3", 3 * MS)]
    c = sync.counters()
    assert (c["image_overflow"], c["image_unmatched"], c["detections_unmatched"]) == (2, 0, 1)
    # a late arrival older than everything queued is the one that overflows
    for t in (10, 11, 12):
        sync.add_detections(t * MS, f"det{t}")
    sync.add_detections(9 * MS, "det9")
    assert sync.counters()["detections_overflow"] == 1
    assert sync.pending() == (2, 3)
    assert pairs_of(sync.add_image(10 * MS, "img10")) == [("img10", "det10", 10 * MS)]  # det9 went, not det10


def test_counters_are_snapshots_with_all_reasons_and_reset_forgets():
    sync = StampSynchronizer(slop_s=0.0, queue_size=2)
    counters = sync.counters()
    assert set(counters) == set(SYNC_DROP_REASONS) | {"matched"} and not any(counters.values())
    counters["matched"] = 99
    assert sync.counters()["matched"] == 0
    sync.add_image(5 * MS, "a")
    sync.add_detections(5 * MS, "b")
    sync.reset()
    assert sync.pending() == (0, 0)
    assert len(sync.add_image(1 * MS, "old")) == 0 and sync.counters()["image_stale"] == 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="slop_s"):
        StampSynchronizer(slop_s=-0.1, queue_size=2)
    with pytest.raises(ValueError, match="queue_size"):
        StampSynchronizer(slop_s=0.0, queue_size=0)


def test_stamp_to_ns_duck_types_builtin_time():
    assert stamp_to_ns(SimpleNamespace(sec=3, nanosec=7)) == 3_000_000_007


def test_thread_safety_smoke():
    n = 2000
    # queues as long as the run: whichever thread runs ahead, every stamp must pair exactly once
    sync = StampSynchronizer(slop_s=0.0, queue_size=n)
    matched, lock = [], threading.Lock()

    def feed(add, tag):
        for t in range(n):
            got = add(t * MS, f"{tag}{t}")
            with lock:
                matched.extend(got)

    threads = [threading.Thread(target=feed, args=(sync.add_image, "img")),
               threading.Thread(target=feed, args=(sync.add_detections, "det"))]
    previous = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible to provoke races
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=30)
    finally:
        sys.setswitchinterval(previous)
    counters = sync.counters()
    stamps = [p.stamp_ns for p in matched]
    assert all(p.image[3:] == p.detections[3:] == str(p.stamp_ns // MS) for p in matched)
    assert len(stamps) == len(set(stamps)) == counters["matched"]
    # every image is matched, dropped or still pending: nothing lost, nothing counted twice
    accounted = counters["matched"] + counters["image_unmatched"] + counters["image_stale"] + \
        counters["image_overflow"] + sync.pending()[0]
    assert accounted == n and counters["matched"] == n and sync.pending() == (0, 0)


def test_latest_frame_slot_keeps_only_the_newest():
    slot = LatestFrameSlot()
    assert slot.take() is None
    assert slot.put("f1") is False
    assert slot.put("f2") is True
    assert slot.take() == "f2" and slot.take() is None
    assert (slot.dropped, slot.accepted) == (1, 2)
    slot.put("f3")
    assert slot.take() == "f3" and slot.dropped == 1


def test_latest_frame_slot_wakes_a_waiting_worker_and_closes():
    slot = LatestFrameSlot()
    got = []
    worker = threading.Thread(target=lambda: got.append(slot.take(timeout=5.0)))
    worker.start()
    time.sleep(0.05)
    slot.put("frame")
    worker.join(timeout=5)
    assert got == ["frame"]
    waiter = threading.Thread(target=lambda: got.append(slot.take(timeout=None)))
    waiter.start()
    time.sleep(0.05)
    slot.close()
    waiter.join(timeout=5)
    assert not waiter.is_alive() and got == ["frame", None] and slot.closed
    start = time.monotonic()
    assert slot.take(timeout=1.0) is None and time.monotonic() - start < 0.5


# --- the input gate: stamp checks, pairing, jump reset, drop names -------------------------------------------
NOW = 1_700_000_000 * 10**9  # a clock time in ns


def test_gate_drops_zero_stamps_of_either_stream_with_advice():
    gate = InputGate.by_stamp(0.0, 4)
    image, detections = gate.add_image(0, NOW, "img"), gate.add_detections(0, NOW, "det")
    assert (image.dropped, detections.dropped) == ("image_zero_stamp", "detections_zero_stamp")
    assert image.pairs == () and "header stamp is 0" in image.advice and "fill header.stamp" in image.advice
    counts = gate.counts()
    assert (counts["image_zero_stamp"], counts["detections_zero_stamp"], counts["released"]) == (1, 1, 0)
    assert gate.pending() == (0, 0)  # nothing of them reached the synchroniser


def test_gate_drops_future_stamps_beyond_the_limit_naming_the_clock():
    gate = InputGate.by_stamp(0.0, 4, clock_name="the bag's receive time")
    ahead = gate.add_image(NOW + int((MAX_FUTURE_STAMP_S + 1) * 1e9), NOW, "img")
    assert ahead.dropped == "image_future_stamp"
    assert f"{MAX_FUTURE_STAMP_S + 1:.1f} s ahead of the bag's receive time" in ahead.advice
    near = NOW + int((MAX_FUTURE_STAMP_S - 1) * 1e9)
    assert gate.add_image(near, NOW, "img").dropped is None  # within the limit: queued
    assert len(gate.add_detections(near, NOW, "det").pairs) == 1
    # a clock that has not started (sim time before /clock) cannot judge the future
    assert gate.add_image(near + 10**18, 0, "img").dropped is None
    assert gate.counts()["image_future_stamp"] == 1


def test_gate_restarts_pairing_after_a_jump_back_and_counts_the_queued_as_reset():
    gate = InputGate.by_stamp(0.05, 4)
    assert jump_limit_s(0.05) == STAMP_JUMP_S and jump_limit_s(5.0) == 10.0
    gate.add_image(NOW, NOW, "a")
    assert len(gate.add_detections(NOW, NOW, "a").pairs) == 1
    gate.add_image(NOW + 100 * MS, NOW, "queued")
    late = gate.add_image(NOW - 500 * MS, NOW, "late")  # within the jump limit: an ordinary late message
    assert late.dropped == "sync_image_stale" and late.jump_s is None
    rewound = gate.add_image(NOW - 60 * 10**9, NOW, "b")  # a minute back: the publisher restarted
    assert rewound.jump_s == pytest.approx(60.0) and rewound.dropped is None
    assert "stamps jumped back by 60.0 s" in jump_message(rewound.jump_s)
    assert [p.image for p in gate.add_detections(NOW - 60 * 10**9, NOW, "b").pairs] == ["b"]
    counts = gate.counts()
    assert (counts["sync_image_reset"], counts["sync_image_stale"], counts["stamp_jumps"]) == (1, 1, 1)
    assert counts["released"] == 2


def test_gate_counts_use_the_node_names_and_account_for_every_image():
    rng = np.random.default_rng(7)
    gate = InputGate.by_stamp(0.02, 3)
    images = 0
    for _ in range(400):
        stamp = NOW + int(rng.integers(-3000, 3000)) * MS if rng.random() < 0.9 else 0
        if rng.random() < 0.5:
            images += 1
            gate.add_image(stamp, NOW, "img")
        else:
            gate.add_detections(stamp and stamp + int(rng.integers(-30, 30)) * MS, NOW, "det")
    counts = gate.counts()
    assert set(IMAGE_DROP_REASONS) <= set(counts) and set(DROP_REASONS) <= set(counts)
    assert counts["image_zero_stamp"] > 0 and counts["stamp_jumps"] > 0 and counts["sync_image_stale"] > 0
    dropped = sum(counts[reason] for reason in IMAGE_DROP_REASONS)
    assert counts["released"] + dropped + gate.pending()[0] == images


def test_whole_image_gate_checks_stamps_and_passes_each_image_alone():
    gate = InputGate(None)
    assert not gate.pairs_detections
    (pair,) = gate.add_image(5 * MS, NOW, "img").pairs
    assert (pair.image, pair.detections, pair.stamp_ns) == ("img", None, 5 * MS)
    assert gate.add_image(0, NOW, "img").dropped == "image_zero_stamp"
    assert gate.counts()["released"] == 1 and gate.pending() == (0, 0)
    with pytest.raises(ValueError, match="whole-image mode"):
        gate.add_detections(5 * MS, NOW, "det")


class _ExactAnywhere:
    """A stand-in pairing strategy: an image meets the detection set of its exact stamp, whenever it came."""

    resets, last_jump_s = 0, 0.0

    def __init__(self):
        self.waiting = ({}, {})
        self.matched = 0

    def _add(self, own, other, stamp, item, image_first):
        if stamp not in other:
            own[stamp] = item
            return []
        self.matched += 1
        partner = other.pop(stamp)
        image, detections = (item, partner) if image_first else (partner, item)
        return [MatchedPair(image, detections, stamp)]

    def add_image(self, stamp_ns, item):
        return self._add(self.waiting[0], self.waiting[1], stamp_ns, item, True)

    def add_detections(self, stamp_ns, item):
        return self._add(self.waiting[1], self.waiting[0], stamp_ns, item, False)

    def counters(self):
        return {"matched": self.matched}

    def pending(self):
        return len(self.waiting[0]), len(self.waiting[1])


def test_gate_takes_another_pairing_strategy():
    gate = InputGate(_ExactAnywhere())
    gate.add_image(300 * MS, NOW, "img300")
    gate.add_image(100 * MS, NOW, "img100")  # older than a queued one: still pairs with this strategy
    assert [p.image for p in gate.add_detections(100 * MS, NOW, "det100").pairs] == ["img100"]
    assert gate.add_detections(0, NOW, "det0").dropped == "detections_zero_stamp"  # the checks stay
    counts = gate.counts()
    assert counts["released"] == 1 and counts["sync_image_stale"] == 0 and gate.pending() == (1, 0)


# --- offline pairing over a whole recording (starmap-bag's default) ------------------------------------------
def test_stamp_index_pairs_late_detections_exactly_whatever_the_order():
    gate = InputGate.by_stamp_index(0.05)
    for stamp in (3 * MS, 1 * MS, 2 * MS):  # logged out of order, one of them late
        assert gate.add_detections(stamp, 0, f"d{stamp}").pairs == ()
    released = [gate.add_image(stamp, 0, f"i{stamp}").pairs for stamp in (1 * MS, 2 * MS, 3 * MS)]
    assert [tuple(p) for (p,) in released] == [("i1000000", "d1000000", 1 * MS), ("i2000000", "d2000000", 2 * MS),
                                               ("i3000000", "d3000000", 3 * MS)]
    counts = gate.counts()
    assert counts["released"] == 3 and counts["sync_image_unmatched"] == 0 and gate.pending() == (0, 0)


def test_stamp_index_exact_beats_nearer_slop_and_unmatched_images_are_counted():
    pairing = StampIndexPairing(0.010)
    pairing.add_detections(100 * MS, "exact")
    pairing.add_detections(104 * MS, "near")
    pairing.add_detections(100 * MS, "repeat")  # a second set with an indexed stamp is never used
    assert pairing.add_image(100 * MS, "a")[0].detections == "exact"
    assert pairing.add_image(107 * MS, "b")[0].detections == "near"  # nearest within 10 ms
    assert pairing.add_image(102 * MS, "c")[0].detections == "exact"  # tie (2 ms each way) -> earlier stamp
    assert pairing.add_image(120 * MS, "d") == []  # 16 ms from the nearest: beyond the slop
    counters = pairing.counters()
    assert counters["image_unmatched"] == 1 and counters["matched"] == 3
    assert counters["detections_unmatched"] == 1  # only the repeat; both indexed sets were used


def test_stamp_index_without_slop_is_exact_only_and_rejects_bad_slop():
    pairing = StampIndexPairing(0.0)
    pairing.add_detections(5 * MS, "d")
    assert pairing.add_image(5 * MS + 1, "i") == [] and pairing.add_image(5 * MS, "j")[0].image == "j"
    with pytest.raises(ValueError, match="slop_s"):
        StampIndexPairing(-1.0)
