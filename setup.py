"""ament_python package ``mfdi``: installs ``mfdi_core`` (algorithms) and ``mfdi_ros`` (nodes).

Pinned versions of every dependency live in ``requirements.txt`` (installed by ``make setup``);
the names below are what a ROS-native or pip install needs, unpinned.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mfdi"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["tests", "tests.*", "benchmarks"]),
    package_data={"mfdi_core": ["data/*", "data/**/*"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools", "numpy", "scipy", "scikit-learn", "numba", "matplotlib",
                      "PyYAML", "mcap", "rosbags"],
    zip_safe=False,
    maintainer="mfdi developers",
    maintainer_email="mfdi@example.org",
    description="Multifidelity fault identification of aircraft electromechanical actuators",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "mfdi = mfdi_core.cli:main",
            "bag_replay = mfdi_ros.bag_replay:main",
            "ema_simulator = mfdi_ros.ema_simulator:main",
            "compression = mfdi_ros.compression:main",
            "model_server = mfdi_ros.model_server:main",
            "diagnosis = mfdi_ros.diagnosis:main",
            "fault_monitor = mfdi_ros.fault_monitor:main",
        ],
        "mfdi.commands": [
            "bag = mfdi_ros.bag_commands",
            "launch = mfdi_ros.launch_commands",
        ],
    },
)
