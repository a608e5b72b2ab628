"""DDS transport settings the project names (environment variables read by rmw_fastrtps).

``UDP_ONLY_ENV`` runs a node graph over UDPv4 without Fast DDS's shared-memory transport:
subnet discovery with localhost as a static peer (so it works without multicast) and UDPv4 as
the only built-in transport. With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the project's
default) rmw_fastrtps always adds shared memory, and a reader SIGKILLed while it holds a
shared-memory buffer stalls its writer for seconds at a time (Fast DDS 2.14.5's dead-port
recovery, eProsima/Fast-DDS#6485; measured by ``benchmarks/bench_reader_kill.py``, docs/ros.md
"Faults"). Discovery then reaches the subnet: give such a graph a ``ROS_DOMAIN_ID`` of its own.
"""

from __future__ import annotations

UDP_ONLY_ENV: dict[str, str] = {
    "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
    "ROS_STATIC_PEERS": "127.0.0.1",
    "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
}
