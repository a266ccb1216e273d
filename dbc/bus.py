"""Which CAN bus the bench uses: resolved in this one place (python-can's own order, plus ours).

:func:`resolve_bus` returns a :class:`BusConfig` by the first rule that applies: explicit
``--interface`` / ``--channel``; python-can's configuration (:func:`can.util.load_config`);
SocketCAN ``vcan0`` when it exists; python-can's ``virtual`` on a private channel, announced by
one notice line. :attr:`BusConfig.threads` says the nodes must run as threads (``virtual``);
:meth:`BusConfig.open` opens the bus. ``udp_multicast`` (:func:`refuse_interface`), an unknown
interface (from the arguments or python-can's configuration, whose errors name their source), a
bus that cannot be opened and node processes on ``virtual`` raise SpecError, one line. The rules and why: docs/bus.md "Which bus: resolution order"."""

from __future__ import annotations

import configparser
import itertools
import json
import os
import queue
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import can.util
from can.interfaces.virtual import VirtualBus, channels_lock

from dbc.errors import SpecError

REFUSED = {"udp_multicast": "sends off this machine over the default route (use 'virtual', or "
                            "'socketcan' with vcan0)"}
_virtual_ids = itertools.count(1)


@dataclass(frozen=True)
class BusConfig:
    """A resolved bus: python-can interface name, channel, extra kwargs, and how it was chosen."""

    interface: str
    channel: str
    source: str  # "arguments", "python-can config", "vcan0 present", "fallback"
    notice: str | None = None
    kwargs: dict = field(default_factory=dict, hash=False, compare=False)

    @property
    def threads(self) -> bool:
        """True when the nodes must share one process (python-can's in-process virtual bus)."""
        return self.interface == "virtual"

    def node_threads(self, nodes: str = "auto") -> bool:
        """Whether the nodes run as threads of this process, for ``--nodes`` auto | threads |
        processes (auto: threads on ``virtual``, processes elsewhere). SpecError for processes
        on ``virtual``, which only connects Bus objects of one process."""
        threads = self.threads if nodes == "auto" else nodes == "threads"
        if not threads and self.interface == "virtual":
            raise SpecError("the 'virtual' interface only connects threads of one process: "
                            "use `nodes` threads (the default) or `interface` socketcan")
        return threads

    def describe(self) -> str:
        return f"{self.interface}:{self.channel}"

    def as_json(self) -> dict:
        return {"interface": self.interface, "channel": self.channel, "source": self.source}

    def open(self, tap: bool = False, **kwargs) -> can.BusABC:
        """A new python-can Bus on this configuration (one per node: one Notifier per Bus);
        ``virtual`` opens :class:`LightCopyVirtualBus`. ``tap``: a listener that only reads, in
        rounds, through :func:`drain` (on ``virtual`` a :class:`FrameTap`, no copy per frame;
        elsewhere an ordinary Bus)."""
        options = dict(self.kwargs, **kwargs)
        try:
            if self.interface == "virtual":
                return LightCopyVirtualBus(channel=self.channel, tap=tap, **options)
            return can.Bus(interface=self.interface, channel=self.channel, **options)
        except (can.CanError, OSError, ImportError, ValueError) as exc:
            raise SpecError(f"cannot open CAN bus {self.describe()}: {exc} (for SocketCAN: "
                            "`bench vcan up`; or pass `interface` virtual)") from None


class FrameTap(queue.Queue):
    """The receive queue of a :class:`LightCopyVirtualBus` opened with ``tap=True``: it holds
    (receive timestamp [s], the sender's own Message) pairs, no copy. For a listener that only
    reads and keeps a few frames (the live view: the latest of each message every 50 ms), which
    copies just those (:func:`received`). The bench's senders never change a Message once sent."""


