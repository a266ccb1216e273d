"""The qemu guest's image for `bench vm`: Debian's kernel and a busybox initramfs, fetched
through apt-get (qemu-system-x86, busybox-static, cpio, and the kernel package via
``apt-get download``) and cached under ``.cache/guest/`` in the repository. bench/guest/guest.py boots it.
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CACHE_DIR = REPO / ".cache" / "guest"
KERNEL_DIR = CACHE_DIR / "kernel"

APT_PACKAGES = ("qemu-system-x86", "busybox-static", "cpio")
KERNEL_METAPACKAGE = "linux-image-amd64"
BUSYBOX = Path("/bin/busybox")

# What the guest needs; their dependencies are read from each module's modinfo and loaded first
# (the .deb ships no modules.dep, so modprobe cannot resolve them).
GUEST_MODULES = (
    "virtio_pci", "9pnet_virtio", "9p", "overlay",
    "can_raw", "can_bcm", "can_isotp", "vcan", "vxcan",
)
VCAN_CHANNELS = ("vcan0", "vcan1")

# Files of the output folder that the guest's /init reads and writes.
JOB = "bench-vm-job.sh"
STATUS = "bench-vm-status"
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
