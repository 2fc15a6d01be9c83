#!/usr/bin/env python3
"""JupyterLab on the book's chapters, as ``make lab`` and ``tests/test_lab.py`` start it.

The one place where the lab's settings live, so that the test cannot drift from what a
reader gets::

    .venv/bin/python tools/lab.py [JUPYTER-LAB-OPTIONS ...]

writes ``_build/lab`` from ``myst.yml`` (``tools/myst_project.py lab-config``), empties
the lab's workspaces there (every start is a fresh workspace) and runs ``jupyter lab``
in this process with

- jupytext's contents manager, so that the MyST chapters ``book/*.md`` open as notebooks
  (double-click; saving writes the ``.md`` back, no ``.ipynb`` is made), extended by
  :class:`BookContentsManager` below, which hands the MyST page frontmatter derived from
  ``myst.yml`` (the shared LaTeX macros) to the ``jupyterlab-myst`` extension;
- the ``jupyterlab-myst`` extension (environment.txt), which renders the Markdown cells
  as MyST: admonitions, roles, citations, labelled equations, the macros;
- ``book/`` as the root folder, the settings of ``_build/lab/settings/overrides.json``,
  and the first chapter opened at the URL it prints, ``.../lab/tree/<chapter>.md``;
- no browser opened, and ``--allow-root`` when run as root.

``--lab-dir DIR`` writes the settings and the workspaces to ``DIR`` instead of
``_build/lab`` (the test uses its own); any other option is passed on to ``jupyter lab``,
replacing this script's default for the same option (``--port=8890``,
``--IdentityProvider.token=...``, ``--ServerApp.open_browser=True``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
from pathlib import Path

import yaml

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parent
LAB_DIR = ROOT / "_build" / "lab"
sys.path.insert(0, str(TOOLS))
import myst_project  # noqa: E402
from jupytext import TextFileContentsManager  # noqa: E402
from traitlets import Unicode  # noqa: E402

#: The comment that marks the frontmatter block added on opening; it is removed on saving.
MARKER = "# myst.yml's frontmatter, added by tools/lab.py for JupyterLab; not saved"
_ADDED = re.compile(r"\A---\n" + re.escape(MARKER) + r"\n(?:.*\n)*?---\n\n?")


def frontmatter_block(frontmatter):
    """The YAML block that jupyterlab-myst reads at the top of a first Markdown cell."""
    if not frontmatter:
        return ""
    body = yaml.safe_dump(frontmatter, sort_keys=False, allow_unicode=True, width=1000)
    return f"---\n{MARKER}\n{body}---\n\n"


def _source(cell):
    source = cell.get("source", "")
    return "".join(source) if isinstance(source, list) else source


def _first_markdown(notebook):
    return next((c for c in notebook.get("cells", []) if c.get("cell_type") == "markdown"),
                None)


def add_frontmatter(notebook, block):
    """Put ``block`` at the top of the notebook's first Markdown cell (in place).

    jupyterlab-myst takes a notebook's frontmatter (``math:`` macros, numbering, ...)
    from a YAML block at the top of its first Markdown cell only, not from myst.yml nor
    from the notebook's metadata. A cell that already starts with one is left alone.
    """
    cell = _first_markdown(notebook)
    if block and cell is not None and not _source(cell).startswith("---\n"):
        cell["source"] = block + _source(cell)
    return notebook


def remove_frontmatter(notebook):
    """Undo :func:`add_frontmatter` (in place), so that it never reaches the chapter."""
    cell = _first_markdown(notebook)
    if cell is not None:
        source = _source(cell)
        stripped = _ADDED.sub("", source, count=1)
        if stripped != source:
            cell["source"] = stripped
    return notebook


class BookContentsManager(TextFileContentsManager):
    """jupytext's contents manager, plus myst.yml's frontmatter for jupyterlab-myst.

    A notebook opened from a text file gets the frontmatter of ``frontmatter_file``
    (written from myst.yml by ``tools/myst_project.py lab-config``) at the top of its
    first Markdown cell; saving removes it again, so the chapter on disk is unchanged.
    """

    frontmatter_file = Unicode("", config=True,
                               help="JSON file of the MyST frontmatter to add (myst.yml's)")

    def _block(self):
        if not self.frontmatter_file:
            return ""
        with open(self.frontmatter_file, encoding="utf-8") as f:
            return frontmatter_block(json.load(f))

    def get(self, path, content=True, type=None, format=None, **kwargs):
        model = super().get(path, content=content, type=type, format=format, **kwargs)
        if (content and model.get("type") == "notebook" and model.get("content")
                and not path.endswith(".ipynb")):
            add_frontmatter(model["content"], self._block())
        return model

    def save(self, model, path=""):
        if model.get("type") == "notebook" and model.get("content"):
            content = json.loads(json.dumps(model["content"]))  # a copy, edited below
            model = dict(model, content=remove_frontmatter(content))
        return super().save(model, path)


def lab_arguments(project, lab_dir=LAB_DIR):
    """The ``jupyter lab`` options of the book (after writing ``lab_dir`` from myst.yml)."""
    lab_dir = Path(lab_dir).resolve()
    myst_project.write_lab_config(project, lab_dir)
    workspaces = lab_dir / "workspaces"
    shutil.rmtree(workspaces, ignore_errors=True)
    workspaces.mkdir(parents=True)
    first = Path(myst_project.chapters(project)[0]).relative_to("book").as_posix()
    args = [
        "--ServerApp.open_browser=False",
        "--ServerApp.contents_manager_class=lab.BookContentsManager",
        f"--BookContentsManager.frontmatter_file={lab_dir / 'frontmatter.json'}",
        f"--ServerApp.root_dir={myst_project.BOOK}",
        f"--LabApp.app_settings_dir={lab_dir / 'settings'}",
        f"--LabApp.workspaces_dir={workspaces}",
        f"--LabApp.default_url=/lab/tree/{first}",
    ]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        args.append("--allow-root")
    return args


def merge_arguments(defaults, given):
    """``defaults`` then ``given``, less each default whose option ``given`` sets too.

    traitlets refuses an option given twice, so a given one replaces the default.
    """
    keys = {arg.split("=", 1)[0] for arg in given if arg.startswith("--")}
    return [arg for arg in defaults if arg.split("=", 1)[0] not in keys] + list(given)


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], allow_abbrev=False,
        epilog="Any other option is passed on to jupyter lab.")
    parser.add_argument("--lab-dir", default=str(LAB_DIR),
                        help="folder for the lab's settings, frontmatter and workspaces "
                             "(default: _build/lab)")
    args, jupyter_args = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    # The contents manager is named by module path (lab.BookContentsManager): make this
    # script that module rather than a second copy of it.
    if __name__ == "__main__":
        sys.modules.setdefault("lab", sys.modules[__name__])
    project = myst_project.load()
    problems = myst_project.check(project)
    if problems:
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return 1
    from jupyterlab.labapp import LabApp

    LabApp.launch_instance(argv=merge_arguments(lab_arguments(project, args.lab_dir),
                                                jupyter_args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
