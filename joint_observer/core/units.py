"""Units the package shares: time is kept as integer nanoseconds, as ROS stamps are."""

from __future__ import annotations

#: nanoseconds per second (ROS ``builtin_interfaces/Time`` holds sec + nanosec)
NS_PER_S = 1_000_000_000
