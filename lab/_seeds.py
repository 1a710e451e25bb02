"""The seed rule of the lab scripts, and their seed lists, in one place.

Seeds 0-4 are the reported experiments' (``keyframe-lfd experiment ... --seeds 5``); a lab
script measures on development seeds, 50 and up, so that no design choice is tuned on the seeds
that report it (docs/decisions/runs.md, "What a seed means"). Every lab script reads its seeds
with :func:`parse_seeds` (or the argparse ``type=`` helpers :func:`development_seeds`,
:func:`development_seed` and, for a script that tunes nothing, :func:`seed_list`) and refuses the
others with :func:`check_development`'s one message.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

__all__ = [
    "DEVELOPMENT_MIN",
    "REPORTED",
    "check_development",
    "development_seed",
    "development_seeds",
    "parse_seeds",
    "seed_list",
]

#: The seeds of every reported experiment.
REPORTED = range(5)
#: The smallest development seed.
DEVELOPMENT_MIN = 50

_EXPECTED = "expected seeds as N, a comma-separated list N,M,... or a range LO-HI (LO <= HI)"


def parse_seeds(text: str) -> list[int]:
    """Read a seed list: ``"50"``, ``"50,51"``, ``"50-54"`` or a mix such as ``"50-52,60"``.

    Parameters
    ----------
    text : str
        Comma-separated items, each a non-negative integer ``N`` or an inclusive range
        ``LO-HI`` with ``LO <= HI``; spaces around an item are ignored.

    Returns
    -------
    list of int
        The seeds in the order given, ranges expanded (``"50-52"`` is ``[50, 51, 52]``).

    Raises
    ------
    ValueError
        If an item is empty, not an integer, negative or a range with ``LO > HI``; the message
        names the item and what was expected.
    """
    seeds: list[int] = []
    for item in str(text).split(","):
        lo, dash, hi = item.strip().partition("-")
        try:
            a = int(lo)
            b = int(hi) if dash else a
        except ValueError:
            raise ValueError(f"seeds {text!r}: {_EXPECTED}; got {item.strip()!r}") from None
        if a < 0 or b < a:
            raise ValueError(f"seeds {text!r}: {_EXPECTED}; got {item.strip()!r}")
        seeds.extend(range(a, b + 1))
    return seeds


def check_development(
    seeds: Iterable[int], parser: argparse.ArgumentParser | None = None
) -> list[int]:
    """Refuse any seed below :data:`DEVELOPMENT_MIN` (the reported seeds 0-4 among them).

    Parameters
    ----------
    seeds : iterable of int
        The seeds a lab script is about to measure on.
    parser : argparse.ArgumentParser, optional
        If given, a refused seed ends the script through ``parser.error`` (usage and exit
        status 2) instead of raising.

    Returns
    -------
    list of int
        ``seeds``, as a list, when every one is a development seed.

    Raises
    ------
    ValueError
        If a seed is below :data:`DEVELOPMENT_MIN` and no ``parser`` is given; the message names
        the refused seeds and the rule.
    """
    seeds = [int(s) for s in seeds]
    refused = [s for s in seeds if s < DEVELOPMENT_MIN]
    if refused:
        which = f"seed{'s' if len(refused) > 1 else ''} {', '.join(map(str, refused))}"
        message = (
            f"{which}: expected development seeds only (>= {DEVELOPMENT_MIN}); seeds "
            f"{REPORTED.start}-{REPORTED.stop - 1} are the reported experiments'"
        )
        if parser is not None:
            parser.error(message)
        raise ValueError(message)
    return seeds


def _for_argparse(fn, text):
    """``fn(text)`` with its ``ValueError`` as argparse's ``ArgumentTypeError`` (whose message
    argparse prints; a ``ValueError``'s it replaces by "invalid value")."""
    try:
        return fn(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def seed_list(text: str) -> list[int]:
    """``argparse`` ``type=``: :func:`parse_seeds`, any seeds (reported ones too).

    Parameters
    ----------
    text : str
        The option's value.

    Returns
    -------
    list of int

    Raises
    ------
    argparse.ArgumentTypeError
        With :func:`parse_seeds`'s message.
    """
    return _for_argparse(parse_seeds, text)


def development_seeds(text: str) -> list[int]:
    """``argparse`` ``type=``: :func:`parse_seeds`, then :func:`check_development`.

    Parameters
    ----------
    text : str
        The option's value (argparse passes a string default through it too).

    Returns
    -------
    list of int

    Raises
    ------
    argparse.ArgumentTypeError
        With :func:`parse_seeds`'s or :func:`check_development`'s message (argparse prints it
        after the option's name and exits with status 2).
    """
    return _for_argparse(lambda t: check_development(parse_seeds(t)), text)


def development_seed(text: str) -> int:
    """``argparse`` ``type=`` for one seed: ``int(text)``, refused below 50.

    Parameters
    ----------
    text : str

    Returns
    -------
    int

    Raises
    ------
    argparse.ArgumentTypeError
        If ``text`` is not one integer or is not a development seed.
    """

    def one(t: str) -> int:
        try:
            seed = int(t)
        except ValueError:
            raise ValueError(f"seed {t!r}: expected one integer") from None
        return check_development([seed])[0]

    return _for_argparse(one, text)
