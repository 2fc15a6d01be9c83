"""Results files: one store for every full-scale run, and the scores read back from one.

A full-scale run writes a JSON file under ``data/results/`` that the book reads.
:class:`ResultsFile` is the one way such a file is written:

- **provenance**: the command that regenerates it, the commit, the wall time;
- **matching**: the fields a run is defined by (``match``: its definition, the SHA-256
  of the weights it used, ...); entries stored for another definition are not reused;
- **resumable**: the run adds one entry at a time (a scenario, a poke, a training-set
  size), and a rerun skips the entries already there;
- **atomic and locked**: each change re-reads the file under a portable lock
  (``filelock``), so that processes that run different entries of one file at once
  keep each other's, and writes it whole or not at all.

:class:`StoredScores` reads one scenario's loops back from a file with the methods of
:class:`aobook.evaluation.LoopScores` (means, standard errors, sigma, paired
differences), so that a chapter computes with stored scores as it does with fresh ones.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from filelock import FileLock

from aobook.provenance import git_commit, write_json

__all__ = ["DATA", "ResultsFile", "StoredScores", "jsonable"]

#: The repository's ``data/`` folder: shipped weights (``weights/``) and results files (``results/``).
DATA = Path(__file__).resolve().parents[1] / "data"


def jsonable(value):
    """``value`` as it reads back from JSON (tuples become lists, keys strings)."""
    return json.loads(json.dumps(value))


class ResultsFile:
    """A JSON results file that runs add entries to, with provenance.

    Parameters
    ----------
    path : str or Path
        The file.
    match : dict
        Fields the file's record must hold with these very values for its entries to be
        reused (compared after a JSON round trip). A file that differs is replaced by
        the next write.
    entries : str
        Key of the record's dictionary of entries (``"scenarios"``, ``"runs"``, ...).

    Examples
    --------
    >>> store = ResultsFile("out.json", match={"definition": {"n_sequences": 200}}, entries="runs")
    >>> if "poke 1" not in store.entries():
    ...     store.add("poke 1", {"mean_nm": 210.7, "wall_time_s": 12.0}, command="python -m aobook calibration")
    """

    def __init__(self, path, match, entries="entries"):
        self.path = Path(path)
        self.match = jsonable(match)
        self.entries_key = str(entries)
        self._lock = FileLock(str(self.path.with_name(self.path.name + ".lock")))

    def _read(self):
        if not self.path.is_file():
            return None
        try:
            return json.loads(self.path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{self.path}: not a JSON results file ({exc}); remove it or pass another path") from None

    def matches(self, record):
        """Whether ``record`` was written for this file's ``match`` fields."""
        return record is not None and all(record.get(key) == value for key, value in self.match.items())

    def load(self):
        """The record, or None when the file is absent or was written for another definition."""
        record = self._read()
        return record if self.matches(record) else None

    def entries(self):
        """The stored entries of a matching file (empty otherwise)."""
        record = self.load()
        return dict(record[self.entries_key]) if record is not None else {}

    def update(self, change, command=""):
        """Apply ``change(record) -> record`` to the file's record under the lock, and write it.

        ``change`` receives the stored record when it matches, else a fresh one with the
        ``match`` fields and no entries. The written record gets ``command``, the
        ``commit`` and, where its entries record theirs, ``wall_time_s``, the sum of the
        entries' ``wall_time_s``.

        Returns
        -------
        dict
            The record written.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._lock:
            record = self.load() or {**self.match, self.entries_key: {}}
            record = change(record)
            seconds = [entry["wall_time_s"] for entry in record[self.entries_key].values()
                       if isinstance(entry, dict) and "wall_time_s" in entry]
            record.update(command=command, commit=git_commit())
            if seconds:
                record["wall_time_s"] = round(float(sum(seconds)), 1)
            write_json(self.path, record)
        return record

    def add(self, key, entry, command=""):
        """Store one entry under ``key`` (replacing any stored one), keeping every other entry."""
        def change(record):
            record[self.entries_key][str(key)] = entry
            return record
        return self.update(change, command)


def _with_nan(values):
    """A stored per-frame list as an array, NaN where the file holds null."""
    return np.array([np.nan if v is None else v for v in values], dtype=float)


class StoredScores:
    """One scenario's loops as a results file holds them (``LoopScores.summary()``).

    Parameters
    ----------
    summary : dict
        A scenario's entry: ``loops``, ``paired``, ``sigma_bw_nm``, ``start_frame``, ...

    Raises
    ------
    KeyError
        From every method, naming the loop or pair the file lacks.
    """

    def __init__(self, summary):
        self.summary = summary
        self.start_frame = summary["start_frame"]
        self.latency_frames = summary["latency_frames"]
        self.n_sequences = summary["n_sequences"]

    @property
    def names(self):
        """The loops held, in the file's order."""
        return list(self.summary["loops"])

    def _loop(self, name):
        loops = self.summary["loops"]
        if name not in loops:
            raise KeyError(f"no loop {name!r} in these results; they hold: " + ", ".join(repr(n) for n in loops))
        return loops[name]

    def mean(self, name):
        """Mean WFE (nm) over sequences and frames from the cut-off on."""
        return self._loop(name)["mean_nm"]

    def sem(self, name):
        """Standard error (nm) of :meth:`mean` over sequences (ddof 1)."""
        return self._loop(name)["sem_nm"]

    def sigma(self, name):
        """``sqrt(<WFE_name>^2 - <WFE_0>^2)`` (nm), 0 where the loop beats zero delay."""
        return self._loop(name)["sigma_nm"]

    def curve(self, name):
        """Per-frame mean WFE (nm) and its standard error over sequences, NaN where none."""
        loop = self._loop(name)
        return _with_nan(loop["per_frame_mean_nm"]), _with_nan(loop["per_frame_sem_nm"])

    def paired(self, name, reference):
        """Mean of ``name - reference`` per sequence (nm) and its standard error (nm)."""
        key = f"{name} - {reference}"
        if key not in self.summary["paired"]:
            for loop in (name, reference):
                self._loop(loop)
            raise KeyError(f"these results hold no paired difference {key!r}")
        mean, sem = self.summary["paired"][key]
        return mean, sem
