"""Byte transports between the simulator and PX4's ``simulator_mavlink`` (loopback or LAN).

* :class:`TcpServer`: PX4's default.  The simulator listens on 4560 + instance and PX4 connects
  (and reconnects after a drop); ``TCP_NODELAY`` on the accepted socket, as PX4 sets on its side.
* :class:`UdpPeer`: ``simulator_mavlink start -u PORT``.  PX4 binds PORT and learns the
  simulator's address from the first datagram it receives, so the simulator sends first, to
  HOST:PORT, from an ephemeral port; nothing here relies on any one datagram arriving.

Both are non-blocking with ``select`` timeouts: no call blocks longer than the timeout it is
given, and there are no threads.
"""
from __future__ import annotations

import select
import socket
import time

SPIN_S = 300e-6      # busy-poll before sleeping in select (see _spin)


class TransportError(OSError):
    """The transport cannot be set up (bad address, port in use): a user error."""


class TcpServer:
    """Listening TCP socket with at most one connected peer at a time."""

    kind = "tcp"
    datagrams = False           # a byte stream: a frame may span reads

    def __init__(self, host: str, port: int):
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((host, port))
            self.listener.listen(1)
        except OSError as e:
            self.listener.close()
            raise TransportError(e.errno, f"cannot listen on TCP {host}:{port}: {e.strerror}") from None
        self.listener.setblocking(False)
        self.address = self.listener.getsockname()
        self.conn: socket.socket | None = None
        self.connections = 0
        self.disconnects = 0

    @property
    def connected(self) -> bool:
        return self.conn is not None

    def wait_connected(self, timeout_s: float) -> bool:
        """Accept a peer if there is none, waiting at most ``timeout_s``; True when connected."""
        if self.conn is not None:
            return True
        r, _, _ = select.select([self.listener], [], [], max(timeout_s, 0.0))
        if not r:
            return False
        try:
            conn, _ = self.listener.accept()
        except (BlockingIOError, ConnectionAbortedError):
            return False
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self.conn = conn
        self.connections += 1
        return True

    def send(self, data: bytes) -> None:
        """Send all of ``data`` (waiting for buffer space at most 1 s); drop the peer on error."""
        if self.conn is None:
            return
        view = memoryview(data)
        deadline = None
        while view:
            try:
                sent = self.conn.send(view)
                view = view[sent:]
            except BlockingIOError:
                if deadline is None:
                    deadline = time.monotonic() + 1.0
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self._drop()
                    return
                select.select([], [self.conn], [], remaining)
            except OSError:
                self._drop()
                return

    def recv_into(self, buf, timeout_s: float) -> int:
        """Bytes that arrive within ``timeout_s``, into ``buf``: their count, 0 if none came, -1 if
        the peer went away (it is dropped)."""
        if self.conn is None:
            return -1
        try:
            n = _spin(self.conn.recv_into, buf, timeout_s)
        except BlockingIOError:
            if timeout_s <= 0.0 or not select.select([self.conn], [], [], timeout_s)[0]:
                return 0
            try:
                n = self.conn.recv_into(buf)
            except BlockingIOError:
                return 0
            except OSError:
                n = 0
        except OSError:
            n = 0
        if n == 0:
            self._drop()
            return -1
        return n

    def _drop(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
            self.disconnects += 1

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
        self.listener.close()


class UdpPeer:
    """UDP socket sending to PX4's ``simulator_mavlink -u`` port and receiving its replies."""

    kind = "udp"
    datagrams = True            # each read is one datagram of whole frames

    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.remote = (socket.gethostbyname(host), port)
            # a loopback peer needs no socket open to the network
            self.sock.bind(("127.0.0.1" if self.remote[0].startswith("127.") else "0.0.0.0", 0))
            # not connect()ed: PX4's socket is bound to INADDR_ANY, so its replies may come from
            # another address than the one we send to (a hostname on 127.0.1.1, a multi-homed host)
        except OSError as e:
            self.sock.close()
            raise TransportError(e.errno, f"cannot use UDP {host}:{port}: {e.strerror or e}") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.connected = True
        self.connections = 1
        self.disconnects = 0

    def wait_connected(self, timeout_s: float) -> bool:
        return True

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.remote)
        except (BlockingIOError, ConnectionRefusedError):
            pass    # PX4 not bound yet (ICMP port unreachable) or buffer full: a lost datagram

    def recv_into(self, buf, timeout_s: float) -> int:
        """One datagram within ``timeout_s``, into ``buf``: its length (0: nothing came)."""
        try:
            return _spin(self.sock.recv_into, buf, timeout_s)
        except (BlockingIOError, ConnectionRefusedError):
            pass
        if timeout_s <= 0.0 or not select.select([self.sock], [], [], timeout_s)[0]:
            return 0
        try:
            return self.sock.recv_into(buf)
        except (BlockingIOError, ConnectionRefusedError):
            return 0

    def close(self) -> None:
        self.sock.close()


def _spin(recv_into, buf, timeout_s: float) -> int:
    """``recv_into(buf)`` retried for up to ``SPIN_S`` before the caller sleeps in ``select``.

    A lockstep reply usually arrives within tens of microseconds; putting the process to sleep
    and waking it costs about as much again, so a short bounded poll first raised the TCP
    exchange rate from 26x to 29-30x real time (bench/bench_bridge.py, before the exchange was
    compiled).  Raises
    BlockingIOError when nothing came.
    """
    end = time.perf_counter() + min(SPIN_S, max(timeout_s, 0.0))
    while True:
        try:
            return recv_into(buf)
        except BlockingIOError:
            if time.perf_counter() >= end:
                raise


def parse_host_port(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port); ValueError with a message naming what is wrong."""
    host, sep, port_s = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"HOST:PORT, got {text!r}")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"HOST:PORT with a numeric port, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"a port in 1..65535, got {port}")
    return host, port
