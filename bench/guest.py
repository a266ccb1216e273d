"""Real SocketCAN where the host kernel has none: one command inside a Debian-kernel qemu guest.

The guest boots the kernel of Debian's ``linux-image-amd64`` under TCG (``-accel tcg -cpu max``)
with no network device (``-nic none``). It sees the host's whole file system read-only over 9p,
made writable by a tmpfs overlay whose writes vanish at power-off, so the project's code and venv
run inside at their host paths without copying. One output folder is a second, writable 9p export,
mounted at its host path. The busybox ``/init`` loads the CAN modules, brings up vcan0 and vcan1,
runs the command as root in the repository with its output on a second serial port (streamed to
the host's stdout), writes the exit status into the output folder and powers the guest off.

Everything comes through apt-get (qemu-system-x86, busybox-static, cpio, and the kernel package
via ``apt-get download``) and is cached under ``.cache/guest/`` in the repository.
"""

from __future__ import annotations

import errno
import hashlib
import os
import platform
import re
import select
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CACHE_DIR = REPO / ".cache" / "guest"
KERNEL_DIR = CACHE_DIR / "kernel"
RUNS_DIR = CACHE_DIR / "runs"

APT_PACKAGES = ("qemu-system-x86", "busybox-static", "cpio")
KERNEL_METAPACKAGE = "linux-image-amd64"
QEMU = "qemu-system-x86_64"
BUSYBOX = Path("/bin/busybox")

# What the guest needs; their dependencies are read from each module's modinfo and loaded first
# (the .deb ships no modules.dep, so modprobe cannot resolve them).
GUEST_MODULES = (
    "virtio_pci", "9pnet_virtio", "9p", "overlay",
    "can_raw", "can_bcm", "can_isotp", "vcan", "vxcan",
)
VCAN_CHANNELS = ("vcan0", "vcan1")

GUEST_ENV = "BENCH_VM"  # set to "1" inside the guest
OUT_ENV = "BENCH_VM_OUT"  # the writable output folder, same path on host and guest
FORWARDED_ENV = ("CI", "PYTEST_ADDOPTS", "PY_COLORS", "NO_COLOR", "PYTHONHASHSEED")
NUMBA_CPU = {"NUMBA_CPU_NAME": "generic", "NUMBA_CPU_FEATURES": ""}

DEFAULT_TIMEOUT_S = 600.0
DEFAULT_MEM_MB = 2048
TIMEOUT_STATUS = 124  # like timeout(1)

# Files the runner keeps in the output folder.
JOB = "bench-vm-job.sh"
STATUS = "bench-vm-status"
CONSOLE = "bench-vm-console.log"
MOUNTPOINT = "bench-vm-mountpoint"

INIT = r"""#!/bin/busybox sh
# /init of the bench guest: host root over 9p (+ tmpfs overlay), CAN modules, vcan0/vcan1, the job.
/bin/busybox --install -s /bin
export PATH=/bin
say() { echo "bench-vm guest: $*"; }
die() { say "$*"; sync; poweroff -f; }
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
for m in $(cat /modules/order); do insmod "/modules/$m.ko" || die "insmod $m failed"; done
P9=trans=virtio,version=9p2000.L,msize=512000
mount -t 9p -o "$P9,ro,cache=loose" hostroot /lower || die "cannot mount the host root over 9p"
mount -t 9p -o "$P9" out /out || die "cannot mount the output folder over 9p"
mount -t tmpfs -o mode=0755 upper /upper && mkdir /upper/data /upper/work
mount -t overlay -o lowerdir=/lower,upperdir=/upper/data,workdir=/upper/work overlay /root \
    || die "cannot mount the overlay"
mount -t proc proc /root/proc
mount -t sysfs sysfs /root/sys
mount -t devtmpfs devtmpfs /root/dev
mkdir -p /root/dev/pts /root/dev/shm
mount -t devpts devpts /root/dev/pts
mount -t tmpfs -o mode=1777 shm /root/dev/shm
read -r OUT < /out/MOUNTPOINT
mkdir -p "/root$OUT" && mount --bind /out "/root$OUT" || die "cannot bind the output folder"
ip link set lo up
for c in CHANNELS; do
    ip link add dev "$c" type vcan && ip link set "$c" up || die "cannot create $c"
done
stty -F /dev/ttyS1 raw -echo
say "ready after $(cut -d' ' -f1 /proc/uptime) s"
chroot /root /bin/sh "$OUT/JOB" </dev/null >/dev/ttyS1 2>&1
echo $? > /out/STATUS
say "job done after $(cut -d' ' -f1 /proc/uptime) s"
sync
poweroff -f
""".replace("MOUNTPOINT", MOUNTPOINT).replace("JOB", JOB).replace("STATUS", STATUS).replace(
    "CHANNELS", " ".join(VCAN_CHANNELS)
)
INITRAMFS_DIRS = ("proc", "sys", "dev", "lower", "upper", "out", "root")


