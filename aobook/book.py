"""The one setup call at the top of every chapter.

Each chapter opens with a single cell::

    from aobook.book import setup_chapter
    seed, rng = setup_chapter(seed=2020)

It applies the book's plot style (:func:`aobook.plotting.set_style`), turns the seed
into a NumPy ``Generator`` (never the global RNG), and prints the run mode, so that any
log of a chapter run shows whether quick (``AOBOOK_QUICK=1``) or full mode ran.

:func:`markdown_table` turns a results table into Markdown, which a chapter displays
with ``IPython.display`` and both book builders render as a real table (not as
monospaced code output).

This is a top layer of :mod:`aobook`, beside :mod:`aobook.plotting`; no physics module
imports it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from aobook import config, plotting

__all__ = ["ChapterSetup", "markdown_table", "setup_chapter"]


class ChapterSetup(NamedTuple):
    """What :func:`setup_chapter` returns: unpack it as ``seed, rng = setup_chapter(...)``.

    Attributes
    ----------
    seed : int
        The chapter's seed, to pass as ``seed=`` to :mod:`aobook` objects.
    rng : numpy.random.Generator
        ``np.random.default_rng(seed)``, for the chapter's own random draws.
    """

    seed: int
    rng: np.random.Generator


def setup_chapter(seed=0, quiet=False):
    """Apply the plot style, fix the seed and print the run mode.

    Parameters
    ----------
    seed : int, optional
        The chapter's seed (a non-negative integer). The same seed gives the same
        numbers and the same figures on every build.
    quiet : bool, optional
        Do not print the run-mode line.

    Returns
    -------
    ChapterSetup
        ``(seed, rng)``.

    Raises
    ------
    ValueError
        If ``seed`` is not a non-negative integer.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r} must be a non-negative integer")
    plotting.set_style()
    if not quiet:
        from aobook import __version__

        mode = config.run_mode()
        detail = "AOBOOK_QUICK=1, reduced sample counts" if mode == "quick" else "paper's sample counts"
        print(f"aobook {__version__}: {mode} mode ({detail}), seed {int(seed)}")
    return ChapterSetup(int(seed), np.random.default_rng(int(seed)))


def _is_number(cell):
    """Whether a table cell reads as a number (signs, thousands commas, a +- error, % allowed)."""
    text = str(cell).replace("+-", " ").replace(",", "").replace("%", "").replace("\u00b1", " ")
    parts = text.split()
    if not parts:
        return True                                   # an empty cell does not decide the alignment
    try:
        [float(p) for p in parts]
    except ValueError:
        return parts == ["-"]
    return True


def markdown_table(header, rows, caption=None):
    """A results table as Markdown, for ``display(markdown_table(...))`` in a chapter.

    Columns whose every cell reads as a number are right-aligned, the others left-aligned.
    Cells are written as given (format numbers before passing them); a ``|`` in a cell is
    escaped.

    Parameters
    ----------
    header : sequence of str
        Column titles, with their units, e.g. ``"mean WFE [nm]"``.
    rows : sequence of sequence
        The cells of each row, as many as ``header``.
    caption : str, optional
        A line of text above the table.

    Returns
    -------
    IPython.display.Markdown

    Raises
    ------
    ValueError
        If a row has a different number of cells from ``header``.
    """
    from IPython.display import Markdown

    header = [str(h) for h in header]
    rows = [[str(c).replace("|", "\\|") for c in row] for row in rows]
    for row in rows:
        if len(row) != len(header):
            raise ValueError(f"a row has {len(row)} cells for {len(header)} columns: {row}")
    numeric = [bool(rows) and all(_is_number(row[i]) for row in rows) for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" if n else ":---" for n in numeric) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return Markdown(((caption + "\n\n") if caption else "") + "\n".join(lines))
