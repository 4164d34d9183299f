"""Peer process for the cross-process client test (not a test module).

Runs the virtual actuator (ideal model, lockstep) on a private virtual bus and
offers it through the socketcand server on 127.0.0.1 (a free port). Prints
``port N`` once listening, then serves until its stdin is closed.
"""

from __future__ import annotations

import sys

import can

from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.node import VirtualActuatorNode
from virtual_hw.socketcand_server import SocketcandServer


def main() -> int:
    with can.Bus(interface="virtual", channel="peer-node") as node_bus, \
            can.Bus(interface="virtual", channel="peer-node") as server_bus, \
            VirtualActuatorNode(node_bus, build_ideal_drive(), clock="lockstep"), \
            SocketcandServer(server_bus, host="127.0.0.1", port=0) as server:
        print(f"port {server.port}", flush=True)
        sys.stdin.read()  # until the test closes our stdin
    return 0


if __name__ == "__main__":
    sys.exit(main())
