"""Real SocketCAN where the host kernel has none: one command inside a Debian-kernel qemu guest.

The guest boots the kernel of Debian's ``linux-image-amd64`` under TCG (``-accel tcg -cpu max``)
with no network device (``-nic none``). It sees the host's whole file system read-only over 9p,
made writable by a tmpfs overlay whose writes vanish at power-off, so the project's code and venv
run inside at their host paths without copying. One output folder is a second, writable 9p export,
mounted at its host path. The busybox ``/init`` loads the CAN modules, brings up vcan0 and vcan1,
runs the command as root in the repository with its output on a second serial port (streamed to
the host's stdout), writes the exit status into the output folder and powers the guest off.

The image (kernel and initramfs, fetched through apt-get and cached) is bench/guest/guest_image.py.
"""

from __future__ import annotations

import errno
import os
import select
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from bench.guest.guest_image import (
    CACHE_DIR,
    JOB,
    MOUNTPOINT,
    REPO,
    STATUS,
    GuestImage,
    GuestUnavailable,
    prepare,
    say,
)
from plant_emulator import CACHE_ENV, cache_home

RUNS_DIR = CACHE_DIR / "runs"
CONSOLE = "bench-vm-console.log"  # the guest's console, kept in the output folder
QEMU = "qemu-system-x86_64"

GUEST_ENV = "BENCH_VM"  # set to "1" inside the guest
OUT_ENV = "BENCH_VM_OUT"  # the writable output folder, same path on host and guest
FORWARDED_ENV = ("CI", "PYTEST_ADDOPTS", "PY_COLORS", "NO_COLOR", "PYTHONHASHSEED")
NUMBA_CPU = {"NUMBA_CPU_NAME": "generic", "NUMBA_CPU_FEATURES": ""}

DEFAULT_TIMEOUT_S = 600.0
DEFAULT_MEM_MB = 2048
TIMEOUT_STATUS = 124  # like timeout(1)


def _can_socket() -> socket.socket:
    return socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)


def kernel_can_problem() -> str | None:
    """Why this kernel cannot open CAN sockets, or None when it can."""
    try:
        _can_socket().close()
    except (AttributeError, OSError) as exc:
        return f"the kernel has no CAN sockets (AF_CAN: {exc})"
    return None


def socketcan_problem(channel: str = "vcan0") -> str | None:
    """Why SocketCAN on ``channel`` cannot be used here, or None when it works."""
    problem = kernel_can_problem()
    if problem is not None:
        return problem
    with _can_socket() as sock:
        try:
            sock.bind((channel,))
        except OSError as exc:
            if exc.errno == errno.ENODEV:
                return f"no {channel} interface (`bench vcan up {channel}` creates it)"
            return f"cannot bind to {channel}: {exc}"
    flags = Path(f"/sys/class/net/{channel}/flags").read_text()
    if not int(flags, 16) & 1:
        return f"{channel} is down (`ip link set up {channel}`)"
    return None


def numba_cache_dir() -> Path:
    """The numba cache shared by the host pre-warm and the guest ($NUMBA_CACHE_DIR chooses it)."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or CACHE_DIR / "numba").resolve()


def numba_env() -> dict[str, str]:
    """Numba settings that make a cache compiled on the host load under qemu's ``-cpu max``."""
    cache = numba_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    return {"NUMBA_CACHE_DIR": str(cache), **NUMBA_CPU}


# ------------------------------------------------------------------------------------ running


def guest_env(out_dir: Path) -> dict[str, str]:
    """The whole environment of the command inside the guest."""
    venv_bin = REPO / ".venv" / "bin"
    host_path = os.environ.get("PYTHONPATH")
    term = os.environ.get("TERM", "dumb") if sys.stdout.isatty() else "dumb"
    env = {
        "PATH": f"{venv_bin}:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
        "HOME": "/root",
        "LANG": "C.UTF-8",
        "TERM": term,
        "COLUMNS": str(shutil.get_terminal_size().columns),
        "VIRTUAL_ENV": str(REPO / ".venv"),
        "PYTHONPATH": f"{REPO}:{host_path}" if host_path else str(REPO),
        GUEST_ENV: "1",
        OUT_ENV: str(out_dir),
        **numba_env(),
        CACHE_ENV: str(cache_home().resolve()),  # the host's C node builds (the pre-warm's)
    }
    env.update({k: os.environ[k] for k in FORWARDED_ENV if k in os.environ})
    return env


def job_script(command: Sequence[str], env: Mapping[str, str]) -> str:
    """The shell script the guest runs: cwd = the repository, exactly ``env``, then COMMAND."""
    assignments = " ".join(shlex.quote(f"{k}={v}") for k, v in env.items())
    return (
        f"cd {shlex.quote(str(REPO))} || exit 125\n"
        f"exec /usr/bin/env -i {assignments} {shlex.join(command)}\n"
    )


def _qemu_path(path: Path) -> str:
    """A path inside a qemu option list, where a comma is doubled."""
    return str(path).replace(",", ",,")


