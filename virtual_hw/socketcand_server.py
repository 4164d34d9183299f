"""A socketcand-protocol TCP server that bridges its clients onto a python-can bus.

On machines without SocketCAN, ``virtual-hw serve --socketcand HOST:PORT`` offers
the virtual actuator to other processes; they connect with python-can's stock
client, ``can.Bus(interface="socketcand", host=..., port=..., channel=...)``.
Only what that client uses is implemented (the rawmode of the socketcand
protocol, ASCII over TCP)::

    server: < hi >
    client: < open CHANNEL >        server: < ok >
    client: < rawmode >             server: < ok >
    client: < send 123 3 11 22 33 > (ID hex; 3 or 8 digits; DLC; bytes in hex)
    server: < frame 123 1712345678.000001 112233 >   (ID, timestamp s, data hex)

A ``< send ... >`` that cannot be a classic CAN frame (an ID with a sign or beyond 11 or
29 bits, a DLC that is not the byte count or above 8) is refused with ``< error REASON >``
and not forwarded; the client stays connected and the server keeps serving.

The server is a hub: each frame from a client goes onto the server's bus (the
node listens there) and to every other client; each frame from the bus goes to
every client. The client's handshake reads each ``< ok >`` with one recv, so no
frame is sent to a client until it has sent its first frame after the
handshake or ``ATTACH_DELAY_S`` has passed, whichever comes first.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from types import TracebackType

import can

from virtual_hw.errors import VirtualHwError

log = logging.getLogger(__name__)

ATTACH_DELAY_S = 0.1  # a quiet client receives frames this long after its handshake
MAX_PENDING_CHARS = 4096  # a client line longer than this without '>' is garbage
SEND_TIMEOUT_S = 2.0  # a client that cannot take frames for this long is dropped
POLL_S = 0.05  # how often blocked threads look at the stop flag
MAX_STANDARD_ID = 0x7FF  # 11 bits
MAX_EXTENDED_ID = 0x1FFFFFFF  # 29 bits


class SocketcandError(VirtualHwError, OSError):
    """The socketcand server could not start or a client broke the protocol."""


def is_classic_frame(msg: can.Message) -> bool:
    """Whether ``msg`` can be sent as a socketcand frame: an ID in 0..11 or 29 bits and at
    most 8 data bytes (anything else on the bus is not forwarded)."""
    ident = msg.arbitration_id
    limit = MAX_EXTENDED_ID if msg.is_extended_id else MAX_STANDARD_ID
    return isinstance(ident, int) and 0 <= ident <= limit and len(msg.data) <= 8


def frame_to_text(msg: can.Message) -> str:
    """``< frame ID SECONDS DATA >`` for a python-can message."""
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = bytes(msg.data[: msg.dlc]).hex().upper()
    return f"< frame {ident} {msg.timestamp:.6f} {data} >"


class MalformedFrame(ValueError):
    """A ``< send ... >`` command that cannot be a CAN frame (the reason is the message)."""


_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


def _hex(text: str, what: str) -> int:
    if not text or not set(text) <= _HEX_DIGITS:  # int(..., 16) would take "-1", "+1", "0x1"
        raise MalformedFrame(f"expected {what} in hex digits, but got {text!r}")
    return int(text, 16)


def text_to_frame(command: str) -> can.Message | None:
    """Parse ``< send ID DLC B0 B1 ... >`` (None for another command).

    A send command that cannot be a classic CAN frame -- an ID with a sign or of more
    than 11 bits (3 digits) or 29 bits (more digits), a DLC other than the number of
    bytes or above 8, a byte that is not one -- raises :class:`MalformedFrame`.
    """
    parts = command.strip("<> \t\r\n").split()
    if not parts or parts[0] != "send":
        return None
    if len(parts) < 3:
        raise MalformedFrame(f"expected < send ID DLC BYTES... >, but got {command.strip()!r}")
    ident = _hex(parts[1], "a CAN ID")
    extended = len(parts[1]) > 3
    limit = MAX_EXTENDED_ID if extended else MAX_STANDARD_ID
    if ident > limit:
        raise MalformedFrame(f"expected a CAN ID of at most 0x{limit:X} "
                             f"({'29' if extended else '11'} bits), but got {parts[1]}")
    dlc = _hex(parts[2], "a DLC")
    data = bytes(_hex(b, "a data byte") for b in parts[3:])
    if any(len(b) > 2 for b in parts[3:]):
        raise MalformedFrame(f"expected data bytes of at most 2 hex digits, but got "
                             f"{' '.join(parts[3:])}")
    if dlc > 8 or dlc != len(data):
        raise MalformedFrame(f"expected a DLC of 0..8 equal to the number of data bytes "
                             f"({len(data)}), but got {dlc}")
    return can.Message(arbitration_id=ident, data=data, is_extended_id=extended,
                       timestamp=time.time())


class _Client:
    def __init__(self, sock: socket.socket, address: tuple[str, int]) -> None:
        self.sock = sock
        self.address = address
        self.lock = threading.Lock()
        self.attached_at: float | None = None  # monotonic time after which frames flow
        self.closed = False
        self.thread: threading.Thread | None = None

    @property
    def attached(self) -> bool:
        return self.attached_at is not None and time.monotonic() >= self.attached_at

    def send_text(self, text: str) -> bool:
        with self.lock:
            if self.closed:
                return False
            try:
                self.sock.sendall(text.encode("ascii"))
            except OSError:
                self.closed = True
                return False
        return True

    def close(self) -> None:
        with self.lock:
            self.closed = True
            with contextlib.suppress(OSError):
                self.sock.shutdown(socket.SHUT_RDWR)
            self.sock.close()


class SocketcandServer:
    """TCP server speaking the socketcand rawmode, bridged onto ``bus``.

    ``bus`` is typically a python-can ``virtual`` bus on the channel where the
    node sits; the server owns neither the bus nor the node.
    """

    def __init__(self, bus: can.BusABC, *, host: str = "127.0.0.1", port: int = 0,
                 channel: str = "vcan0") -> None:
        self.bus = bus
        self.host = host
        self.channel = channel
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._clients: list[_Client] = []
        self._clients_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.frames_from_clients = 0
        self.frames_to_clients = 0
        self.frames_refused = 0  # malformed frames, from clients or the bus, not forwarded

    @property
    def port(self) -> int:
        if self._listener is None:
            raise SocketcandError("expected a started server, but it is not listening")
        return int(self._listener.getsockname()[1])

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def client_count(self) -> int:
        with self._clients_lock:
            return sum(1 for c in self._clients if not c.closed)

    # -- lifecycle ---------------------------------------------------------
    def start(self) -> SocketcandServer:
        if self._listener is not None:
            return self
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self._requested_port))
        except OSError as exc:
            listener.close()
            raise SocketcandError(
                f"expected to listen on {self.host}:{self._requested_port}, but got: {exc}"
            ) from exc
        listener.listen(8)
        self._listener = listener
        self._stop.clear()
        for target, name in ((self._accept_loop, "accept"), (self._bus_loop, "bus")):
            thread = threading.Thread(target=target, name=f"socketcand-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("socketcand server listening on %s", self.address)
        return self

    def stop(self) -> None:
        if self._listener is None:
            return
        self._stop.set()
        for thread in self._threads:
            thread.join(5.0)
        self._threads.clear()
        with self._clients_lock:
            clients, self._clients = self._clients, []
        for client in clients:
            client.close()
        for client in clients:
            if client.thread is not None:
                client.thread.join(5.0)
        self._listener.close()
        self._listener = None

    def __enter__(self) -> SocketcandServer:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # -- threads -----------------------------------------------------------
    def _accept_loop(self) -> None:
        listener = self._listener
        assert listener is not None
        while not self._stop.is_set():
            ready, _, _ = select.select([listener], [], [], POLL_S)
            if not ready:
                continue
            try:
                sock, address = listener.accept()
            except OSError:
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(SEND_TIMEOUT_S)
            client = _Client(sock, address)
            thread = threading.Thread(target=self._client_loop, args=(client,),
                                      name=f"socketcand-client-{address[1]}", daemon=True)
            client.thread = thread
            with self._clients_lock:
                self._clients.append(client)
            thread.start()

    def _bus_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=POLL_S)
            except can.CanError:
                if self._stop.is_set():
                    break
                raise
            if msg is None:
                continue
            batch = [msg]
            while len(batch) < 256 and (more := self.bus.recv(timeout=0.0)) is not None:
                batch.append(more)
            texts = [frame_to_text(m) for m in batch if is_classic_frame(m)]
            self.frames_refused += len(batch) - len(texts)
            if texts:
                self._broadcast("".join(texts), len(texts), exclude=None)

    def _client_loop(self, client: _Client) -> None:
        try:
            self._serve_client(client)
        except OSError as exc:
            log.debug("socketcand client %s: %s", client.address, exc)
        finally:
            client.close()
            with self._clients_lock:
                if client in self._clients:
                    self._clients.remove(client)

    def _serve_client(self, client: _Client) -> None:
        if not client.send_text("< hi >"):
            return
        buffer = ""
        stage = "open"
        while not self._stop.is_set() and not client.closed:
            ready, _, _ = select.select([client.sock], [], [], POLL_S)
            if not ready:
                continue
            chunk = client.sock.recv(4096)
            if not chunk:
                return  # client closed the connection
            buffer += chunk.decode("ascii", errors="replace")
            while True:
                start = buffer.find("<")
                end = buffer.find(">", start + 1) if start >= 0 else -1
                if start < 0 or end < 0:
                    if start < 0 or len(buffer) > MAX_PENDING_CHARS:
                        buffer = ""
                    break
                command, buffer = buffer[start : end + 1], buffer[end + 1 :]
                stage = self._on_command(client, command, stage)
                if stage == "closed":
                    return

    def _on_command(self, client: _Client, command: str, stage: str) -> str:
        words = command.strip("<> \t\r\n").split()
        if not words:
            return stage
        if stage == "open":
            if words[0] == "open" and len(words) == 2:
                client.send_text("< ok >")
                return "mode"
            client.send_text("< error expected open >")
            return "closed"
        if stage == "mode":
            if words[0] == "rawmode":
                client.send_text("< ok >")
                client.attached_at = time.monotonic() + ATTACH_DELAY_S
                return "raw"
            client.send_text("< error only rawmode is supported >")
            return "closed"
        try:
            msg = text_to_frame(command)
        except MalformedFrame as exc:  # refused with a protocol error; the client stays
            self.frames_refused += 1
            log.debug("socketcand client %s: refused %r: %s", client.address, command, exc)
            client.send_text(f"< error {_protocol_text(str(exc))} >")
            return stage
        if msg is None:
            log.debug("socketcand client %s: ignored %r", client.address, command)
            return stage
        client.attached_at = time.monotonic()  # it has read our < ok >
        self.frames_from_clients += 1
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            log.warning("socketcand: cannot put a frame on the bus: %s", exc)
        self._broadcast(frame_to_text(msg), 1, exclude=client)
        return stage

    def _broadcast(self, text: str, count: int, exclude: _Client | None) -> None:
        with self._clients_lock:
            clients = [c for c in self._clients if c is not exclude and c.attached]
        for client in clients:
            if client.send_text(text):
                self.frames_to_clients += count


def _protocol_text(text: str) -> str:
    """``text`` fit for one socketcand reply: ASCII, no ``<``/``>`` that would end it."""
    return text.encode("ascii", "replace").decode("ascii").replace("<", "(").replace(">", ")")


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0 means any free port)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise SocketcandError(f"expected HOST:PORT, but got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise SocketcandError(f"expected a port number in HOST:PORT, but got {port!r}") from None
    if not 0 <= number <= 65535:
        raise SocketcandError(f"expected a port 0..65535, but got {number}")
    return host, number


__all__ = [
    "SocketcandError",
    "SocketcandServer",
    "frame_to_text",
    "parse_host_port",
    "text_to_frame",
]
