"""mfdi_ros: thin rclpy nodes and bag I/O adapting ``mfdi_core`` to ROS 2 topics and services."""
