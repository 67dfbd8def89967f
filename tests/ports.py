"""Ports for tests that need a fixed, instance-offset one (PX4's 14540+N, 18570+N): the first
instance whose port is free now, or the test is skipped (another run holds them all)."""
from __future__ import annotations

import socket

import pytest


def free_instance(base: int, instances: range, host: str = "127.0.0.1") -> int:
    """The first N in ``instances`` with UDP ``host:base+N`` free to bind."""
    for n in instances:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((host, base + n))
            return n
        except OSError:
            continue
        finally:
            s.close()
    pytest.skip(f"no free UDP port {base + instances.start}..{base + instances.stop - 1}")
