"""Launch the whole fcdl graph on a real ROS 2 install.

``ros2 launch fcdl_planner closed_loop.launch.py episodes:=3 checkpoint:=/path/ckpt.pt
record:=run`` (the bag directory, refused if it exists and is not empty; ``record:=''``
disables recording; also ``env:=``, ``task:=``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _config(pkg: str, name: str) -> str:
    return os.path.join(get_package_share_directory(pkg), "config", name)


def _nodes(context):
    episodes = int(LaunchConfiguration("episodes").perform(context))
    checkpoint = LaunchConfiguration("checkpoint").perform(context)
    record = LaunchConfiguration("record").perform(context)
    env = LaunchConfiguration("env").perform(context)
    task = LaunchConfiguration("task").perform(context)
    consumers = 3 if record else 2
    actions = []
    if record:
        actions.append(
            Node(
                package="fcdl_sim",
                executable="recorder",
                name="recorder",
                parameters=[_config("fcdl_sim", "recorder_node.yaml"), {"output": record}],
            )
        )
    actions.append(
        Node(
            package="fcdl_model",
            executable="model_node",
            name="model_node",
            parameters=[
                _config("fcdl_model", "model_node.yaml"),
                {"checkpoint": checkpoint, "min_lcg_subscribers": 1 if record else 0},
            ],
        )
    )
    actions.append(
        Node(
            package="fcdl_planner",
            executable="cem_node",
            name="cem_node",
            parameters=[_config("fcdl_planner", "cem_node.yaml"), {"min_subscribers": consumers}],
        )
    )
    sim = Node(
        package="fcdl_sim",
        executable="sim_node",
        name="sim_node",
        parameters=[
            _config("fcdl_sim", "sim_node.yaml"),
            {"max_episodes": episodes, "min_subscribers": consumers, "env": env, "task": task},
        ],
    )
    actions.append(sim)
    # the simulator ends after max_episodes: shut the rest down (the recorder finishes its file)
    actions.append(
        RegisterEventHandler(
            OnProcessExit(target_action=sim, on_exit=[EmitEvent(event=Shutdown())])
        )
    )
    return actions


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument("episodes", default_value="3"),
            DeclareLaunchArgument("checkpoint", default_value=""),
            DeclareLaunchArgument("record", default_value="run"),
            DeclareLaunchArgument("env", default_value="chemical"),
            DeclareLaunchArgument("task", default_value="train"),
            OpaqueFunction(function=_nodes),
        ]
    )
