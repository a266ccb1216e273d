"""The bus is opened and closed once in this process before any node starts (:func:`probe_bus`).

A bus that cannot be opened (a kernel without CAN, a missing vcan interface, an adapter that is
not plugged in or whose driver is missing) is bad input: one line naming the bus and the reason,
exit status 2, and no node process is ever started. Without the probe each node process failed on
its own, with a traceback apiece, and the supervisor's last line said only that a process had not
started.
"""

from __future__ import annotations

import errno
import logging
from contextlib import contextmanager

import can

from dbc.bus import BusConfig
from dbc.errors import SpecError

GUEST_HINT = "no kernel CAN here; try `bench vm -- ...`"


@contextmanager
def _quiet_python_can():
    """python-can logs a warning per missing driver when it loads an interface module (the
    serial module for slcan, PCANBasic, canlib): the probe's one line says what went wrong."""
    logger = logging.getLogger("can")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def _hint(bus: BusConfig) -> str:
    if bus.source == "arguments":
        return "leave --interface out"
    if bus.source == "python-can config":
        return "fix or unset python-can's configuration (CAN_INTERFACE, CAN_CHANNEL, ~/.canrc)"
    return "pass --interface virtual"


def bus_problem(bus: BusConfig, exc: BaseException) -> str:
    """The one line for a bus that did not open."""
    code = getattr(exc, "errno", None)
    if code == errno.EAFNOSUPPORT:
        why = f"address family not supported ({GUEST_HINT} or {_hint(bus)})"
    elif code == errno.ENODEV and bus.interface == "socketcan":
        why = (f"no such network interface {bus.channel} (create it: sudo bench vcan up "
               f"{bus.channel}; or {_hint(bus)})")
    else:
        text = (getattr(exc, "strerror", None) or str(exc) or type(exc).__name__).strip()
        text = f"{text[:1].lower()}{text[1:]}".rstrip(".")
        if isinstance(exc, (ImportError, NameError)):  # kvaser without canlib: a NameError
            text = f"the {bus.interface} driver is not available ({text})"
        why = f"{text} ({_hint(bus)})"
    return f"cannot open CAN bus {bus.describe()}: {why}"


def probe_bus(bus: BusConfig) -> None:
    """Open ``bus`` once in this process and close it again; SpecError (one line) if it does
    not open. python-can's `virtual` interface always opens."""
    try:
        with _quiet_python_can():
            handle = can.Bus(interface=bus.interface, channel=bus.channel, **bus.kwargs)
    except Exception as exc:  # noqa: BLE001 - drivers raise anything (OSError, CanError, NameError)
        raise SpecError(bus_problem(bus, exc)) from None
    try:
        handle.shutdown()
    except Exception:  # noqa: BLE001 - it opened: that is what the probe asked
        pass
