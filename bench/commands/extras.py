"""The optional dependency groups of pyproject.toml and the one-line error of a verb that needs
one which is not installed: ``with needs_extra("rl", "--algo ddpg"): import ...``
turns the ImportError of a missing library of that group into a SpecError (exit 2)."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from contextlib import contextmanager

from dbc.errors import SpecError

# extra -> the top-level modules it brings that the bench imports (pyproject.toml's groups)
EXTRAS: dict[str, tuple[str, ...]] = {
    "rl": ("torch", "stable_baselines3", "gymnasium"),
    "fleet": ("ray",),
}


def extra_message(extra: str, what: str) -> str:
    """'WHAT needs the EXTRA extra (libraries): pip install -e '.[EXTRA]''."""
    return (f"{what} needs the {extra} extra ({', '.join(EXTRAS[extra])}): "
            f"pip install -e '.[{extra}]'")


def missing_modules(extra: str) -> list[str]:
    """The modules of ``extra`` that cannot be imported here (empty when it is installed)."""
    missing = []
    for name in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):  # None in sys.modules, a broken install
            found = False
        if not found:
            missing.append(name)
    return missing


@contextmanager
def needs_extra(extra: str, what: str) -> Iterator[None]:
    """Raise SpecError(:func:`extra_message`) for an ImportError of one of ``extra``'s modules
    inside the block; any other ImportError propagates (a bug, not a missing extra)."""
    try:
        yield
    except ImportError as e:
        root = (e.name or "").split(".")[0]
        if root in EXTRAS[extra]:
            raise SpecError(extra_message(extra, what)) from None
        raise
