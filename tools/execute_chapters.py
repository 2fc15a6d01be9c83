#!/usr/bin/env python3
"""Execute every chapter once, and hand the stored outputs to both book builds.

``make test`` runs each chapter's code once, here, and the two builds then render those
outputs instead of executing the chapters again::

    python tools/execute_chapters.py run OUT [--jobs N] [CHAPTER.md ...]
    python tools/execute_chapters.py myst-cache OUT DEST       (Jupyter Book 2 / mystmd)
    python tools/execute_chapters.py jupyter-cache OUT DEST    (Sphinx / myst-nb)

``run``
    Read each chapter (jupytext MyST ``book/<slug>.md``) with myst-nb's reader, execute
    it in a fresh kernel of this interpreter (kernel ``python3``, the kernel both builds
    use) in an empty temporary folder, and write ``OUT/<slug>.ipynb`` with its outputs
    and ``OUT/manifest.json``. Chapters run side by side, ``--jobs`` at a time (default:
    ``$AOBOOK_JOBS`` or the usable cores), longest first (by the previous run's times
    where OUT holds them). Each kernel gets its share of the cores as its thread count
    (``OMP_NUM_THREADS`` and the BLAS libraries' counts: the usable cores over ``--jobs``,
    unless ``OMP_NUM_THREADS`` is set already): two kernels of two torch threads each on
    two cores take twice as long as two of one thread. The manifest records the count. A
    cell that raises (unless tagged ``raises-exception``) stops its
    chapter and fails the run; the report names the chapter, the cell, its line in the
    ``.md`` and the traceback. The kernels inherit this process's environment, so
    ``AOBOOK_QUICK`` reaches every chapter; the manifest records it. With ``--twice``
    (or ``AOBOOK_TWICE=1``) every chapter is also executed a second time, in a fresh
    kernel, once every first execution has started (longest first by the first
    executions' times), and a code cell whose figures
    differ between the two executions fails the run (an unseeded random draw;
    ``tests/test_reproducible.py``'s ``NONDETERMINISTIC`` lists the chapters exempt).
    The second executions read the slope caches (``aobook.datasets.cache_dir``) that the
    first ones wrote, which are keyed by every setting of their draws, seed included (the
    unit tests check that a seed gives the same slopes): they test the chapters' own code
    and draws, at a fraction of the cost.
``myst-cache``
    Write the outputs as mystmd's execution cache (``DEST/<key>.ipynb``, the format of
    myst-execute in jupyter-book 2.1.7): ``jupyter-book build --execute`` then adds the
    stored outputs ("Adding cached notebook outputs") and starts no kernel. The key is
    mystmd's: the md5 of the kernel name and of the cells' code (less ``#|`` option
    lines) as JSON, so it matches only the code that was executed.
``jupyter-cache``
    Write the outputs as a jupyter-cache (``DEST``) for myst-nb's
    ``nb_execution_mode = "cache"``. Each chapter is read exactly as the Sphinx build
    reads it (after conf.py's ``source-read`` rewrite), so the cache key (the code cells'
    source and metadata, and the kernelspec) matches; the generated conf.py refuses a
    chapter without a match instead of executing it.

Both cache writers check that each chapter's text is the one that was executed (its
SHA-256 in the manifest) and that ``AOBOOK_QUICK``, where set, is the executed mode, so a
changed chapter is never shown with stale outputs.

Run it with the project's Python: ``.venv/bin/python tools/execute_chapters.py ...``.
"""

from __future__ import annotations

import argparse
import asyncio
import copy
import hashlib
import importlib.util
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import nbformat
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import myst_project  # noqa: E402

KERNEL = "python3"
MANIFEST = "manifest.json"
#: Seconds one cell may run (the Sphinx book's nb_execution_timeout).
CELL_TIMEOUT = 1800
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


# --- reading chapters -------------------------------------------------------------------

def _myst_reader():
    from myst_nb.core.read import read_myst_markdown_notebook
    return read_myst_markdown_notebook


