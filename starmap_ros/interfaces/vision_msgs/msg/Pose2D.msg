# A 2D pose: position in pixels, theta the in-plane rotation in radians.
vision_msgs/Point2D position
float64 theta
