"""The virtual SocketCAN buses of `bench vcan`: bring one up, run the vcan tests where SocketCAN is.

:func:`bring_up` creates and raises one vcan interface on this host's kernel; :func:`run_tests`
runs the tests marked `vcan` on the host when vcan0 works there, else inside the qemu guest of
`bench vm` (bench/guest.py), else on the host where each is reported as skipped with the reason.
Those tests are the socketcan half of the shared bus suite (tests/bus/, every test that takes the
``bus`` fixture) and the kernel-only suite (tests/vcan/); :func:`require_channel` is how each of
them finds out whether it can run (docs/testing-without-kernel-can.md).
"""

from __future__ import annotations

import functools
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence

from bench import guest

# The socketcan half of the shared bus suite, then the kernel-only suite, in this order: pytest
# runs them as listed.
VCAN_TESTS = ("tests/bus", "tests/vcan")
# conftest.py files above this folder are not loaded: tests/conftest.py's numba-heavy fixtures
# stay out (tests/bus/conftest.py and tests/vcan/conftest.py are loaded, neither is above it).
CONFCUTDIR = "tests/bus"
# The guest's whole run, boot included: a limit, not a budget (bench vm's default, 600 s, was
# exceeded with the host's cores busy, and a killed guest reports no test at all).
GUEST_TIMEOUT_S = 1200.0
GUEST_SUGGESTION = ("run SocketCAN work in a qemu guest instead: bench vm -- COMMAND "
                    "(or bench vcan test)")
# The numba kernels the vcan tests' `bench simulate` and `bench run` processes load (plant,
# estimator, policies): compiled on the host with the guest's numba settings first, so the guest
# loads them from the cache instead of compiling them under TCG. stdout is dropped (one metrics
# object each), stderr is kept.
PREWARM_RUNS = (
    "simulate --wind dryden:seed=1 --controller kw2 --duration 1 --json",
    "run --interface virtual --wind dryden:seed=1 --controller kw2 --duration 1 --json",
)


def prewarm_commands() -> list[str]:
    """`bench vm --prewarm` commands (shell lines) for the vcan tests."""
    python = shlex.quote(sys.executable)
    return [shlex.join(["sh", "-c", f"{python} -m bench {args} >/dev/null"])
            for args in PREWARM_RUNS]


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def bring_up(channel: str) -> str | None:
    """Create ``channel`` if absent and set it up; the error line, or None."""
    if not os.path.exists(f"/sys/class/net/{channel}"):
        subprocess.run(["modprobe", "vcan"], capture_output=True)  # may be built in
        added = _ip("link", "add", "dev", channel, "type", "vcan")
        if added.returncode != 0:
            return f"cannot create {channel} ({added.stderr.strip()}); {GUEST_SUGGESTION}"
    raised = _ip("link", "set", "up", channel)
    if raised.returncode != 0:
        return f"cannot bring {channel} up: {raised.stderr.strip()}"
    return None


@functools.cache
def _channel_problem(channel: str) -> str | None:
    return guest.socketcan_problem(channel)


def require_channel(channel: str) -> None:
    """In a `vcan` test: skip (on a host) or fail (inside the guest, which always has vcan0 and
    vcan1) unless SocketCAN works on ``channel``. No vcan test is ever skipped silently."""
    import pytest  # only tests call this

    problem = _channel_problem(channel)
    if problem is None:
        return
    if os.environ.get(guest.GUEST_ENV) == "1":
        pytest.fail(f"the bench vm guest must have {channel}, but: {problem}")
    pytest.skip(f"needs SocketCAN: {problem}; `bench vcan test` runs these inside a qemu guest")


def pytest_command(args: Sequence[str]) -> list[str]:
    """The pytest argv of the vcan tests, with ``args`` appended."""
    # --confcutdir: not the numba-heavy fixtures of tests/conftest.py, which no vcan test uses.
    # (The shared suite's socketcan half imports numba itself, once, for its thread nodes.)
    return [sys.executable, "-m", "pytest", "--confcutdir", CONFCUTDIR, "-m", "vcan",
            *VCAN_TESTS, *args]


def run_tests(extra: Sequence[str]) -> int:
    """pytest's exit status, wherever the tests could run (a line on stderr when not the host)."""
    problem = guest.socketcan_problem("vcan0")
    if problem is None:
        return subprocess.run(pytest_command(extra), cwd=guest.REPO).returncode
    sys.stderr.write(f"bench vcan: host SocketCAN unusable ({problem}); using the qemu guest\n")
    try:
        return guest.run(pytest_command(extra), timeout_s=GUEST_TIMEOUT_S,
                         prewarm_commands=prewarm_commands())
    except guest.GuestUnavailable as exc:
        sys.stderr.write(f"bench vcan: no guest either ({exc}); the vcan tests will skip\n")
        return subprocess.run(pytest_command(extra), cwd=guest.REPO).returncode