def read_chapter(path, md_config=None):
    """The chapter as myst-nb reads it: a notebook with ``source_map`` (cell start lines),
    and the SHA-256 of the text it was read from."""
    from myst_parser.config.main import MdParserConfig

    data = Path(path).read_bytes()
    nb = _myst_reader()(data.decode("utf-8"), config=md_config or MdParserConfig(),
                        add_source_map=True, path=str(path))
    return nb, hashlib.sha256(data).hexdigest()


class SphinxReader:
    """Reads a chapter exactly as the generated Sphinx conf.py and myst-nb do."""

    def __init__(self, project):
        from myst_parser.config.main import MdParserConfig

        self._tmp = tempfile.TemporaryDirectory(prefix="aobook-conf-")
        out = myst_project.write_sphinx_conf(project, self._tmp.name)
        spec = importlib.util.spec_from_file_location("aobook_sphinx_conf", out / "conf.py")
        self.conf = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(self.conf)
        values = {name: getattr(self.conf, f"myst_{name}")
                  for name, _, field in MdParserConfig().as_triple()
                  if "sphinx" not in field.metadata.get("omit", [])
                  and hasattr(self.conf, f"myst_{name}")}
        self.md_config = MdParserConfig(**values)

    def read(self, chapter):
        path = myst_project.ROOT / chapter
        source = [path.read_text(encoding="utf-8")]
        self.conf._source_read(None, myst_project._docname(chapter), source)
        return _myst_reader()(source[0], config=self.md_config, add_source_map=True,
                              path=str(path))


def code_cells(nb):
    return [cell for cell in nb.cells if cell.cell_type == "code"]


def sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def notebook_name(chapter):
    return myst_project._docname(chapter).replace("/", "__") + ".ipynb"


# --- executing --------------------------------------------------------------------------

class ChapterFailed(Exception):
    pass


def _failure_report(chapter, nb, error, current=None):
    """Name the chapter and the failing cell (number, line in the .md) with its traceback."""
    lines = nb.metadata.get("source_map") or []
    code = code_cells(nb)

    def where(index):
        line = lines[index] if index < len(lines) else "?"
        return f"code cell {code.index(nb.cells[index]) + 1} of {len(code)} (line {line})"

    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        errors = [o for o in cell.get("outputs", []) if o.get("output_type") == "error"]
        if errors and "raises-exception" not in cell.metadata.get("tags", []):
            traceback = _ANSI.sub("", "\n".join(errors[0].get("traceback", [])))
            source = "\n".join("    " + s for s in cell.source.splitlines())
            return (f"{chapter}: {where(index)} raised {errors[0].get('ename')}: "
                    f"{errors[0].get('evalue')}\n  the cell:\n{source}\n  traceback:\n"
                    f"{traceback}")
    place = f" in {where(current)}" if current is not None else ""
    return (f"{chapter}: execution failed{place}: {type(error).__name__}: "
            f"{_ANSI.sub('', str(error))}")


async def execute_chapter(chapter, nb, timeout):
    """Execute ``nb`` (the chapter read by :func:`read_chapter`) in place."""
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    workdir = tempfile.mkdtemp(prefix="aobook-exec-")
    client = NotebookClient(
        nb, kernel_name=KERNEL, timeout=timeout, allow_errors=False,
        record_timing=False,         # no timing metadata: the cell metadata is a cache key
        coalesce_streams=False,      # the outputs as the kernel sent them, as mystmd keeps them
        resources={"metadata": {"path": workdir}})
    current = []  # the index of the cell being executed, for a timeout or a dead kernel
    client.on_cell_execute = lambda cell, cell_index: current.append(cell_index)
    try:
        await client.async_execute()
    except CellExecutionError as error:
        raise ChapterFailed(_failure_report(chapter, nb, error, current[-1] if current else None)) from None
    except Exception as error:  # noqa: BLE001 - timeouts, a dead kernel, ...
        raise ChapterFailed(_failure_report(chapter, nb, error, current[-1] if current else None)) from None
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def _images(cell):
    return [output["data"][mime] for output in cell.get("outputs", [])
            for mime in sorted(output.get("data", {})) if mime.startswith("image/")]