def qemu_command(image: GuestImage, out_dir: Path, mem_mb: int) -> list[str]:
    """The qemu command line: TCG, no network, console to a file, the job's output on stdout."""
    return [
        QEMU, "-accel", "tcg,thread=multi", "-cpu", "max", "-smp", str(min(2, os.cpu_count() or 1)),
        "-m", str(mem_mb), "-nodefaults", "-display", "none", "-no-reboot", "-nic", "none",
        "-kernel", str(image.kernel), "-initrd", str(image.initramfs),
        "-append", "console=ttyS0 quiet loglevel=3 panic=-1",
        "-serial", f"file:{_qemu_path(out_dir / CONSOLE)}", "-serial", "stdio",
        "-fsdev", "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap",
        "-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot",
        "-fsdev", f"local,id=out,path={_qemu_path(out_dir)},security_model=none,multidevs=remap",
        "-device", "virtio-9p-pci,fsdev=out,mount_tag=out",
    ]


def stream_until(proc: subprocess.Popen[bytes], deadline: float) -> bool:
    """Copy ``proc``'s stdout to ours live until it exits; False if ``deadline`` came first."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return False
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        sys.stdout.buffer.write(chunk)
        sys.stdout.buffer.flush()
    try:
        proc.wait(timeout=max(0.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        return False
    return True


def prewarm(commands: Sequence[str], out_dir: Path) -> int:
    """Run each pre-warm command on the host with the guest's numba settings; first failure.
    The commands see ``$BENCH_VM_OUT`` = ``out_dir``, the guest's writable folder, so they can
    leave it inputs there (`bench vcan test` leaves the offline reference of its runs)."""
    env = {**os.environ, **numba_env(), "BENCH_VM_OUT": str(out_dir)}
    for command in commands:
        say(f"pre-warming on the host: {command}")
        status = subprocess.run(shlex.split(command), cwd=REPO, env=env).returncode
        if status != 0:
            say(f"pre-warm command failed with exit status {status}: {command}")
            return status
    return 0


def _console_tail(out_dir: Path, lines: int = 15) -> str:
    console = out_dir / CONSOLE
    if not console.exists():
        return "(no console output)"
    text = console.read_text(errors="replace").replace("\r", "")
    return "\n".join(text.strip().splitlines()[-lines:])


def boot(image: GuestImage, command: Sequence[str], out_dir: Path, timeout_s: float,
         mem_mb: int) -> int:
    """Boot the guest, run ``command``, power off; its exit status (124 when it timed out)."""
    (out_dir / STATUS).unlink(missing_ok=True)
    (out_dir / MOUNTPOINT).write_text(f"{out_dir}\n")
    (out_dir / JOB).write_text(job_script(command, guest_env(out_dir)))
    say(f"booting Debian's kernel {image.release} under qemu TCG (timeout {timeout_s:g} s)")
    deadline = time.monotonic() + timeout_s
    proc = subprocess.Popen(qemu_command(image, out_dir, mem_mb), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE)
    try:
        finished = stream_until(proc, deadline)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if not finished:
        say(f"timeout: the guest was still running after {timeout_s:g} s, qemu killed "
            f"(raise --timeout if the command needs longer; console: {out_dir / CONSOLE})")
        return TIMEOUT_STATUS
    status = out_dir / STATUS
    if not status.exists():
        say(f"the guest stopped without the command's exit status (qemu exit {proc.returncode});"
            f" its console {out_dir / CONSOLE} ends:\n{_console_tail(out_dir)}")
        return 1
    return int(status.read_text().strip())


def run(command: Sequence[str], *, timeout_s: float = DEFAULT_TIMEOUT_S,
        mem_mb: int = DEFAULT_MEM_MB, out_dir: Path | None = None,
        prewarm_commands: Sequence[str] = ()) -> int:
    """Run ``command`` in a fresh guest; its exit status.

    ``out_dir`` is the writable folder (kept); without it a fresh one under .cache/guest/runs/ is
    removed afterwards, unless the guest never reported a status (kept for its console log).
    """
    image = prepare()
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        folder = out_dir.resolve()
    else:
        RUNS_DIR.mkdir(parents=True, exist_ok=True)
        folder = Path(tempfile.mkdtemp(dir=RUNS_DIR, prefix="run-"))
    status = prewarm(prewarm_commands, folder) or boot(image, command, folder, timeout_s, mem_mb)
    # a scratch folder goes, unless a guest that booted never reported (its console log stays)
    if out_dir is None and ((folder / STATUS).exists() or not (folder / CONSOLE).exists()):
        shutil.rmtree(folder)
    return status


# what callers use: the runner, the SocketCAN probes, and the image's names they need with it
__all__ = ["CONSOLE", "DEFAULT_MEM_MB", "DEFAULT_TIMEOUT_S", "GUEST_ENV", "REPO", "STATUS",
           "TIMEOUT_STATUS", "GuestImage", "GuestUnavailable", "boot", "guest_env", "job_script",
           "kernel_can_problem", "numba_cache_dir", "numba_env", "prepare", "prewarm",
           "qemu_command", "run", "say", "socketcan_problem", "stream_until"]
