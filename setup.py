"""ament_python package wm_monitor: the repo root is the package."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "wm_monitor"


def share_files(folder: str) -> list:
    """Install every file under ``folder`` into share/wm_monitor/<folder>, keeping sub-folders."""
    entries = {}
    for path in glob(os.path.join(folder, "**", "*"), recursive=True):
        if os.path.isfile(path):
            target = os.path.join("share", PACKAGE, os.path.dirname(path))
            entries.setdefault(target, []).append(path)
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["wm_monitor*", "policy_node*", "sim_bridge*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ]
    + share_files("config")
    + share_files("launch")
    + share_files("models"),
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="wm_monitor developers",
    maintainer_email="wm-monitor@example.com",
    description="World-model anomaly monitor for a learned quadcopter controller.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_bridge = sim_bridge.entry_points:sim_bridge",
            "policy = policy_node.policy_node:main",
            "world_model = wm_monitor.ros.world_model_node:main",
            "monitor = wm_monitor.ros.monitor_node:main",
            "train = wm_monitor.tools.train:main",
            "evaluate_agent = wm_monitor.evaluation.evaluate_agent:main",
            "calibrate = wm_monitor.tools.calibrate:main",
            "evaluate_detectors = wm_monitor.evaluation.detection_benchmark:main",
            "demo = wm_monitor.tools.demo:main",
            "plot_flight = wm_monitor.tools.plot_flight:main",
            "record = wm_monitor.ros.record_node:main",
            "replay = wm_monitor.tools.replay:main",
            "mavlink_bridge = wm_monitor.ros.mavlink_bridge_node:main",
            "sim_vehicle = sim_bridge.entry_points:sim_vehicle",
            "reproduce_paper = wm_monitor.tools.reproduce_paper:main",
        ],
    },
)
