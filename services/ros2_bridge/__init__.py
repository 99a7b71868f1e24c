"""The ROS 2 bridge: apfnav as seen by ROS 2 tools, and ROS 2 robots driven by apfnav (rmw_zenoh wire)."""
