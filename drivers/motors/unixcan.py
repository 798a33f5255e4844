"""A python-can interface between processes of one machine: SocketCAN frames over unix datagram sockets.

python-can's ``virtual`` bus joins only the threads of one interpreter, so a mock
motor on it shares the control loop's GIL. This bus joins processes: ``channel`` is
a directory, every bus on it binds a socket there and sends each frame to all the
others, as every node on a CAN bus sees every frame. A datagram is the 16 bytes of
Linux's ``struct can_frame``: what a SocketCAN socket carries. Registered as the
``exo_unix`` interface (an entry point of this distribution).
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from pathlib import Path

import can

CAN_FRAME = struct.Struct("=IB3x8s")  # can_id (with flags), len, pad, res0, res1, data[8]
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
# Peers are re-listed this often: a node that joins is heard from within this time.
PEER_REFRESH_S = 0.2


def pack_frame(msg: can.Message) -> bytes:
    """``msg`` as a SocketCAN ``struct can_frame``."""
    can_id = msg.arbitration_id & (CAN_EFF_MASK if msg.is_extended_id else 0x7FF)
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    data = bytes(msg.data)
    if len(data) > 8:
        raise can.CanOperationError(f"exo_unix: {len(data)} data bytes; classic CAN carries at most 8")
    return CAN_FRAME.pack(can_id, len(data), data)


def unpack_frame(raw: bytes, channel: str) -> can.Message:
    """The message in a ``struct can_frame``; a datagram of another size is an error."""
    if len(raw) != CAN_FRAME.size:
        raise can.CanOperationError(f"exo_unix: datagram of {len(raw)} bytes, not a {CAN_FRAME.size}-byte can_frame")
    can_id, length, data = CAN_FRAME.unpack(raw)
    if length > 8:
        raise can.CanOperationError(f"exo_unix: frame length {length} > 8")
    extended = bool(can_id & CAN_EFF_FLAG)
    return can.Message(timestamp=time.time(), arbitration_id=can_id & (CAN_EFF_MASK if extended else 0x7FF),
                       is_extended_id=extended, is_remote_frame=bool(can_id & CAN_RTR_FLAG),
                       is_error_frame=bool(can_id & CAN_ERR_FLAG), dlc=length, data=data[:length],
                       channel=channel, is_rx=True)


class UnixDatagramBus(can.BusABC):
    """One node on a bus whose medium is a directory of unix datagram sockets."""

    def __init__(self, channel: str, receive_own_messages: bool = False, **kwargs):
        if not channel:
            raise can.CanInterfaceNotImplementedError("exo_unix: channel must be a directory path")
        self._dir = Path(channel)
        try:
            self._dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise can.CanInitializationError(f"exo_unix: cannot use {channel}: {exc}") from None
        self._path = self._dir / f"node-{os.getpid()}-{id(self):x}.sock"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._sock.bind(str(self._path))
        except OSError as exc:
            self._sock.close()
            raise can.CanInitializationError(f"exo_unix: cannot bind {self._path}: {exc}") from None
        self._sock.setblocking(False)
        self._own = receive_own_messages
        self.overruns = 0  # frames a peer's full queue did not take
        self._peers: list[str] = []
        self._listed = 0.0
        self.channel_info = f"exo_unix {channel}"
        super().__init__(channel=channel, **kwargs)

    def _peer_list(self) -> list[str]:
        now = time.monotonic()
        if now - self._listed > PEER_REFRESH_S:
            try:
                names = os.listdir(self._dir)
            except OSError as exc:
                raise can.CanOperationError(f"exo_unix: bus directory {self._dir}: {exc}") from None
            me = self._path.name
            self._peers = [str(self._dir / n) for n in names if n.endswith(".sock") and n != me]
            self._listed = now
        return self._peers

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frame = pack_frame(msg)
        gone = []
        for peer in self._peer_list():
            try:
                self._sock.sendto(frame, peer)
            except ConnectionRefusedError:
                # Nothing is bound there: a node that died without cleaning up. Its file can go.
                gone.append(peer)
                try:
                    os.unlink(peer)
                except OSError:
                    pass
            except FileNotFoundError:
                gone.append(peer)  # a node that has left
            except BlockingIOError:
                # The receiver's queue is full (net.unix.max_dgram_qlen frames): lost at that node only, as in
                # a CAN controller's receive overrun; the sender's frame went out to the others.
                self.overruns += 1
            except OSError as exc:
                raise can.CanOperationError(f"exo_unix: send to {peer}: {exc}") from None
        if gone:
            self._peers = [p for p in self._peers if p not in gone]
        if self._own:
            self._sock.sendto(frame, str(self._path))

    def _recv_internal(self, timeout: float | None):
        try:
            raw = self._sock.recv(64)
        except BlockingIOError:
            if timeout == 0:
                return None, False
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            try:
                raw = self._sock.recv(64)
            except BlockingIOError:
                return None, False
        except OSError as exc:
            raise can.CanOperationError(f"exo_unix: receive: {exc}") from None
        return unpack_frame(raw, str(self._dir)), False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
        try:
            self._path.unlink()
        except FileNotFoundError:
            pass
