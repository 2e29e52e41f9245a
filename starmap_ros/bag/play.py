"""``starmap-bag play``: publish a bag's messages over DDS with rclpy, at the recorded rate or a factor of it.

Messages go out as the bag stores them (serialised CDR passed to ``Publisher.publish``, no conversion), on
their recorded topics or remapped ones (``--remap /old:=/new``), in bag (log-time) order with the recorded
spacing divided by ``rate``. Publishers are reliable, volatile, keep-last 100: a reliable publisher reaches
both reliable and best-effort subscribers (the node's inputs are best effort). A topic whose message package
is not importable in this rclpy install (vision_msgs is not, here) is skipped with a note. The package's Fast
DDS profile (config/fastdds_profile.xml: large shared-memory segment, so camera images are not lost) is used
unless FASTRTPS_DEFAULT_PROFILES_FILE is already set. Ctrl-C stops cleanly; ``--loop`` repeats the bag.

Discovery is not symmetric: the player's publisher can see a subscriber (``--wait-for`` returns) before that
subscriber has matched the publisher, and a sample sent in between is lost to it. The player therefore spins
for ``--delay`` seconds (default 0.5) after the wait and before the first message.
"""

from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.storage import BagError

PLAY_NODE_NAME = "starmap_bag_play"
PUBLISHER_DEPTH = 100


@dataclass(frozen=True)
class PlayOptions:
    """rate: playback speed factor (2 = twice as fast); loop: repeat until stopped; topics: only these
    (None = all); remap: {recorded: published}; wait_for: topics that need a subscriber before playing
    starts, waiting at most wait_timeout_s; start_delay_s: seconds spent spinning after that wait, before
    the first message (see the module docstring); linger_s: time given to reliable delivery after the last
    message; loops: stop after this many passes with ``loop`` (None = until Ctrl-C)."""

    rate: float = 1.0
    loop: bool = False
    topics: tuple | None = None
    remap: dict | None = None
    wait_for: tuple = ()
    wait_timeout_s: float = 10.0
    start_delay_s: float = 0.5
    linger_s: float = 1.0
    loops: int | None = None


def message_class(msgtype: str):
    """The rclpy message class of "pkg/msg/Name", or None when its package is not importable."""
    package, _, name = msgtype.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        return None


def parse_remap(items) -> dict[str, str]:
    """["/a:=/b", ...] -> {"/a": "/b"}; ValueError for a malformed entry."""
    remap = {}
    for item in items or ():
        old, sep, new = item.partition(":=")
        if not sep or not old.strip() or not new.strip():
            raise ValueError(f"--remap {item!r}: expected /recorded:=/published")
        remap[old.strip()] = new.strip()
    return remap


def use_package_profile() -> str | None:
    """Point Fast DDS at the package's XML profile unless the environment names one; returns the path used."""
    given = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") or os.environ.get(
        "FASTDDS_DEFAULT_PROFILES_FILE")
    if given:
        return given
    from starmap_ros.runtime.package_files import fastdds_profile_path

    try:
        path = str(fastdds_profile_path())
    except FileNotFoundError:
        return None
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = path
    os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = path
    return path


def _publishers(node, reader: BagReader, options: PlayOptions, log) -> dict:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    wanted = list(options.topics) if options.topics else [t for t, i in reader.topics.items() if i.count > 0]
    for topic in wanted:
        if topic not in reader.topics:
            raise BagError(f"--topic {topic}: no such topic in {reader.path}; its topics are:\n"
                           + reader.describe_topics())
    remap = options.remap or {}
    publishers = {}
    for topic in wanted:
        msgtype = reader.topics[topic].msgtype
        cls = message_class(msgtype)
        if cls is None:
            log(f"skipping {topic}: its type {msgtype} is not importable in this ROS install")
            continue
        publishers[topic] = node.create_publisher(cls, remap.get(topic, topic), qos)
    if not publishers:
        raise BagError(f"nothing to play from {reader.path}: none of the topics has an importable message "
                       "type")
    return publishers


def _wait_for_subscribers(node, publishers: dict, options: PlayOptions, log) -> None:
    import rclpy

    waiting = [t for t in options.wait_for if t in publishers]
    missing = [t for t in options.wait_for if t not in publishers]
    if missing:
        raise BagError(f"--wait-for {missing}: not among the played topics {sorted(publishers)}")
    deadline = time.monotonic() + options.wait_timeout_s
    while waiting and time.monotonic() < deadline:
        waiting = [t for t in waiting if publishers[t].get_subscription_count() == 0]
        rclpy.spin_once(node, timeout_sec=0.05)
    if waiting:
        log(f"no subscriber on {waiting} after {options.wait_timeout_s:g} s: playing anyway")


def _settle(node, seconds: float) -> None:
    """Spin ``node`` for ``seconds`` so that the subscribers finish matching the publishers."""
    import rclpy

    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=min(0.05, max(deadline - time.monotonic(), 0.0)))


def _play_once(reader: BagReader, publishers: dict, rate: float, counts: dict) -> None:
    first_ns, wall_start = None, time.monotonic()
    for topic, _, log_ns, raw in reader.raw_messages(list(publishers)):
        if first_ns is None:
            first_ns = log_ns
        delay = wall_start + (log_ns - first_ns) / 1e9 / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publishers[topic].publish(bytes(raw))
        counts[topic] = counts.get(topic, 0) + 1


def play_bag(bag, options: PlayOptions | None = None, log=print) -> dict[str, int]:
    """Publish the bag (see the module docstring); returns messages published per recorded topic."""
    import rclpy

    options = options or PlayOptions()
    if not (options.rate > 0):
        raise ValueError(f"--rate must be > 0, got {options.rate}")
    if not (options.start_delay_s >= 0):
        raise ValueError(f"--delay must be >= 0 seconds, got {options.start_delay_s}")
    profile = use_package_profile()
    counts: dict[str, int] = {}
    with BagReader(bag) as reader:
        for note in reader.notes:
            log(f"note: {note}")
        from rclpy.signals import SignalHandlerOptions

        # rclpy's own SIGINT handler would invalidate the context mid-publish; a plain KeyboardInterrupt
        # lets the loop stop between messages and close cleanly
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = rclpy.create_node(PLAY_NODE_NAME)
            publishers = _publishers(node, reader, options, log)
            total = sum(reader.topics[t].count for t in publishers)
            log(f"playing {total} messages on {len(publishers)} topics at {options.rate:g}x"
                + (f" (Fast DDS profile {profile})" if profile else ""))
            _wait_for_subscribers(node, publishers, options, log)
            _settle(node, options.start_delay_s)
            passes = 0
            while True:
                _play_once(reader, publishers, options.rate, counts)
                passes += 1
                if not options.loop or (options.loops is not None and passes >= options.loops):
                    break
            time.sleep(options.linger_s)
        except KeyboardInterrupt:
            log("stopped")
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return counts
