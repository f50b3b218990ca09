"""Test-wide settings: keep ROS logs and DDS discovery inside the test run."""
import os
import tempfile

os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="mfdi-roslog-"))
os.environ["ROS_PYTHON_CHECK_FIELDS"] = "1"
os.environ.setdefault("MPLBACKEND", "Agg")
