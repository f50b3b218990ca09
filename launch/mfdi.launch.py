"""ROS-native launch file for the mfdi onboard graph (``ros2 launch mfdi mfdi.launch.py``).

The same nodes and parameters as ``mfdi launch``: it reads the package's ``config/graph.yaml``
(node names, executables, per-node overrides) and passes ``config/mfdi.yaml`` to every node.
Arguments: ``graph:=<file>`` (another graph file) and ``fault:=k1,...,k7`` (the simulator's
injected fault vector). ``launch``/``launch_ros`` are not on PyPI; with the pip wheels use
``mfdi launch`` instead.
"""
from __future__ import annotations

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "mfdi"


def _nodes(context, *_args, **_kwargs):
    share = get_package_share_directory(PACKAGE)
    graph_path = LaunchConfiguration("graph").perform(context) or os.path.join(
        share, "config", "graph.yaml")
    with open(graph_path, encoding="utf-8") as f:
        graph = yaml.safe_load(f)
    params_file = graph.get("params_file")
    if params_file:
        params_file = os.path.join(os.path.dirname(graph_path), params_file)
    fault = LaunchConfiguration("fault").perform(context)
    actions = []
    for spec in graph["nodes"]:
        # The nodes are managed: without a lifecycle supervisor, each brings itself up
        # (configure, then activate) as the project's launcher would.
        overrides = {"autostart": True, **dict(spec.get("parameters") or {})}
        if fault and spec["executable"] == "ema_simulator":
            overrides["fault"] = [float(v) for v in fault.split(",")]
        parameters = ([params_file] if params_file else []) + ([overrides] if overrides else [])
        actions.append(Node(package=PACKAGE, executable=spec["executable"], name=spec["name"],
                            namespace=graph.get("namespace") or "", parameters=parameters,
                            additional_env={str(k): str(v) for k, v in
                                            {**(graph.get("env") or {}),
                                             **(spec.get("env") or {})}.items()},
                            output="screen", emulate_tty=True))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("graph", default_value="",
                              description="graph file (default: the package's graph.yaml)"),
        DeclareLaunchArgument("fault", default_value="",
                              description="injected fault vector k1,...,k7 for the simulator"),
        OpaqueFunction(function=_nodes),
    ])