class LightCopyVirtualBus(VirtualBus):
    """python-can's ``virtual`` bus (same channels: it talks with every VirtualBus of this
    process), with a lighter copy per receiver. VirtualBus.send gives each other Bus on the
    channel ``copy.deepcopy(msg)``: 16 us per frame and receiver measured here (python-can
    4.6), about 12 % of a lockstep tick at 15x real time for each listener (recorder, live
    view). This send builds each receiver's Message from the fields with its own copy of the
    data, unchecked (the sender's Message was checked when it was made): 2 us; the receivers
    get the same fields as before (docs/performance.md). A ``tap`` receiver (:class:`FrameTap`)
    gets no copy at all."""

    def __init__(self, channel: str, tap: bool = False, **kwargs):
        super().__init__(channel=channel, **kwargs)
        if tap:
            with channels_lock:
                tap_queue: FrameTap = FrameTap()
                self.channel[self.channel.index(self.queue)] = tap_queue
                self.queue = tap_queue

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            item = ((timestamp, msg) if isinstance(bus_queue, FrameTap) else
                    received(timestamp, msg, self.channel_id, bus_queue is not self.queue))
            try:
                bus_queue.put(item, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if isinstance(msg, tuple):  # a tap read with recv(): its copy, as any receiver's
            msg = received(*msg, self.channel_id)
        return msg, filtered

    def drain(self) -> list[tuple[float, can.Message]]:
        """Every (receive timestamp [s], Message) queued for this Bus, oldest first, taken at once
        under the queue's lock (a listener that reads in rounds: one lock instead of one ``recv``
        per frame). On a tap the Messages are the senders' own."""
        self._check_if_open()
        q = self.queue
        with q.mutex:
            taken = list(q.queue)
            q.queue.clear()
            q.not_full.notify_all()
        if isinstance(q, FrameTap):
            return taken
        return [(m.timestamp, m) for m in taken]


def received(timestamp: float, msg: can.Message, channel, is_rx: bool = True) -> can.Message:
    """A receiver's copy of ``msg`` (its own data), received at ``timestamp`` [s] on ``channel``."""
    return can.Message(
        timestamp=timestamp, arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame, channel=channel, dlc=msg.dlc,
        data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=is_rx,
        bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
        check=False)


def drain(bus: can.BusABC) -> list[tuple[float, can.Message]]:
    """Every (receive timestamp [s], Message) queued on ``bus`` now, without waiting:
    :meth:`LightCopyVirtualBus.drain`, else ``recv(0)`` until it returns None (SocketCAN: the
    socket's kernel queue)."""
    if isinstance(bus, LightCopyVirtualBus):
        return bus.drain()
    taken = []
    while (msg := bus.recv(0.0)) is not None:
        taken.append((msg.timestamp, msg))
    return taken


SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux: SO_RCVBUF past rmem_max (root)


def grow_receive_buffer(bus: can.BusABC, nbytes: int) -> int | None:
    """Ask the kernel for an ``nbytes`` receive queue on a SocketCAN bus's socket, so a reader
    that falls behind for a while (a recorder on a loaded machine) is late rather than lossy.

    SO_RCVBUFFORCE when the process may (CAP_NET_ADMIN), else SO_RCVBUF, which the kernel caps
    at net.core.rmem_max. Returns the queue size granted in bytes (the kernel doubles the request
    for its bookkeeping), or None on a bus without a socket (virtual: an unbounded queue).
    """
    sock = getattr(bus, "socket", None)
    return grow_socket_receive_buffer(sock, nbytes) if isinstance(sock, socket.socket) else None


def grow_socket_receive_buffer(sock: socket.socket, nbytes: int) -> int:
    """:func:`grow_receive_buffer` on a socket itself (a bare CAN_RAW socket): the queue size
    granted [bytes]."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, nbytes)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def vcan0_present() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def refuse_interface(interface: str | None) -> None:
    """SpecError for an interface the bench never uses (``udp_multicast``: off the machine)."""
    if interface in REFUSED:
        raise SpecError(f"CAN interface '{interface}' is refused: {REFUSED[interface]}")


def _check(interface: str) -> None:
    refuse_interface(interface)
    if interface not in can.VALID_INTERFACES:
        raise SpecError(f"unknown CAN interface '{interface}' (python-can knows: "
                        f"{', '.join(sorted(can.VALID_INTERFACES))})")


def _fresh_virtual_channel() -> str:
    """A channel private to this run, so parallel runs in one process never hear each other."""
    return f"vawt-{os.getpid()}-{next(_virtual_ids)}"


def resolve_bus(interface: str | None = None, channel: str | None = None) -> BusConfig:
    """The bus to use; see the module docstring for the order. Raises SpecError on a bad choice."""
    if interface:
        _check(interface)
        if not channel:
            channel = ("vcan0" if interface == "socketcan" else
                       _fresh_virtual_channel() if interface == "virtual" else None)
            if channel is None:
                raise SpecError(f"`interface` {interface} needs `channel`")
        return BusConfig(interface, str(channel), "arguments")
    config = _python_can_config(channel)
    if config is not None:
        _check(config["interface"])
        extra = {k: v for k, v in config.items() if k not in ("interface", "channel")}
        chan = config.get("channel") or ("vcan0" if config["interface"] == "socketcan" else
                                          _fresh_virtual_channel())
        return BusConfig(config["interface"], str(chan), "python-can config", kwargs=extra)
    if vcan0_present():
        return BusConfig("socketcan", channel or "vcan0", "vcan0 present")
    chan = channel or _fresh_virtual_channel()
    return BusConfig("virtual", chan, "fallback",
                     notice="bench: no SocketCAN vcan0 here; using python-can's 'virtual' bus "
                            "with all nodes as threads of this process")


def _python_can_config(channel: str | None) -> dict | None:
    """python-can's own configuration (:func:`can.util.load_config`: ``can.rc``, CAN_INTERFACE,
    CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, the files of ``can.util.CONFIG_FILES`` such as
    ~/.canrc), or None if it names no interface. It is the user's input: an unknown interface,
    a bad value or a file configparser cannot read raises SpecError naming where it came from."""
    given = {"channel": channel} if channel else {}
    try:
        config = can.util.load_config(config=given)
    except configparser.Error as exc:
        raise SpecError(f"python-can's configuration file {_broken_file()}: cannot read it "
                        f"({_one_line(exc)})") from None
    except json.JSONDecodeError as exc:
        raise SpecError(f"python-can's configuration: $CAN_CONFIG is not JSON ({exc})") from None
    except can.CanInterfaceNotImplementedError:
        if _config_value("interface") is None:  # python-can's way of saying it has none
            return None
        raise SpecError(f"unknown CAN interface {_config_value('interface')!r} in python-can's "
                        f"configuration ({_config_source('interface')}; python-can knows: "
                        f"{', '.join(sorted(can.VALID_INTERFACES))})") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise SpecError(f"python-can's configuration ({_config_sources()}): "
                        f"{_one_line(exc)}") from None
    if not config.get("interface"):
        return None
    try:
        refuse_interface(config["interface"])
    except SpecError as exc:
        raise SpecError(f"{exc} (from python-can's configuration: "
                        f"{_config_source('interface')})") from None
    # only bitrate-like options travel on; python-can adds defaults we do not want to pass twice
    return {k: v for k, v in config.items() if v is not None}


ENV_KEYS = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _config_files() -> list[Path]:
    """python-can's configuration files that exist, in the order it reads them."""
    return [p for p in (Path(os.path.expanduser(f)) for f in can.util.CONFIG_FILES) if p.exists()]


