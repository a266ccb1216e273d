"""The argparse types of the verbs' options (numbers, seeds; the options themselves are in
bench/commands/options.py), and the one rule for what a verb writes (:func:`check_outputs`,
:func:`writing`)."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import sys
from collections.abc import Iterable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

from bench.commands.output_lock import locked
from dbc.errors import SpecError, output_problem
from plant_emulator.params import PlantParams, check_duration, check_seed


def positive_number(unit: str, most: float | None = None):
    """An argparse type: a finite number > 0 of ``unit`` (e.g. "s", "simulated hours"), at most
    ``most`` if given."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number ({unit})") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0 {unit}, got {text}")
        if most is not None and value > most:
            raise argparse.ArgumentTypeError(f"must be at most {most:g} {unit}, got {text}")
        return value

    return parse


positive_seconds = positive_number("s")
# a wall-clock wait (--lockstep-timeout, --wait, --timeout): at most a day, far below what the
# clocks and timers beneath take (threading.TIMEOUT_MAX, time_t), so it never overflows there
WAIT_MAX_S = 86_400.0
wait_seconds = positive_number("s", most=WAIT_MAX_S)


def simulated_minutes(text: str) -> float:
    """An argparse type: simulated minutes, a finite number > 0 whose run fits in memory
    (plant_emulator.params.check_duration), named in minutes (1e308 minutes is no inf seconds)."""
    value = positive_number("simulated minutes")(text)
    try:
        check_duration(value, "a run of", unit="min")
    except SpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def seed_number(text: str) -> int:
    """An argparse type: a seed, an integer 0 .. 2**32 - 1 (plant_emulator.params.check_seed)."""
    try:
        return check_seed(text, "seed")
    except SpecError as exc:  # argparse's line names the option: "argument --seed: must be ..."
        raise argparse.ArgumentTypeError(str(exc).removeprefix("seed ")) from None


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (--processes, counts)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def after_dashes(argv: list[str]) -> list[str]:
    """An argparse REMAINDER without the ``--`` that separates it from the verb's options."""
    return argv[1:] if argv[:1] == ["--"] else argv


def plant_from_args(args: argparse.Namespace) -> PlantParams:
    return PlantParams.from_knobs(args.plant, noise=args.noise == "on")


def print_metrics(metrics: dict, as_json: bool, keys: tuple[str, ...] | None = None) -> None:
    """The --json object, or an aligned human-readable table."""
    if as_json:
        sys.stdout.write(json.dumps(metrics, default=float) + "\n")
        return
    for key in keys or tuple(metrics):
        value = metrics[key]
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"  {key:<22} {text}")


# ---- what a verb writes: one rule for every verb -------------------------------------------------

PLOT_SUFFIXES = (".png", ".svg", ".pdf")


@dataclass(frozen=True)
class Output:
    """A path a verb writes: ``kind`` "file" (with the ``suffixes`` it may end in, if any) or
    "dir" (with the names of the files it ``writes`` into it)."""

    option: str                     # "--plot", "--out", ...: how the messages name it
    path: str | Path
    kind: str = "file"
    suffixes: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()


def spec_files(*specs: str | None) -> list[str]:
    """The files a wind or controller spec reads (``file:PATH.csv``, ``rbf:PATH.json``,
    ``kw2:twin=PATH.json``, ``c:rbf:PATH.json``, ``ddpg:PATH.json``)."""
    files = []
    for spec in specs:
        for prefix in ("file:", "rbf:", "kw2:twin=", "c:rbf:", "ddpg:"):
            if spec and spec.startswith(prefix) and len(spec) > len(prefix):
                files.append(spec[len(prefix):])
    return files


def _problem(exc: OSError) -> str:
    return (exc.strerror or str(exc)).lower()


def _resolved(shown: str, path: str | Path) -> Path:
    """``path`` resolved (symlinks and ``..`` followed); SpecError naming ``shown`` when the
    system refuses the name (a component over 255 bytes: "file name too long")."""
    try:
        return Path(path).resolve()
    except OSError as exc:
        raise SpecError(f"{shown}: {_problem(exc)}") from None


def _check_one(out: Output) -> None:
    try:
        _check_path(out)
    except OSError as exc:  # a name the system refuses (too long, a loop of links): one line
        raise SpecError(f"{out.option} {out.path}: {_problem(exc)}") from None


def _check_path(out: Output) -> None:
    path = Path(out.path)
    if path.is_symlink() and not path.exists():  # written through, it fails late or elsewhere
        raise SpecError(f"{out.option} {out.path}: a symbolic link to {os.readlink(path)}, which "
                        "does not exist")
    if out.kind == "file" and out.suffixes and path.suffix.lower() not in out.suffixes:
        ext = f"unknown extension '{path.suffix}'" if path.suffix else "no extension"
        raise SpecError(f"{out.option} {out.path}: {ext} (use {' or '.join(out.suffixes)})")
    problem = output_problem(path, out.kind)  # the one writability rule (dbc/errors.py)
    if problem:
        raise SpecError(f"{out.option} {out.path}: {problem}")