class GuestUnavailable(RuntimeError):
    """The guest cannot be had on this machine; the message says why and what to do."""


@dataclass(frozen=True)
class GuestImage:
    """A bootable guest: Debian's kernel and our initramfs."""

    release: str
    kernel: Path
    initramfs: Path


def say(message: str) -> None:
    """One progress line on stderr (stdout carries only the command's output)."""
    sys.stderr.write(f"bench vm: {message}\n")
    sys.stderr.flush()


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


# ----------------------------------------------------------------------------------- fetching


def _run_quiet(argv: Sequence[str], cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run a tool, capturing its output for the error message."""
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL)


def _apt_get(args: Sequence[str], cwd: Path | None = None) -> None:
    """``apt-get ARGS``, retried once after ``apt-get update`` (a fresh machine has no lists)."""
    if shutil.which("apt-get") is None:
        raise GuestUnavailable("the guest needs apt-get (a Debian or Ubuntu host)")
    argv = ["apt-get", "-q", *args]
    result = _run_quiet(argv, cwd)
    if result.returncode != 0 and os.geteuid() == 0:
        _run_quiet(["apt-get", "-q", "update"])
        result = _run_quiet(argv, cwd)
    if result.returncode != 0:
        tail = " / ".join(result.stderr.strip().splitlines()[-2:])
        raise GuestUnavailable(f"`{shlex.join(argv)}` failed: {tail}")


def _installed(package: str) -> bool:
    result = _run_quiet(["dpkg-query", "-W", "-f", "${Status}", package])
    return result.returncode == 0 and result.stdout.endswith(" installed")


def ensure_packages() -> None:
    """Install qemu-system-x86, busybox-static and cpio through apt-get if missing."""
    if platform.machine() != "x86_64":
        raise GuestUnavailable(
            f"the guest runs the host's x86_64 venv, and this is {platform.machine()}")
    if shutil.which("dpkg-query") is None:
        raise GuestUnavailable("the guest needs a Debian or Ubuntu host (dpkg, apt-get)")
    missing = [p for p in APT_PACKAGES if not _installed(p)]
    if not missing:
        return
    if os.geteuid() != 0:
        raise GuestUnavailable(f"run as root, or first: apt-get install {' '.join(missing)}")
    say(f"installing {' '.join(missing)} through apt-get")
    _apt_get(["install", "-y", "--no-install-recommends", *missing])


def _apt_download(package: str, into: Path) -> Path:
    """``apt-get download PACKAGE`` into ``into``; the path of the .deb."""
    _apt_get(["download", package], cwd=into)
    debs = sorted(into.glob(f"{package}_*.deb"))
    if not debs:
        raise GuestUnavailable(f"apt-get download {package} left no .deb in {into}")
    return debs[-1]


def _deb_depends(deb: Path) -> str:
    """The first package a .deb depends on (the metapackage's kernel)."""
    result = _run_quiet(["dpkg-deb", "-f", str(deb), "Depends"])
    if result.returncode != 0 or not result.stdout.strip():
        raise GuestUnavailable(f"cannot read the dependency of {deb.name}")
    return result.stdout.split()[0].rstrip(",")


def _modinfo_depends(ko: Path) -> list[str]:
    """The ``depends=`` field of a kernel module's .modinfo, as module names."""
    match = re.search(rb"(?:^|\x00)depends=([^\x00]*)", ko.read_bytes())
    if match is None:
        return []
    return [name.replace("-", "_") for name in match.group(1).decode().split(",") if name]


def module_load_order(modules: Mapping[str, Path], roots: Iterable[str]) -> list[str]:
    """The modules ``roots`` need, each after its dependencies (names use underscores)."""
    order: list[str] = []

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if name in order:
            return
        if name in chain:
            raise GuestUnavailable(f"kernel modules depend on each other in a cycle: {chain}")
        if name not in modules:
            raise GuestUnavailable(f"the kernel package has no module {name}")
        for dep in _modinfo_depends(modules[name]):
            visit(dep, (*chain, name))
        order.append(name)

    for root in roots:
        visit(root, ())
    return order


def _kernel_modules(tree: Path) -> dict[str, Path]:
    """Every ``.ko`` under an unpacked kernel package, by module name."""
    return {ko.stem.replace("-", "_"): ko for ko in tree.glob("lib/modules/*/kernel/**/*.ko")}


def _unpack_kernel(deb: Path, scratch: Path) -> None:
    """Keep only vmlinuz and the modules the guest loads (in order) from a kernel .deb."""
    tree = scratch / "tree"
    result = _run_quiet(["dpkg", "-x", str(deb), str(tree)])
    if result.returncode != 0:
        raise GuestUnavailable(f"dpkg -x {deb.name} failed: {result.stderr.strip()}")
    kernels = sorted(tree.glob("boot/vmlinuz-*"))
    if not kernels:
        raise GuestUnavailable(f"{deb.name} has no boot/vmlinuz-*")
    modules = _kernel_modules(tree)
    order = module_load_order(modules, GUEST_MODULES)
    staged = scratch / "kernel"
    (staged / "modules").mkdir(parents=True)
    shutil.copy2(kernels[-1], staged / "vmlinuz")
    for name in order:
        shutil.copy2(modules[name], staged / "modules" / f"{name}.ko")
    (staged / "modules" / "order").write_text("\n".join(order) + "\n")
    (staged / "release").write_text(kernels[-1].name.removeprefix("vmlinuz-") + "\n")
    shutil.rmtree(KERNEL_DIR, ignore_errors=True)
    staged.rename(KERNEL_DIR)


def ensure_kernel() -> str:
    """Debian's current kernel, unpacked into the cache once; its release."""
    release = KERNEL_DIR / "release"
    if not release.exists():
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=CACHE_DIR, prefix="fetch-") as tmp:
            scratch = Path(tmp)
            os.chmod(scratch, 0o755)  # apt-get download drops to the _apt user
            meta = _apt_download(KERNEL_METAPACKAGE, scratch)
            package = _deb_depends(meta)
            say(f"downloading {package} through apt-get download (once, into {KERNEL_DIR})")
            deb = _apt_download(package, scratch)
            say(f"unpacking {deb.name} with dpkg -x")
            _unpack_kernel(deb, scratch)
    return release.read_text().strip()


def _cpio(tree: Path, archive: Path) -> None:
    """Pack ``tree`` as a newc cpio archive (root-owned), the initramfs format."""
    names = sorted(str(p.relative_to(tree)) for p in tree.rglob("*"))
    with archive.open("wb") as out:
        result = subprocess.run(
            ["cpio", "--quiet", "-o", "-H", "newc", "-R", "0:0", "--null"],
            input="\0".join(names).encode(), cwd=tree, stdout=out, stderr=subprocess.PIPE,
        )
    if result.returncode != 0:
        raise GuestUnavailable(f"cpio failed: {result.stderr.decode().strip()}")


def ensure_initramfs(release: str) -> Path:
    """The initramfs (busybox-static /init plus the modules), rebuilt when its inputs change."""
    order = (KERNEL_DIR / "modules" / "order").read_text()
    digest = hashlib.sha256(f"{INIT}\0{order}\0{release}".encode()).hexdigest()[:12]
    archive = CACHE_DIR / f"initramfs-{digest}.cpio"
    if archive.exists():
        return archive
    say("building the initramfs")
    for stale in CACHE_DIR.glob("initramfs-*.cpio"):
        stale.unlink()
    with tempfile.TemporaryDirectory(dir=CACHE_DIR, prefix="initramfs-") as tmp:
        tree = Path(tmp)
        for name in INITRAMFS_DIRS:
            (tree / name).mkdir()
        (tree / "bin").mkdir()
        shutil.copy2(BUSYBOX, tree / "bin" / "busybox")
        shutil.copytree(KERNEL_DIR / "modules", tree / "modules")
        (tree / "init").write_text(INIT)
        (tree / "init").chmod(0o755)
        _cpio(tree, archive.with_suffix(".part"))
    archive.with_suffix(".part").rename(archive)
    return archive


def prepare() -> GuestImage:
    """Everything the guest needs, fetched and cached on first use."""
    ensure_packages()
    release = ensure_kernel()
    return GuestImage(release, KERNEL_DIR / "vmlinuz", ensure_initramfs(release))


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


def prewarm(commands: Sequence[str]) -> int:
    """Run each pre-warm command on the host with the guest's numba settings; first failure."""
    env = {**os.environ, **numba_env()}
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
    status = prewarm(prewarm_commands)
    if status != 0:
        return status
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        return boot(image, command, out_dir.resolve(), timeout_s, mem_mb)
    RUNS_DIR.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(dir=RUNS_DIR, prefix="run-"))
    status = boot(image, command, scratch, timeout_s, mem_mb)
    if (scratch / STATUS).exists():
        shutil.rmtree(scratch)
    return status