def _broken_file() -> str:
    """The first of python-can's configuration files configparser cannot read."""
    for path in _config_files():
        try:
            configparser.ConfigParser().read(path)
        except configparser.Error:
            return str(path)
    return "(one of " + ", ".join(can.util.CONFIG_FILES) + ")"


def _layers() -> list[tuple[str, dict]]:
    """python-can's configuration sources, first wins: (where, its settings)."""
    layers: list[tuple[str, dict]] = [("can.rc", dict(can.rc))]
    layers.append(("the environment", {k: os.environ[v] for k, v in ENV_KEYS.items()
                                       if os.environ.get(v)}))
    try:
        layers.append(("$CAN_CONFIG", dict(json.loads(os.environ.get("CAN_CONFIG", "{}")))))
    except (ValueError, TypeError):
        layers.append(("$CAN_CONFIG", {}))
    for path in reversed(_config_files()):  # a later file replaces an earlier one's values
        parser = configparser.ConfigParser()
        try:
            parser.read(path)
        except configparser.Error:
            continue
        if parser.has_section("default"):
            layers.append((str(path), dict(parser.items("default"))))
    for _, settings in layers:
        if "bustype" in settings and not settings.get("interface"):
            settings["interface"] = settings["bustype"]
    return layers


def _config_source(key: str) -> str:
    for where, settings in _layers():
        if settings.get(key):
            return f"${ENV_KEYS[key]}" if where == "the environment" else where
    return "python-can's configuration"


def _config_value(key: str) -> str | None:
    for _, settings in _layers():
        if settings.get(key):
            return str(settings[key])
    return None


def _config_sources() -> str:
    """Every source that sets something, for an error python-can does not attribute."""
    names = []
    for where, settings in _layers():
        if where == "the environment":
            names += [f"${ENV_KEYS[k]}" for k in settings]
        elif settings:
            names.append(where)
    return ", ".join(names) or "python-can's defaults"
