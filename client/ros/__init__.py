"""ROS interop for the client, all without a ROS installation.

- :mod:`client.ros.pointcloud2`: ``sensor_msgs/PointCloud2`` layouts decoded and encoded
  with numpy alone (any field offsets and datatypes, padding, row step, endianness,
  organised or not).
- :mod:`client.ros.bag`: that message read from ROS 1 bags, ROS 2 bags (sqlite3 or MCAP
  storage) and plain MCAP files, with ``rosbags``.
- :mod:`client.ros.messages`: grasps as ``moveit_msgs/Grasp``-shaped mappings and a
  ``geometry_msgs/PoseArray``, with the TCP convention spelled out.
- :mod:`client.ros.recording`: an MCAP file Foxglove opens (the cloud, the affordance map,
  the grasps and the hand outlines), with ``mcap`` and ``mcap-ros2-support``.
- :mod:`client.ros.panda`: the Panda hand's numbers the above need (no torch).

``rosbags``, ``mcap`` and ``mcap-ros2-support`` come with the ``ros`` extra
(``pip install -e '.[client,ros]'``); each module imports them only where used, so
``import client`` never needs them. Nothing here runs or talks to a ROS node.
"""

#: The install hint every "needs the ros extra" error gives.
ROS_EXTRA_HINT = "pip install -c constraints.txt -e '.[client,ros]'"


class RosInputError(ValueError):
    """A recording or message that cannot be planned on; the text is one line for people
    (the CLI prints it as is)."""


def need(module: str, what: str):
    """Import ``module`` for ``what``, or a :class:`RosInputError` saying how to get it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise RosInputError(f"{what} needs the `{module.split('.')[0]}` package of the ros "
                            f"extra: {ROS_EXTRA_HINT}") from None
