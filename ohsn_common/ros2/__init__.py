"""ROS 2 on the wire, pure: the [ros2] profile table, message types and hashes, rmw_zenoh's
keys and attachment, tracker adapters, frames. Only services/ros2_bridge uses it."""
