# A 3D box: centre pose and full side lengths, in metres.
geometry_msgs/Pose center
geometry_msgs/Vector3 size
