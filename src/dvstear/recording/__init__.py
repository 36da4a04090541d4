"""Task-frame recordings: ROS 2 bags in MCAP (rosbags), a crash-tolerant reader, CSV export."""