def check_outputs(outputs: Iterable[Output], inputs: Iterable[str | Path] = ()) -> None:
    """The one rule for what a verb writes, checked before any work; creates nothing.

    Every output must be writable: a file output not a directory, ending in one of its
    ``suffixes``, in a folder that exists or can be created (the nearest existing ancestor is a
    directory this process can create files in: a probe file is created and removed); a folder
    output not an existing file. No output may be an input or another output: paths are compared
    resolved (symlinks and ``..`` followed), and a folder output's files (``writes``) count too.
    SpecError (one line, naming the option) otherwise.
    """
    outputs = [o for o in outputs if o.path not in (None, "")]
    given = [(str(p), _resolved(str(p), p)) for p in inputs if p not in (None, "")]
    seen: dict[Path, str] = {}
    for out in outputs:
        base = _resolved(f"{out.option} {out.path}", out.path)
        written = [base] + [base / name for name in out.writes]
        for shown, resolved in given:
            if resolved in written:
                what = (f" (it writes {resolved.name} there)" if resolved != base else
                        "" if shown == str(out.path) else f" ({shown})")
                raise SpecError(f"{out.option} {out.path}: is also an input{what}; refusing to "
                                "overwrite it")
        for path in written:
            if path in seen:
                raise SpecError(f"{out.option} {out.path}: the same path as {seen[path]}")
        seen.update({path: f"{out.option} {out.path}" for path in written})
    for out in outputs:
        _check_one(out)


def _remove(path: Path) -> None:
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    except OSError:
        pass


@contextmanager
def writing(outputs: Iterable[Output], inputs: Iterable[str | Path] = ()) -> Iterator[None]:
    """:func:`check_outputs`, then the verb's work, holding each output's lock
    (:func:`bench.commands.output_lock.locked`: a second process writing it is refused); if that
    work ends in a SpecError (exit status 2), whatever did not exist before is removed again (the
    outermost missing folder of each output, or the output itself): bad input leaves nothing
    behind. Interrupts keep what was written (partial results, finished logs)."""
    outputs = [o for o in outputs if o.path not in (None, "")]
    check_outputs(outputs, inputs)
    with ExitStack() as locks:
        for out in outputs:  # one writer per output (another process: one line, exit 2)
            locks.enter_context(locked(out.option, out.path))
        fresh = []
        for out in outputs:
            path = Path(os.path.abspath(out.path))
            top = None
            while not os.path.lexists(path) and path != path.parent:
                top, path = path, path.parent
            if top is not None:
                fresh.append(top)
        try:
            yield
        except SpecError:
            for path in fresh:
                _remove(path)
            raise


# ---- settings named in errors: the flag that sets each -----------------------------------------

# Lower layers name a setting in their errors by its field, in backquotes ("`window_s` must be
# >= 10 s"); the one-line error of a verb names the flag the user typed instead.
FLAGS = {"iterations": "--iterations", "chains": "--chains", "step": "--step", "q": "--q",
         "window_s": "--window", "max_windows": "--max-windows", "plant": "--plant",
         "twin": "--twin", "out": "--out", "report": "--report", "init": "--init",
         "allow_evaluation_winds": "--allow-evaluation-winds", "policy": "--policy",
         "nodes": "--nodes", "interface": "--interface", "channel": "--channel",
         "address": "--ray-address", "gusts": "--gusts", "theta": "--theta", "seed": "--seed",
         "rounds": "--rounds", "round_s": "--round-minutes", "heldout_s": "--heldout-duration",
         "heldout_wind": "--heldout-wind", "heldout_winds": "--heldout-wind",
         "episodes": "--episodes", "episode_s": "--episode-seconds", "tau": "--tau",
         "noise_min": "--noise-min", "n_steps": "--n-steps", "cut_in_rad_s": "--cut-in",
         "cut_full_rad_s": "--cut-full", "count_ke": "--count-ke", "reward": "--reward",
         "inputs": "--inputs",
         "accept_unidentified_twin": "--accept-unidentified-twin"}


def with_flags(message: str) -> str:
    """``message`` with each backquoted field of :data:`FLAGS` written as its flag."""
    return re.sub(r"`(\w+)`", lambda m: FLAGS.get(m.group(1), m.group(0)), message)


# ---- SIGTERM is Ctrl-C: the same clean stop, exit status 143 -------------------------------------

EXIT_INTERRUPTED = 130   # SIGINT (Ctrl-C)
EXIT_TERMINATED = 143    # SIGTERM (what `timeout` and CI runners send): 128 + 15

_interrupt = {"status": EXIT_INTERRUPTED, "pid": None, "stopping": False}


def _on_signal(signum, frame) -> None:
    if os.getpid() != _interrupt["pid"]:  # a forked worker: as without the handler
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    if _interrupt["stopping"]:  # a second signal: the clean stop of the first goes on
        return
    _interrupt["stopping"] = True
    if signum == signal.SIGTERM:
        _interrupt["status"] = EXIT_TERMINATED
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside: SIGTERM raises KeyboardInterrupt in the main thread, so every verb stops as
    on Ctrl-C (bench run finishes its MCAP and prints its metrics); :func:`interrupt_status` is
    then 143 instead of 130. Only the first SIGINT or SIGTERM raises: later ones are ignored
    while the verb stops cleanly, so a second Ctrl-C cannot cut a log's summary off. Forked
    workers that inherit the handler behave as without it."""
    _interrupt.update(status=EXIT_INTERRUPTED, pid=os.getpid(), stopping=False)
    # SIGINT stays ignored where the shell ignores it (a background job of a non-interactive one)
    signals = [signal.SIGTERM] + [signal.SIGINT] * (signal.getsignal(signal.SIGINT)
                                                    is not signal.SIG_IGN)
    try:
        previous = {sig: signal.signal(sig, _on_signal) for sig in signals}
    except ValueError:  # not the main thread: leave the signals alone
        yield
        return
    try:
        yield
    finally:
        for sig, handler in previous.items():
            # after a real signal the process is on its way out: a late second one is ignored
            # until it exits, not let through to cut off its last writes
            signal.signal(sig, signal.SIG_IGN if _interrupt["stopping"] else handler)


def interrupt_status() -> int:
    """Exit status of an interrupted verb: 143 after SIGTERM, 130 after Ctrl-C."""
    return _interrupt["status"]
