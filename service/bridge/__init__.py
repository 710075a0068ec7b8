"""The policy stream and the robot bridge: signed policies over Zenoh, ROS 2 messages, the simulated robot."""
