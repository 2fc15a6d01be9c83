"""Storage of trained predictors: weights plus JSON metadata, written atomically.

:func:`save_predictor` writes the weights and, beside them, a JSON file with the
configuration, the regime, the training history, the commit and the weights' SHA-256;
:func:`load_predictor` refuses a pair that is truncated, inconsistent or made for
another system.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import torch

from aobook.predictors.lstm import LSTMPredictor

__all__ = ["git_commit", "load_predictor", "save_predictor", "sha256", "write_json"]

#: Identifies a weights file written by :func:`save_predictor`.
_FORMAT = "aobook-lstm-predictor"
#: 2 added the residual output and the input and output scales (version 1 files load
#: with neither: no residual, unit scales).
_FORMAT_VERSION = 2
_ARCHITECTURE_KEYS = ("hidden", "n_slopes", "latency_frames", "dropout", "residual")


def git_commit(path=None):
    """The git commit of the repository holding ``path`` (default: this package).

    Returns
    -------
    str or None
        The commit hash, with ``"+dirty"`` appended when tracked files have uncommitted
        changes; ``None`` outside a git repository or without git.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True,
                                text=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


def _atomic_write(path, write):
    """Write a file through ``write(tmp_path)`` and an ``os.replace``, so it is whole or absent."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_json(path, record):
    """Write a results record as JSON, atomically (whole or absent), creating its folder."""
    text = json.dumps(record, indent=1) + "\n"
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def sha256(path):
    """SHA-256 hex digest of a file's contents."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _metadata_path(path):
    return Path(path).with_suffix(".json")


def save_predictor(path, model, metadata):
    """Write the weights and, beside them, a JSON metadata file, each atomically.

    Parameters
    ----------
    path : str or Path
        Weights file, e.g. ``data/weights/mag10.pt``; the metadata goes to
        ``data/weights/mag10.json``.
    model : LSTMPredictor
        The network to save.
    metadata : dict
        JSON-serialisable facts from the caller. Expected keys: ``"config"`` (the full
        system configuration, e.g. ``SystemConfig.to_dict()`` plus the atmosphere and
        training-set parameters), ``"seed"``, ``"regime"`` (the training regime),
        ``"train_mse"`` and ``"val_mse"`` (final, arcsec^2) and ``"wall_time_s"``
        (:meth:`aobook.training.TrainingResult.metadata` gives the last four).

    Returns
    -------
    dict
        The metadata as written: the caller's keys plus ``aobook_version``,
        ``git_commit``, ``created_utc``, the architecture (``hidden``, ``n_slopes``,
        ``latency_frames``, ``dropout``), both parameter counts, ``weights_file`` and
        ``weights_sha256``.

    Notes
    -----
    The weights are written first and the metadata second; the metadata records the
    weights' SHA-256, so that a pair left inconsistent by an interruption between the two
    writes is refused by :func:`load_predictor`.
    """
    from aobook import __version__

    path = Path(path)
    arch = model.architecture()
    payload = {"format": _FORMAT, "format_version": _FORMAT_VERSION, **arch,
               "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}
    _atomic_write(path, lambda tmp: torch.save(payload, tmp))
    record = dict(metadata)
    record.update(
        aobook_version=__version__, git_commit=git_commit(), created_utc=datetime.now(timezone.utc).isoformat(),
        **arch, n_parameters_keras=model.n_parameters("keras"), n_parameters_torch=model.n_parameters("torch"),
        weights_file=path.name, weights_sha256=sha256(path))
    text = json.dumps(record, indent=2, sort_keys=True, default=_json_default)

    def write_json(tmp):
        with open(tmp, "w") as f:
            f.write(text + "\n")
    _atomic_write(_metadata_path(path), write_json)
    return record


def _json_default(obj):
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"metadata value of type {type(obj).__name__} is not JSON-serialisable")


def _mismatches(name, found, wanted):
    """Differences between a recorded value and an expected one, as readable strings."""
    if isinstance(found, dict) and isinstance(wanted, dict):
        out = []
        for key in sorted(set(found) | set(wanted)):
            if key not in found:
                out.append(f"{name}.{key} missing from the file, expected {wanted[key]!r}")
            elif key not in wanted:
                out.append(f"{name}.{key} = {found[key]!r} in the file, absent from the expected {name}")
            else:
                out.extend(_mismatches(f"{name}.{key}", found[key], wanted[key]))
        return out
    if isinstance(found, (list, tuple)) and isinstance(wanted, (list, tuple)):
        found, wanted = list(found), list(wanted)
    if found != wanted:
        return [f"{name} mismatch: file has {found!r}, expected {wanted!r}"]
    return []


def load_predictor(path, expected=None, device=None):
    """Load weights written by :func:`save_predictor` and check them against expectations.

    Parameters
    ----------
    path : str or Path
        Weights file (``.pt``); its ``.json`` metadata must lie beside it.
    expected : dict, optional
        Values the weights must have been made with. Keys ``"n_slopes"``,
        ``"latency_frames"`` and ``"hidden"`` are checked against the architecture, any
        other key (e.g. ``"config"``, compared key by key, or ``"seed"``) against the
        metadata.
    device : str or torch.device, optional
        Where to put the model (default CPU).

    Returns
    -------
    model : LSTMPredictor
        In eval mode.
    metadata : dict
        The JSON metadata.

    Raises
    ------
    ValueError
        If a file is missing, truncated or corrupt, the pair is inconsistent, or the
        weights do not match ``expected``; the message names the file and the mismatch.
    """
    path = Path(path)
    meta_path = _metadata_path(path)
    for p in (path, meta_path):
        if not p.is_file():
            raise ValueError(f"{p}: no such file (weights need their .pt and .json side by side)")
    try:
        metadata = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{meta_path}: corrupt or truncated metadata ({exc})") from None
    recorded = metadata.get("weights_sha256")
    if recorded is not None and recorded != sha256(path):
        raise ValueError(f"{path}: contents do not match the SHA-256 recorded in {meta_path.name} "
                         f"(truncated, corrupt, or replaced without its metadata)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise ValueError(f"{path}: not a readable weights file, truncated or corrupt "
                         f"({type(exc).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
        raise ValueError(f"{path}: not an aobook LSTM predictor file")
    version = payload.get("format_version")
    if version not in (1, _FORMAT_VERSION):
        raise ValueError(f"{path}: format version {version!r}, this aobook reads 1 and {_FORMAT_VERSION}")
    state_dict = dict(payload["state_dict"])
    if version == 1:  # before the residual output and the scales
        payload = {**payload, "residual": False}
        n = payload["n_slopes"]
        state_dict.update(input_scale=torch.ones(n), output_scale=torch.ones(n))
    arch = {k: payload[k] for k in _ARCHITECTURE_KEYS}
    problems = []
    for key, wanted in (expected or {}).items():
        if key in _ARCHITECTURE_KEYS:
            problems += _mismatches(key, arch[key], wanted)
        elif key not in metadata:
            problems.append(f"{key} missing from the metadata, expected {wanted!r}")
        else:
            problems += _mismatches(key, metadata[key], json.loads(json.dumps(wanted, default=_json_default)))
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems))
    model = LSTMPredictor(**arch)
    try:
        model.load_state_dict(state_dict)
    except (RuntimeError, KeyError) as exc:
        raise ValueError(f"{path}: weights do not fit the recorded architecture {arch} ({exc})") from None
    model.eval()
    if device is not None:
        model.to(device)
    return model, metadata
