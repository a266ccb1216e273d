"""The qemu guest runner (`bench vm`) and `bench vcan`: pieces on the host, then real guests."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bench.cli import main
from bench.guest import guest
from bench.guest.guest_image import module_load_order

REPO = guest.REPO


def fake_module(path: Path, depends: str) -> Path:
    """A file whose bytes carry a .modinfo ``depends=`` field, as a .ko does."""
    path.write_bytes(b"\x7fELF\x00license=GPL\x00depends=" + depends.encode() + b"\x00name=x\x00")
    return path


def test_module_load_order_puts_dependencies_first(tmp_path: Path) -> None:
    modules = {
        "vcan": fake_module(tmp_path / "vcan.ko", "can-dev"),
        "can_dev": fake_module(tmp_path / "can-dev.ko", ""),
        "can_raw": fake_module(tmp_path / "can-raw.ko", "can"),
        "can": fake_module(tmp_path / "can.ko", ""),
        "9p": fake_module(tmp_path / "9p.ko", "9pnet,fscache,netfs"),
        "9pnet": fake_module(tmp_path / "9pnet.ko", ""),
        "fscache": fake_module(tmp_path / "fscache.ko", "netfs"),
        "netfs": fake_module(tmp_path / "netfs.ko", ""),
    }
    order = module_load_order(modules, ["9p", "can_raw", "vcan"])
    assert order == ["9pnet", "netfs", "fscache", "9p", "can", "can_raw", "can_dev", "vcan"]


def test_module_load_order_names_a_missing_module(tmp_path: Path) -> None:
    modules = {"vcan": fake_module(tmp_path / "vcan.ko", "can-dev")}
    with pytest.raises(guest.GuestUnavailable, match="no module can_dev"):
        module_load_order(modules, ["vcan"])


def test_job_script_runs_the_command_in_the_repo_with_exactly_its_env(tmp_path: Path) -> None:
    args = ["a b", "it's", "$HOME", ""]
    command = [sys.executable, "-c", "import os, sys; print(os.getcwd(), sys.argv[1:], "
               "sorted(os.environ.keys() - {'LC_CTYPE'}))", *args]
    job = tmp_path / "job.sh"
    job.write_text(guest.job_script(command, {"ONLY": "this one", "EMPTY": ""}))
    out = subprocess.run(["sh", str(job)], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"{REPO} {args} ['EMPTY', 'ONLY']"


def test_stream_until_copies_output_and_sees_the_exit(capfd: pytest.CaptureFixture[str]) -> None:
    proc = subprocess.Popen(["printf", "one\\ntwo"], stdout=subprocess.PIPE)
    assert guest.stream_until(proc, time.monotonic() + 10.0)
    assert capfd.readouterr().out == "one\ntwo"


def test_stream_until_gives_up_at_the_deadline() -> None:
    proc = subprocess.Popen(["sleep", "30"], stdout=subprocess.PIPE)
    start = time.monotonic()
    try:
        assert not guest.stream_until(proc, start + 0.5)
        assert time.monotonic() - start < 5.0
    finally:
        proc.kill()
        proc.wait()


def test_vm_without_a_command_is_a_one_line_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vm", "--timeout", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "after --" in err


def test_socketcan_problem_names_what_is_missing() -> None:
    problem = guest.socketcan_problem("vcan-none9")
    assert problem is not None
    if guest.kernel_can_problem() is None:
        assert "no vcan-none9 interface" in problem
    else:
        assert "AF_CAN" in problem


@pytest.mark.skipif(guest.kernel_can_problem() is None, reason="this kernel has CAN")
def test_vcan_up_on_a_kernel_without_can_says_so_in_one_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vcan", "up"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no CAN" in err and "bench vm" in err


# --------------------------------------------------------------------- real guests (qemu TCG)


@pytest.fixture(scope="module")
def guest_image() -> guest.GuestImage:
    """The cached guest, fetched on first use; skipped with the reason where it cannot be had."""
    try:
        return guest.prepare()
    except guest.GuestUnavailable as exc:
        pytest.skip(f"no qemu guest here: {exc}")


def bench_vm(*args: str) -> subprocess.CompletedProcess[str]:
    """``python -m bench vm ARGS`` from the repository, output captured."""
    full_env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "bench", "vm", *args], check=False, cwd=REPO,
                          env=full_env, capture_output=True, text=True, stdin=subprocess.DEVNULL)


@pytest.mark.slow
def test_guest_runs_the_command_as_root_in_the_repo_and_keeps_only_its_output(
        guest_image: guest.GuestImage, tmp_path: Path) -> None:
    """One boot: the guest's devices and modules, root in the repository with the venv first on
    PATH, writes kept only in the output folder, the command's exit status passed on. (That the
    guest loads the kernels the host's pre-warm compiled is checked by the vcan suite on the
    real node processes: their reports' jit_cache_misses are 0, tests/vcan/test_vcan_bench.py.
    A Python command here would add its imports under TCG, about a minute, to the host suite.)"""
    stray = REPO / ".cache" / "guest" / "written-in-guest"
    script = f"""
        echo "net: $(ls /sys/class/net | tr '\\n' ' ')"
        echo "modules: $(cut -d' ' -f1 /proc/modules | sort | tr '\\n' ' ')"
        echo "where: $(id -u) $PWD $(command -v python)"
        echo kept > "$BENCH_VM_OUT/from-guest"
        touch {shlex.quote(str(stray))}
        exit 3
    """
    result = bench_vm("--out", str(tmp_path), "--timeout", "400", "--",
                      "sh", "-c", textwrap.dedent(script))
    assert result.returncode == 3, result.stderr
    lines = dict(line.split(": ", 1) for line in result.stdout.splitlines() if ": " in line)
    assert lines["net"].split() == ["lo", "vcan0", "vcan1"]  # no network device
    assert {"can_raw", "can_bcm", "vcan", "vxcan"} <= set(lines["modules"].split())
    assert lines["where"] == f"0 {REPO} {REPO / '.venv' / 'bin' / 'python'}"
    assert (tmp_path / "from-guest").read_text() == "kept\n"
    assert not stray.exists(), "a write outside the output folder reached the host"


@pytest.mark.slow
def test_hung_guest_is_killed_at_its_timeout(guest_image: guest.GuestImage,
                                             tmp_path: Path) -> None:
    timeout_s = 10.0
    start = time.monotonic()
    result = bench_vm("--out", str(tmp_path), "--timeout", str(timeout_s), "--",
                      "sleep", "600")
    elapsed = time.monotonic() - start
    assert result.returncode == guest.TIMEOUT_STATUS
    assert f"still running after {timeout_s:g} s, qemu killed" in result.stderr
    assert timeout_s <= elapsed < timeout_s + 10.0
    assert not (tmp_path / guest.STATUS).exists()
