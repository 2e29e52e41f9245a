"""Launch starmap_node with the package's parameter file (``ros2 launch starmap_ros starmap.launch.py``).

Arguments: ``params_file`` (default share/starmap_ros/config/starmap.yaml), ``namespace`` (default empty),
``image`` / ``detections`` (topics to remap the node's inputs to), ``use_fastdds_profile`` (true: export the
package's Fast DDS profile, 16 MiB shared memory, for this node; publishers of images need it too).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "starmap_ros"
PARAMS_FILE = os.path.join("config", "starmap.yaml")
FASTDDS_PROFILE = os.path.join("config", "fastdds_profile.xml")


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    profile = os.path.join(share, FASTDDS_PROFILE)
    use_profile = IfCondition(LaunchConfiguration("use_fastdds_profile"))
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, PARAMS_FILE),
                              description="parameter YAML of starmap_node"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node"),
        DeclareLaunchArgument("image", default_value="image", description="input image topic"),
        DeclareLaunchArgument("detections", default_value="detections", description="input detections topic"),
        DeclareLaunchArgument("use_fastdds_profile", default_value="true",
                              description="use the package's Fast DDS profile (large shared-memory segment)"),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", profile, condition=use_profile),
        SetEnvironmentVariable("FASTDDS_DEFAULT_PROFILES_FILE", profile, condition=use_profile),
        Node(
            package=PACKAGE,
            executable="starmap_node",
            name="starmap_node",
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file")],
            remappings=[("image", LaunchConfiguration("image")),
                        ("detections", LaunchConfiguration("detections"))],
            output="screen",
            emulate_tty=True,
        ),
    ])
