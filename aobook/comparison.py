"""The paper's figures of a study beside ours, each read from the loop it names.

A study lists the paper's values as :class:`PaperValue` entries: the quantity, the
paper's number, and where our number is read from (a loop, a scenario, and a statistic
over the scenarios of the guide-star sweep). :func:`paper_comparison` reads each one
from a results record, so nothing parses the quantity's label.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["KINDS", "STATISTICS", "PaperValue", "paper_comparison", "paper_mean"]

#: How ours is read: one loop's mean WFE, or a statistic of one loop's sigma over the
#: study's noisy scenarios at magnitudes up to ``PaperValue.up_to_magnitude``.
STATISTICS = ("mean", "sigma max", "sigma min", "sigma mean", "sigma std")

#: What a difference from the paper measures (the ``reproduction`` chapter explains each).
KINDS = ("absolute", "sigma_bw", "sigma_bw std", "sigma_pred")


@dataclass(frozen=True)
class PaperValue:
    """One of the paper's figures for a study, and where ours is read from.

    Parameters
    ----------
    quantity : str
        The label tables print.
    value : float
        The paper's value (nm).
    loop : str
        The loop it is a figure of (``"zero-delay"``, ``"delayed"``, a network).
    scenario : str, optional
        The scenario (default: the study's first); ignored by the statistics over
        scenarios.
    statistic : str
        One of :data:`STATISTICS`. ``"sigma std"`` has ddof 1.
    kind : str
        One of :data:`KINDS`.
    up_to_magnitude : float
        The statistics over scenarios take those with a noisy WFS up to this magnitude
        (the paper's sweep ends at 10).
    """

    quantity: str
    value: float
    loop: str
    scenario: str | None = None
    statistic: str = "mean"
    kind: str = "absolute"
    up_to_magnitude: float = 10.0

    def __post_init__(self):
        if self.statistic not in STATISTICS:
            raise ValueError(f"statistic = {self.statistic!r}; allowed: " + ", ".join(map(repr, STATISTICS)))
        if self.kind not in KINDS:
            raise ValueError(f"kind = {self.kind!r}; allowed: " + ", ".join(map(repr, KINDS)))


def paper_mean(study, scenario, loop):
    """The paper's mean WFE (nm) of one loop of one scenario of ``study``, or None when it gives none."""
    for entry in study.paper:
        if entry.statistic == "mean" and entry.loop == loop and (entry.scenario or study.scenarios[0].name) == scenario:
            return float(entry.value)
    return None


def paper_comparison(study, record, missing="raise"):
    """Each of the paper's values of ``study`` beside ours, from a results record.

    Parameters
    ----------
    study : aobook.studies.Study
    record : dict
        Its results (:func:`aobook.studies.load_results` or :func:`aobook.studies.reproduce`).
    missing : {"raise", "none"}
        What a value whose scenario or loop the record lacks gives: an error, or
        ``ours = None`` (a record that covers part of a study, such as a run on the
        ``paper`` system preset).

    Returns
    -------
    list of dict
        ``quantity``, ``paper`` and ``ours`` (nm, or None) and ``kind``, in the order of
        ``study.paper``.

    Raises
    ------
    ValueError
        When the record lacks a scenario or loop a value needs, naming it (with
        ``missing="raise"``), or for another ``missing``.
    """
    if missing not in ("raise", "none"):
        raise ValueError(f"missing = {missing!r}; allowed: 'raise', 'none'")
    scenarios = record["scenarios"]

    def loop(scenario_name, loop_name):
        if scenario_name not in scenarios:
            raise ValueError(f"results of {study.name!r} lack scenario {scenario_name!r}; run python -m aobook "
                             f"reproduce {study.name}")
        loops = scenarios[scenario_name]["loops"]
        if loop_name not in loops:
            raise ValueError(f"results of {study.name!r}, scenario {scenario_name!r}, lack loop {loop_name!r}")
        return loops[loop_name]

    def value(entry):
        if entry.statistic == "mean":
            return float(loop(entry.scenario or study.scenarios[0].name, entry.loop)["mean_nm"])
        sweep = [s for s in study.scenarios
                 if s.noise and s.magnitude is not None and s.magnitude <= entry.up_to_magnitude]
        values = np.array([loop(s.name, entry.loop)["sigma_nm"] for s in sweep])
        reduce = {"sigma max": np.max, "sigma min": np.min, "sigma mean": np.mean,
                  "sigma std": lambda v: np.std(v, ddof=1)}[entry.statistic]
        return float(reduce(values))

    rows = []
    for entry in study.paper:
        try:
            ours = value(entry)
        except ValueError:
            if missing == "raise":
                raise
            ours = None
        rows.append({"quantity": entry.quantity, "paper": float(entry.value), "ours": ours, "kind": entry.kind})
    return rows
