"""The DDS environment for ROS processes that move images: loopback discovery and the Fast DDS profile.

Camera images exceed Fast DDS's default shared-memory segment, so every process of ours that moves images
(tests, tools, the soak harness) gets the package's profile (16 MiB SHM segment, 4 MiB UDP buffers).
"""

from __future__ import annotations

import os

from starmap_ros.runtime.package_files import fastdds_profile_path


def dds_environment(domain_id: int, base: dict | None = None, profile: bool = True) -> dict[str, str]:
    """An environment for a ROS process on loopback only: ``ROS_DOMAIN_ID``, localhost discovery and (with
    ``profile``) the package's Fast DDS profile, on top of ``base`` (default: this process's environment)."""
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be 0-232, got {domain_id}")
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if profile:
        path = str(fastdds_profile_path())
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = path
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = path
    return env