def figure_differences(chapter, first, second):
    """None, or which code cells drew different figures in two executions of ``chapter``."""
    lines = first.metadata.get("source_map") or []
    cells = []
    for number, (a, b) in enumerate(zip(code_cells(first), code_cells(second)), 1):
        if _images(a) != _images(b):
            index = first.cells.index(a)
            cells.append(f"code cell {number} (line {lines[index] if index < len(lines) else '?'})")
    if not cells:
        return None
    return (f"{chapter}: two executions of the same code drew different figures in "
            + ", ".join(cells) + ": seed every random draw through setup_chapter's rng or a "
            "seed= argument (or list the chapter in tests/test_reproducible.py's "
            "NONDETERMINISTIC, saying why)")


def nondeterministic_chapters():
    """tests/test_reproducible.py's NONDETERMINISTIC: chapters whose figures may differ."""
    path = myst_project.ROOT / "tests" / "test_reproducible.py"
    try:
        spec = importlib.util.spec_from_file_location("aobook_test_reproducible", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return set(module.NONDETERMINISTIC)
    except (OSError, AttributeError, ImportError):
        return set()


async def execute_all(chapters, notebooks, out, jobs, timeout, twice=False):
    """Execute the chapters, ``jobs`` at a time, in the order given; with ``twice``, each
    one a second time too (on a copy), comparing their figures.

    The second executions start once every first one has started, longest first by the
    first executions' times (those still running last), so that they find the caches the
    first ones wrote and the last to finish does not start late.
    """
    results, seconds, errors = {}, {}, {}
    copies = {c: copy.deepcopy(notebooks[c]) for c in chapters} if twice else {}
    first, second = list(chapters), list(chapters) if twice else []
    start_all = time.monotonic()

    async def one(chapter, run):
        nb = notebooks[chapter] if run == 0 else copies[chapter]
        label = chapter if run == 0 else f"{chapter} (second execution)"
        start = time.monotonic()
        print(f"execute_chapters: start   {label}", flush=True)
        try:
            await execute_chapter(chapter, nb, timeout)
            error = None
        except ChapterFailed as failure:
            error = str(failure)
        seconds[chapter, run] = time.monotonic() - start
        errors[chapter, run] = error
        status = "ok" if error is None else "FAILED"
        print(f"execute_chapters: {status:7} {label}, {len(code_cells(nb))} code cells, "
              f"{seconds[chapter, run]:.1f} s (at {time.monotonic() - start_all:.0f} s)",
              flush=True)

    async def worker():
        while first or second:
            if first:
                chapter, run = first.pop(0), 0
            else:
                chapter = max(second, key=lambda c: seconds.get((c, 0), -1.0))
                second.remove(chapter)
                run = 1
            await one(chapter, run)

    await asyncio.gather(*(worker() for _ in range(jobs)))
    allowed = nondeterministic_chapters() if twice else set()
    for chapter in chapters:
        nb = notebooks[chapter]
        nbformat.write(nb, out / notebook_name(chapter))
        error = errors[chapter, 0] or (errors[chapter, 1] if twice else None)
        if twice and error is None and chapter not in allowed:
            error = figure_differences(chapter, nb, copies[chapter])
        results[chapter] = {"notebook": notebook_name(chapter),
                            "code_cells": len(code_cells(nb)),
                            "seconds": round(seconds[chapter, 0], 1), "error": error}
        if twice:
            results[chapter]["seconds_second_execution"] = round(seconds[chapter, 1], 1)
    return results


def prepare_out(out):
    """Empty ``out`` (only if it is missing, empty or one of ours: it holds a manifest)."""
    out = Path(out)
    if out.exists():
        if any(out.iterdir()) and not (out / MANIFEST).exists() \
                and not (out / (MANIFEST + ".partial")).exists():
            raise SystemExit(f"execute_chapters: {out} is not empty and holds no {MANIFEST}; "
                             "refusing to empty it")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    return out


def resolve_chapter(name):
    """``book/<slug>.md`` for a chapter given as a path (from here or from the project
    root) or as ``<slug>.md``."""
    for candidate in (Path(name), myst_project.ROOT / name, myst_project.BOOK / name):
        if candidate.is_file():
            rel = candidate.resolve().relative_to(myst_project.ROOT).as_posix()
            if rel in myst_project.chapters(myst_project.load()):
                return rel
    raise SystemExit(f"execute_chapters: {name} is not one of myst.yml's chapters")


def previous_seconds(out):
    """Each chapter's execution time in the run that left ``out`` (empty if none)."""
    for name in (MANIFEST, MANIFEST + ".partial"):
        try:
            manifest = json.loads((Path(out) / name).read_text(encoding="utf-8"))
            return {c: r["seconds"] for c, r in manifest["chapters"].items()}
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return {}


def usable_cores():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


#: The thread counts a kernel inherits: OpenMP (torch's intra-op threads), OpenBLAS, MKL.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def share_threads(jobs):
    """Give each of ``jobs`` kernels its share of the usable cores as its thread count.

    Sets :data:`THREAD_VARIABLES` in this process's environment, which every kernel
    inherits, unless ``OMP_NUM_THREADS`` is set already (then nothing changes). Returns
    the kernels' ``OMP_NUM_THREADS``.
    """
    if not os.environ.get("OMP_NUM_THREADS"):
        for name in THREAD_VARIABLES:
            os.environ[name] = str(max(1, usable_cores() // jobs))
    return os.environ["OMP_NUM_THREADS"]


def cmd_run(args):
    project = myst_project.load()
    chapters = ([resolve_chapter(c) for c in args.chapters] if args.chapters
                else myst_project.chapters(project))
    if not chapters:
        print("execute_chapters: no chapters to execute", file=sys.stderr)
        return 1
    previous = previous_seconds(args.out)
    out = prepare_out(args.out)
    # The kernel spec `python3` starts `python`: make it this interpreter (this venv).
    os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
    quick = os.environ.get("AOBOOK_QUICK")
    jobs = max(1, min(args.jobs or usable_cores(), len(chapters)))
    threads = share_threads(jobs)
    # Read as the Sphinx book reads them (its MyST extensions decide which fences are
    # top-level code cells); the cache writers check that the builds read the same cells.
    md_config = SphinxReader(project).md_config
    notebooks, digests = {}, {}
    for chapter in chapters:
        notebooks[chapter], digests[chapter] = read_chapter(myst_project.ROOT / chapter, md_config)
    # Longest first, so that the last chapter to finish does not start late: by their
    # times in the previous run where OUT holds one, else (and chapters new since then
    # first) by the size of their code.
    order = sorted(chapters, key=lambda c: (-previous.get(c, float("inf")),
                                            -sum(len(cell.source) for cell in code_cells(notebooks[c]))))
    print(f"execute_chapters: {len(chapters)} chapters{', each twice' if args.twice else ''}, "
          f"{jobs} at a time, {threads} thread(s) each, "
          f"AOBOOK_QUICK={quick}, kernel {KERNEL} ({sys.executable}), into {out}", flush=True)
    start = time.monotonic()
    results = asyncio.run(execute_all(order, notebooks, out, jobs, args.timeout, args.twice))
    results = {chapter: results[chapter] for chapter in chapters}  # reading order
    for chapter in chapters:
        results[chapter]["sha256"] = digests[chapter]  # of the text that was executed
    wall = time.monotonic() - start
    manifest = {"AOBOOK_QUICK": quick, "kernel": KERNEL, "python": sys.executable,
                "executed_twice": bool(args.twice), "threads_per_kernel": threads,
                "wall_seconds": round(wall, 1), "chapters": results}
    failed = [c for c, r in results.items() if r["error"]]
    name = MANIFEST + ".partial" if failed else MANIFEST
    (out / name).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")

    print("execute_chapters: chapter times (s)")
    for chapter, result in sorted(results.items(), key=lambda kv: -kv[1]["seconds"]):
        print(f"  {result['seconds']:7.1f}  {chapter}{'  FAILED' if result['error'] else ''}")
    for chapter in failed:
        print(f"\nexecute_chapters: FAILED {results[chapter]['error']}", file=sys.stderr)
    if failed:
        print(f"\nexecute_chapters: {len(failed)} of {len(chapters)} chapters FAILED: "
              + ", ".join(failed), file=sys.stderr)
        return 1
    print(f"execute_chapters: all {len(chapters)} chapters executed in {wall:.1f} s; "
          f"outputs in {out}")
    return 0


# --- handing the outputs to the builds --------------------------------------------------

def load_executed(out):
    """The manifest and the executed notebooks of ``out``, checked against the chapters."""
    out = Path(out)
    if not (out / MANIFEST).is_file():
        raise SystemExit(f"execute_chapters: {out / MANIFEST} is missing: execute the chapters "
                         "first (tests/run_chapters.sh, or make test-chapters)")
    manifest = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
    quick = os.environ.get("AOBOOK_QUICK")
    if quick is not None and quick != manifest["AOBOOK_QUICK"]:
        raise SystemExit(f"execute_chapters: the chapters in {out} were executed with "
                         f"AOBOOK_QUICK={manifest['AOBOOK_QUICK']}, not {quick}: execute them again")
    expected = myst_project.chapters(myst_project.load())
    problems = []
    missing = [c for c in expected if c not in manifest["chapters"]]
    if missing:
        problems.append("not executed: " + ", ".join(missing))
    executed = {}
    for chapter in expected:
        if chapter in missing:
            continue
        entry = manifest["chapters"][chapter]
        if sha256(myst_project.ROOT / chapter) != entry["sha256"]:
            problems.append(f"{chapter} has changed since it was executed")
            continue
        executed[chapter] = nbformat.read(out / entry["notebook"], as_version=4)
    if problems:
        raise SystemExit("execute_chapters: the executed chapters in " f"{out} are stale: "
                         + "; ".join(problems) + ". Execute them again (tests/run_chapters.sh)")
    return manifest, executed


def merge_outputs(chapter, target, executed):
    """Copy the executed code cells' outputs into ``target`` (the same chapter, re-read)."""
    theirs, ours = code_cells(executed), code_cells(target)
    if [c.source for c in theirs] != [c.source for c in ours]:
        raise SystemExit(f"execute_chapters: {chapter}: the code cells read for the build "
                         "differ from the executed ones")
    for cell, done in zip(ours, theirs):
        cell.outputs = copy.deepcopy(done.get("outputs", []))
        cell.execution_count = done.get("execution_count")
    for key in ("language_info", "widgets"):
        if key in executed.metadata:
            target.metadata[key] = copy.deepcopy(executed.metadata[key])
    return target


_MYST_CELL_OPTION = re.compile(r"^#\s?\| ")


def myst_code_value(code):
    """The code mystmd executes: ``#| key: value`` header lines lifted out (myst-cli's
    ``liftCodeMetadataToBlock``)."""
    if not code:
        return code
    meta, kept, expect_magic, in_header = [], [], True, True
    for line in code.split("\n"):
        if in_header:
            if expect_magic and line.startswith("%%"):
                kept.append(line)
                expect_magic = False
            elif _MYST_CELL_OPTION.match(line):
                meta.append(_MYST_CELL_OPTION.sub("", line))
            elif line.strip():
                in_header = False
        if not in_header:
            kept.append(line)
    if not meta:
        return code
    try:
        if not yaml.safe_load("\n".join(meta)):
            return code
    except yaml.YAMLError:
        return code
    return "\n".join(kept)


def myst_cache_key(nb):
    """myst-execute's ``buildCacheKey``: md5(kernel name, JSON of the executable cells)."""
    cells = [c for c in code_cells(nb) if "skip-execution" not in c.metadata.get("tags", [])]
    items = [{"kind": "block", "content": myst_code_value(c.source),
              "raisesException": "raises-exception" in c.metadata.get("tags", [])}
             for c in cells]
    digest = hashlib.md5(nb.metadata["kernelspec"]["name"].encode())
    digest.update(json.dumps(items, ensure_ascii=False, separators=(",", ":")).encode())
    env_names = (nb.metadata.get("execute") or {}).get("depends_on_env") or []
    if env_names:
        env = {n: os.environ[n] for n in sorted(env_names) if n in os.environ}
        digest.update(json.dumps(env, ensure_ascii=False, separators=(",", ":")).encode())
    return digest.hexdigest(), cells


def cmd_myst_cache(args):
    manifest, executed = load_executed(args.out)
    dest = Path(args.dest)
    dest.mkdir(parents=True, exist_ok=True)
    for chapter, nb in executed.items():
        key, cells = myst_cache_key(nb)
        document = {
            "nbformat": 4, "nbformat_minor": 5,
            "metadata": {"mystContext": {
                "kernelspec": dict(nb.metadata["kernelspec"]), "path": chapter,
                "duration_ms": int(manifest["chapters"][chapter]["seconds"] * 1000),
                "executed_by": "tools/execute_chapters.py"}},
            "cells": [{"cell_type": "code", "source": [],
                       "metadata": {"mystResultType": "code"},
                       "outputs": cell.get("outputs", []), "execution_count": index}
                      for index, cell in enumerate(cells)],
        }
        (dest / f"{key}.ipynb").write_text(json.dumps(document), encoding="utf-8")
    print(f"execute_chapters: mystmd execution cache for {len(executed)} chapters in {dest}")
    return 0


def cmd_jupyter_cache(args):
    from jupyter_cache import get_cache
    from jupyter_cache.base import CacheBundleIn

    manifest, executed = load_executed(args.out)
    dest = Path(args.dest)
    if dest.exists():
        shutil.rmtree(dest)
    cache = get_cache(str(dest))
    reader = SphinxReader(myst_project.load())
    for chapter, nb in executed.items():
        target = merge_outputs(chapter, reader.read(chapter), nb)
        cache.cache_notebook_bundle(
            CacheBundleIn(target, str(myst_project.ROOT / chapter),
                          data={"execution_seconds": manifest["chapters"][chapter]["seconds"]}),
            check_validity=False, overwrite=True)
    print(f"execute_chapters: jupyter-cache for {len(executed)} chapters in {dest}")
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", default=str(myst_project.ROOT),
                        help="project folder holding myst.yml and book/ (default: this repo)")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="execute the chapters into OUT")
    p.add_argument("out")
    p.add_argument("chapters", nargs="*", help="chapter files (default: myst.yml's chapters)")
    p.add_argument("--jobs", type=int, default=int(os.environ.get("AOBOOK_JOBS", 0)) or None,
                   help="chapters at a time (default: $AOBOOK_JOBS or the usable cores)")
    p.add_argument("--timeout", type=int, default=CELL_TIMEOUT, help="seconds per cell")
    p.add_argument("--twice", action="store_true",
                   default=os.environ.get("AOBOOK_TWICE", "0") == "1",
                   help="execute every chapter a second time and fail where its figures "
                        "differ (default: $AOBOOK_TWICE=1)")
    p = sub.add_parser("myst-cache", help="write OUT's outputs as mystmd's execution cache")
    p.add_argument("out")
    p.add_argument("dest")
    p = sub.add_parser("jupyter-cache", help="write OUT's outputs as a jupyter-cache for myst-nb")
    p.add_argument("out")
    p.add_argument("dest")
    args = parser.parse_args(argv)
    myst_project.set_root(args.root)
    problems = myst_project.check(myst_project.load())
    if problems:
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return 1
    return {"run": cmd_run, "myst-cache": cmd_myst_cache,
            "jupyter-cache": cmd_jupyter_cache}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
