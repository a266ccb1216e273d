"""The virtual SocketCAN buses of `bench vcan`: bring one up, run the vcan tests where SocketCAN is.

:func:`bring_up` creates and raises one vcan interface on this host's kernel; :func:`run_tests`
runs the tests marked `vcan` on the host when vcan0 works there, else inside the qemu guest of
`bench vm` (bench/guest/guest.py), else on the host where each is reported as skipped with the reason.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.guest import guest

# the whole vcan suite in the qemu guest, boot included: about 4-6 min on an idle host, up to
# 14 min measured on a loaded one; the limit only stops a hung guest
GUEST_TIMEOUT_S = 1200.0

VCAN_TESTS = "tests/vcan"
GUEST_SUGGESTION = ("run SocketCAN work in a qemu guest instead: bench vm -- COMMAND "
                    "(or bench vcan test)")
# The vcan suite's bench runs (tests/vcan/test_vcan_bench.py) and their offline reference,
# `bench simulate` of the same wind, controller, duration and noise seed with sensor noise on.
# The reference is computed on the host as a pre-warm command and left in the guest's folder:
# same numba cache and CPU settings, same library files and the same SIMD paths (host and
# `-cpu max` both have AVX2 and FMA, neither AVX-512), so the guest's bus run must equal it
# bit for bit, and the guest is spared a `bench simulate` process (minutes of TCG imports).
VCAN_WIND, VCAN_CONTROLLER, VCAN_NOISE_SEED, VCAN_DURATION_S = "dryden:seed=3", "kw2", 5, 2.0
REFERENCE_FILE = "vcan-reference.json"  # in $BENCH_VM_OUT: the reference's --json object


def reference_args() -> list[str]:
    """`bench` arguments of the vcan suite's offline reference."""
    return ["simulate", "--wind", VCAN_WIND, "--controller", VCAN_CONTROLLER, "--duration",
            f"{VCAN_DURATION_S:g}", "--seed", str(VCAN_NOISE_SEED), "--noise", "on", "--json"]


def host_reference() -> dict | None:
    """In the guest of `bench vcan test`: the reference's --json object the host computed before
    the boot; None elsewhere (a caller then runs `bench simulate` with :func:`reference_args`)."""
    out = os.environ.get("BENCH_VM_OUT")
    path = Path(out, REFERENCE_FILE) if out else None
    return json.loads(path.read_text()) if path is not None and path.exists() else None


def prewarm_commands() -> list[str]:
    """`bench vm --prewarm` commands (shell lines) for the vcan tests: the reference (which also
    compiles the plant, estimator and policy kernels the guest's processes load from the cache),
    written to $BENCH_VM_OUT; a short run on the virtual bus (the node kernels); and the C
    controller node's build (tests/vcan/test_vcan_c_node.py: building it under TCG would take
    minutes). stdout dropped but the reference's; stderr is kept."""
    python = shlex.quote(sys.executable)
    reference = (f"{python} -m bench {shlex.join(reference_args())} "
                 f'> "$BENCH_VM_OUT/{REFERENCE_FILE}"')
    run = (f"{python} -m bench run --interface virtual --wind dryden:seed=1 --controller kw2 "
           "--duration 1 --json >/dev/null")
    build = f"{python} -m controller.c.build >/dev/null"
    return [shlex.join(["sh", "-c", line]) for line in (reference, run, build)]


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


def pytest_command(args: Sequence[str]) -> list[str]:
    """The pytest argv of the vcan tests, with ``args`` appended."""
    # --confcutdir: only tests/vcan/conftest.py, not the numba-heavy fixtures of tests/conftest.py
    # (importing numba alone takes about a minute under qemu TCG).
    return [sys.executable, "-m", "pytest", "--confcutdir", VCAN_TESTS, "-m", "vcan", VCAN_TESTS,
            *args]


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
