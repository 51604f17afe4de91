"""Opening a python-can bus explicitly, and recording every frame it carries.

Nothing here reads the environment or ``~/.canrc``: the interface and channel are always passed in
(python-can's ``ignore_config=True``), so a robot never drives on a bus somebody configured in a
home directory.

Recording uses python-can's own writers (:func:`can.Logger`, format by extension: ``.blf``,
``.log``, ``.asc``, ``.csv``, ...), so a recording replays with ``python -m can.player FILE``.
Frames this process *sends* are recorded too (``is_rx=False``), not only the ones it receives: a
recording of a drive then holds the driver's setpoints next to the nodes' telemetry.
"""
from __future__ import annotations

import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

import can

log = logging.getLogger(__name__)


class BusOpenError(RuntimeError):
    """The bus could not be opened (bad interface name, missing device, unsafe network)."""


def _only_loopback() -> bool:
    """True when every network interface of this process's namespace is loopback.

    Uses ``if_nameindex`` (netlink in the current namespace), not ``/sys/class/net``, which still
    shows the parent namespace after ``unshare -n``."""
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        return False
    return all(name == "lo" for name in names)


def open_bus(interface: str, channel: str, bitrate: int | None = None, record: str | Path | None = None,
             **bus_kwargs: Any) -> can.BusABC:
    """Open a python-can bus with explicit settings only.

    ``interface``: a python-can interface name (``socketcan``, ``virtual``, ``udp_multicast``, ...);
    ``channel``: ``can0``/``vcan0``, a virtual bus name or a multicast group; ``bitrate`` in bit/s
    (ignored by ``socketcan``/``virtual``, where ``ip link`` or nobody sets it); ``record``: a file
    to record every sent and received frame into (format by extension).

    ``udp_multicast`` is refused unless this process's network namespace has only ``lo``: in the
    normal namespace its datagrams would leave the machine.
    Raises :class:`BusOpenError`."""
    if interface == "udp_multicast" and not _only_loopback():
        raise BusOpenError("udp_multicast is only allowed inside a private network namespace whose only "
                           "interface is lo (see harness/netns.py); this namespace has others")
    kwargs = dict(bus_kwargs)
    if bitrate is not None and interface not in ("socketcan", "virtual", "udp_multicast"):
        kwargs["bitrate"] = int(bitrate)
    try:
        bus = can.Bus(channel=channel, interface=interface, ignore_config=True, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusOpenError(f"cannot open CAN bus {interface}:{channel}: {exc}") from exc
    if record:
        return RecordingBus(bus, record)
    return bus


#: BLF numbers a frame's channel in an unsigned 16-bit field
_BLF_MAX_CHANNEL = 0xFFFF


class FrameRecorder(can.Listener):
    """Writes frames to a python-can log file (format by extension), thread-safely.

    Both the send path and the receive path of :class:`RecordingBus` feed it, from different
    threads, and python-can's writers are not thread-safe on their own. A frame the writer cannot
    take is a counted drop (``write_errors``), never an exception into the bus that carried it: a
    recording must not stop a robot. BLF numbers channels (``can0`` -> 0) in 16 bits; a frame
    whose channel name ends in a larger number is written on the writer's default channel."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.Logger(str(self.path))
        self._blf = self.path.suffix.lower() == ".blf"
        self._lock = threading.Lock()
        self._stopped = False
        self.frames = 0
        self.write_errors = 0

    def on_message_received(self, msg: can.Message) -> None:
        if self._blf:
            number = can.util.channel2int(msg.channel)
            if number is not None and not 0 <= number <= _BLF_MAX_CHANNEL:
                msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                  is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                  is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data,
                                  is_fd=msg.is_fd, is_rx=msg.is_rx, channel=None)
        with self._lock:
            if self._stopped:
                return
            try:
                self._writer.on_message_received(msg)
            except Exception as exc:  # struct.error, OSError (disk full), ...
                self.write_errors += 1
                if self.write_errors == 1:
                    log.warning("recording %s: cannot write a frame (%s); counting the drops", self.path, exc)
                return
            self.frames += 1

    def stop(self) -> None:
        with self._lock:
            if not self._stopped:
                self._stopped = True
                self._writer.stop()


class RecordingBus(can.BusABC):
    """A bus that passes everything through to ``inner`` and records every frame, both ways.

    Sent frames are stamped with the wall-clock time (python-can's log formats use epoch seconds)
    and ``is_rx=False`` before they are written."""

    def __init__(self, inner: can.BusABC, path: str | Path):
        self.inner = inner
        self.recorder = FrameRecorder(path)
        self.channel_info = f"recording {getattr(inner, 'channel_info', '?')} -> {path}"
        super().__init__(channel=getattr(inner, "channel", None))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        copy = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                           is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data,
                           is_fd=msg.is_fd, is_rx=False, channel=msg.channel)
        self.recorder.on_message_received(copy)

    def _recv_internal(self, timeout: float | None):
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.recorder.on_message_received(msg)
        return msg, False

    def shutdown(self) -> None:
        super().shutdown()
        self.recorder.stop()
        self.inner.shutdown()
