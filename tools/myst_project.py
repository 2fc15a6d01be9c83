#!/usr/bin/env python3
"""Everything the book's build derives from ``myst.yml``, the one source of the book.

``myst.yml`` (Jupyter Book 2) holds the table of contents, title, authors, numbering and
the shared LaTeX macros. This tool reads it and derives what the other builders need,
so that nothing is written twice:

``check``
    Check the table of contents: every listed file exists, and every chapter file under
    ``book/`` is listed (an unlisted chapter would never be built or tested). Check
    that each code cell's ``:label:`` and ``:caption:`` read the same to all three tools.
``chapters``
    Print the chapter files (the toc entries that hold code cells), one a line.
``sphinx-conf OUT [--stored-outputs CACHE]``
    Write ``OUT/conf.py`` and ``OUT/_sphinx_toc.yml`` for the offline Sphinx book
    (myst-nb + sphinx-book-theme + sphinx-mathjax-offline + sphinxcontrib-bibtex), to
    be run as ``sphinx-build -c OUT book HTML``. myst-nb executes every chapter, or,
    with ``--stored-outputs``, shows the outputs that ``tools/execute_chapters.py``
    stored in the jupyter-cache ``CACHE`` and executes nothing.
``lab-config OUT``
    Write what JupyterLab (``make lab``, started by ``tools/lab.py``) takes from
    ``myst.yml``: ``OUT/settings/overrides.json`` (the chapters open as Jupytext
    notebooks; no news or update checks) and ``OUT/frontmatter.json``, the MyST page
    frontmatter (the shared LaTeX macros) that ``tools/lab.py`` puts at the top of each
    notebook's first Markdown cell as it opens, where the ``jupyterlab-myst`` extension
    reads it (it reads neither ``myst.yml`` nor notebook metadata).
``offline-copy DEST``
    Copy the project (``myst.yml`` and ``book/``) to ``DEST`` with ``site.template``
    pointing at the local minimal template ``book/_templates/site``, so that
    ``myst build --site`` runs offline. jupyter-book 2.1.7's CLI has no ``--config``.

Run it with the project's Python: ``.venv/bin/python tools/myst_project.py check``.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
BOOK = ROOT / "book"
LOCAL_TEMPLATE = "book/_templates/site"
#: Folders under book/ that hold no chapters.
NON_CHAPTER_DIRS = {"_templates", "_build", "_static", ".ipynb_checkpoints"}


def set_root(root):
    """Use the project in ``root`` (default: this repository) instead."""
    global ROOT, BOOK
    ROOT = Path(root).resolve()
    BOOK = ROOT / "book"


def load():
    """Return the parsed ``myst.yml`` of the project."""
    with open(ROOT / "myst.yml", encoding="utf-8") as f:
        return yaml.safe_load(f)


def toc_files(entries):
    """Flatten the myst.yml toc into its ``file`` entries, in reading order."""
    out = []
    for entry in entries or []:
        if "file" in entry:
            out.append(entry["file"])
        out.extend(toc_files(entry.get("children")))
    return out


def is_notebook(path):
    """True when a MyST file has a jupytext/kernelspec front matter (a chapter)."""
    text = Path(path).read_text(encoding="utf-8")
    if not text.startswith("---"):
        return False
    front = text.split("---", 2)[1]
    return "kernelspec" in front


def check(project):
    """Return a list of problems with the toc (empty when it is consistent)."""
    problems = []
    files = toc_files(project["project"].get("toc"))
    if not files or files[0] != "book/index.md":
        problems.append("myst.yml: the toc must start with `- file: book/index.md`")
    for f in files:
        if not f.startswith("book/") or not f.endswith(".md"):
            problems.append(f"myst.yml lists {f}: chapters are book/<slug>.md files")
        elif not (ROOT / f).is_file():
            problems.append(f"myst.yml lists {f}, which does not exist")
    listed = set(files)
    for path in sorted(BOOK.rglob("*.md")):
        rel = path.relative_to(ROOT).as_posix()
        if set(path.relative_to(BOOK).parts[:-1]) & NON_CHAPTER_DIRS:
            continue
        if rel not in listed:
            problems.append(f"{rel} is not listed in myst.yml's toc (add `- file: {rel}`)")
    if len(listed) != len(files):
        problems.append("myst.yml lists a file twice")
    for f in files:
        if (ROOT / f).is_file():
            problems.extend(lint_cell_options(ROOT / f))
            problems.extend(lint_cell_ends(ROOT / f))
    return problems


def lint_cell_ends(path):
    """Code cells whose last line before the closing fence is blank.

    jupytext drops the blank lines that end a code cell, mystmd keeps them, so the two
    read different sources and Jupyter Book 2's execution cache, keyed on the source,
    matches no stored execution of such a cell.
    """
    problems = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    rel = Path(path).resolve().relative_to(ROOT).as_posix()
    fence = None
    for i, line in enumerate(lines):
        if fence is None:
            opening = _CODE_CELL.match(line)
            fence = opening.group(1) if opening else None
        elif line.strip() == fence:
            if not lines[i - 1].strip():
                problems.append(f"{rel}:{i}: a code cell ends with a blank line before its closing fence "
                                "(jupytext and mystmd read it differently, so no cached execution matches it)")
            fence = None
    return problems


_CODE_CELL = re.compile(r"^(`{3,}|~{3,})\{code-cell\}")
_CELL_OPTION = re.compile(r"^:(?P<key>[\w-]+):[ \t]*(?P<value>.*)$")


def lint_cell_options(path):
    """Problems with the ``:label:`` and ``:caption:`` options of a chapter's code cells.

    jupytext and myst-nb read ``:key: value`` options as YAML, mystmd as plain text, so
    a value must read the same both ways: no ``": "`` or ``" #"`` inside, no leading
    quote, bracket, brace, backtick or other YAML indicator, and one line.
    """
    problems = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    rel = Path(path).resolve().relative_to(ROOT).as_posix()
    for i, line in enumerate(lines):
        if not _CODE_CELL.match(line):
            continue
        for j in range(i + 1, len(lines)):
            option = _CELL_OPTION.match(lines[j])
            if not option:
                break
            key, value = option["key"], option["value"].strip()
            if key not in ("label", "caption"):
                continue
            try:
                parsed = yaml.safe_load(f"{key}: {value}")
                same = isinstance(parsed, dict) and str(parsed.get(key)) == value
            except yaml.YAMLError:
                same = False
            if not same or not value:
                problems.append(
                    f"{rel}:{j + 1}: the code cell's :{key}: must read the same as YAML "
                    "(jupytext, myst-nb) and as text (mystmd): no ': ' or ' #' in it, and "
                    "no leading quote, bracket, brace, backtick or other YAML indicator")
    return problems


def chapters(project):
    """The toc files that are notebooks (have code cells to execute)."""
    return [f for f in toc_files(project["project"].get("toc"))
            if (ROOT / f).is_file() and is_notebook(ROOT / f)]


# --- the Sphinx book ------------------------------------------------------------------

def _docname(file):
    """``book/latency.md`` -> ``latency`` (Sphinx docnames are relative to book/)."""
    return Path(file).relative_to("book").with_suffix("").as_posix()


def _sphinx_entries(entries):
    out = []
    for entry in entries:
        if "file" in entry:
            item = {"file": _docname(entry["file"])}
            if entry.get("title"):
                item["title"] = entry["title"]
            if entry.get("children"):
                item["subtrees"] = [{"entries": _sphinx_entries(entry["children"])}]
            out.append(item)
        elif "url" in entry:
            out.append({"url": entry["url"], "title": entry.get("title", entry["url"])})
    return out


def sphinx_toc(project):
    """The sphinx-external-toc dict equivalent to myst.yml's toc.

    Top-level files after the index form one numbered subtree; a myst.yml group
    (``- title: ...`` with ``children``) becomes a subtree captioned with its title.
    """
    toc = project["project"]["toc"]
    root = _docname(toc[0]["file"])
    subtrees, loose = [], []
    for entry in toc[1:]:
        if "file" in entry or "url" in entry:
            loose.extend(_sphinx_entries([entry]))
        else:
            if loose:
                subtrees.append({"numbered": True, "hidden": False, "entries": loose})
                loose = []
            subtrees.append({"caption": entry.get("title", ""), "numbered": True, "hidden": False,
                             "entries": _sphinx_entries(entry.get("children", []))})
    if loose:
        subtrees.append({"caption": "Chapters", "numbered": True, "hidden": False,
                         "entries": loose})
    return {"root": root, "subtrees": subtrees}


def mathjax_macros(project):
    """myst.yml ``math:`` macros as MathJax 3 ``tex.macros`` (with argument counts)."""
    macros = {}
    for name, body in (project["project"].get("math") or {}).items():
        if isinstance(body, dict):  # mystmd's long form {macro: ..., description: ...}
            body = body.get("macro", "")
        n_args = max([int(n) for n in re.findall(r"#(\d)", body)] or [0])
        key = name.lstrip("\\")
        macros[key] = [body, n_args] if n_args else body
    return macros


CONF_TEMPLATE = r'''
# Generated by tools/myst_project.py from myst.yml: do not edit, edit myst.yml.
# The offline HTML book: Sphinx + myst-nb (every chapter executed, a failing cell
# fails the build, or the outputs of one earlier execution shown) + sphinx-book-theme
# + sphinx-mathjax-offline + sphinxcontrib-bibtex.
import re

project = @TITLE@
author = @AUTHOR@
copyright = @COPYRIGHT@

extensions = [
    "myst_nb",
    "sphinx_external_toc",
    "sphinxcontrib.bibtex",
    "sphinx-mathjax-offline",
]

external_toc_path = @TOC_PATH@
external_toc_exclude_missing = False
exclude_patterns = ["_templates", "_build", "_static", "**.ipynb_checkpoints", "**.ipynb"]

# The MyST subset that both mystmd (Jupyter Book 2) and myst-nb accept.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_dmath_double_inline = True

# Execution. Without stored outputs (`make book`): always from scratch (caches key on
# the cell text only, not on the aobook code or on AOBOOK_QUICK, so a cached output
# could be stale), in a temporary folder so that chapters cannot depend on or write to
# the source tree. With stored outputs (`make test`: tools/execute_chapters.py has
# executed every chapter once and written them as a jupyter-cache), myst-nb takes each
# chapter's outputs from that cache, and a chapter whose code matches none there is an
# error (see _require_stored_outputs) rather than executed a second time.
_STORED_OUTPUTS = @STORED_OUTPUTS@
if _STORED_OUTPUTS:
    nb_execution_mode = "cache"
    nb_execution_cache_path = _STORED_OUTPUTS
else:
    nb_execution_mode = "force"
nb_execution_raise_on_error = False  # reported as a warning; -W fails the build
nb_execution_show_tb = True
nb_execution_timeout = @TIMEOUT@
nb_execution_in_temp = True
nb_merge_streams = True

numfig = True
numfig_secnum_depth = 1
math_numfig = True
math_eqref_format = "({number})"

bibtex_bibfiles = @BIBFILES@
bibtex_default_style = "plain"
bibtex_reference_style = "author_year"
# Citations are per-page footnotes ({footcite}); their markers are numbers.

mathjax3_config = {"tex": {"macros": @MACROS@}}

html_theme = "sphinx_book_theme"
html_title = project
html_theme_options = {
    "home_page_in_toc": True,
    "show_navbar_depth": 1,
    "use_download_button": False,
    "use_fullscreen_button": False,
    "use_repository_button": False,
}
html_last_updated_fmt = None
html_copy_source = False

# --- MyST constructs that mystmd writes one way and myst-nb another ------------------
# 1. A figure made by a code cell is captioned, in the chapters, with mystmd's
#    code-cell options `:label: fig-...` and `:caption: ...`. myst-nb reads a figure's
#    caption and name from `mystnb: figure:` metadata instead, so each such option
#    block is rewritten into that form before myst-nb parses the page.
# 2. mystmd lists each page's references at its end by itself. Here the {cite} roles
#    become sphinxcontrib-bibtex's per-page {footcite} ones, and a {footbibliography}
#    is appended to every page that cites (global {bibliography} directives on several
#    pages would warn about duplicate citations).
_FENCE = re.compile(r"^(?P<fence>`{3,}|~{3,})\{code-cell\}[^\n]*\n", re.M)
_OPTION = re.compile(r"^:(?P<key>[\w-]+):[ \t]*(?P<value>.*)$")


def _quote(text):
    return "'" + text.replace("'", "''") + "'"


def _rewrite_cell_options(text):
    out, pos = [], 0
    for match in _FENCE.finditer(text):
        start = match.end()
        lines, end = [], start
        while True:
            nl = text.find("\n", end)
            line = text[end:] if nl < 0 else text[end:nl]
            opt = _OPTION.match(line)
            if not opt:
                break
            lines.append((opt["key"], opt["value"].strip()))
            end = len(text) if nl < 0 else nl + 1
        options = dict(lines)
        if "caption" not in options:
            continue
        yaml_lines = ["---"]
        for key, value in lines:
            if key in ("label", "caption"):
                continue
            yaml_lines.append(f"{key}: {value}")
        yaml_lines.append("mystnb:")
        yaml_lines.append("  figure:")
        if "label" in options:
            yaml_lines.append(f"    name: {options['label']}")
        yaml_lines.append(f"    caption: {_quote(options['caption'])}")
        yaml_lines.append("---")
        out.append(text[pos:start])
        out.append("\n".join(yaml_lines) + "\n")
        pos = end
    out.append(text[pos:])
    return "".join(out)


_CITE = re.compile(r"\{cite(?P<kind>:[a-z]+)?\}`")


def _source_read(app, docname, source):
    text = _rewrite_cell_options(source[0])
    text, n_cites = _CITE.subn(lambda m: "{footcite" + (m["kind"] or ":p") + "}`", text)
    if n_cites:
        text += "\n\n```{rubric} References\n```\n\n```{footbibliography}\n```\n"
    source[0] = text
    if _STORED_OUTPUTS and app is not None:
        _require_stored_outputs(app, docname, text)


def _require_stored_outputs(app, docname, text):
    """Stop the build if myst-nb would have to execute a chapter (no stored outputs match).

    The chapter is read here exactly as myst-nb reads it next, and looked up in the
    jupyter-cache by the same key (its code cells' source and metadata, its kernelspec).
    """
    from myst_nb.core.read import is_myst_markdown_notebook, read_myst_markdown_notebook

    if not is_myst_markdown_notebook(text):
        return
    from jupyter_cache import get_cache
    from sphinx.errors import ExtensionError

    notebook = read_myst_markdown_notebook(text, config=app.env.myst_config,
                                           add_source_map=True,
                                           path=str(app.env.doc2path(docname)))
    try:
        get_cache(_STORED_OUTPUTS).match_cache_notebook(notebook)
    except KeyError:
        raise ExtensionError(
            f"{docname}: no stored execution in {_STORED_OUTPUTS} matches this chapter's "
            "code; execute the chapters again (tests/run_chapters.sh) instead of letting "
            "the Sphinx build execute it") from None


def setup(app):
    app.connect("source-read", _source_read)
'''


def write_sphinx_conf(project, out, timeout=1800, stored_outputs=None):
    """Write conf.py and the toc for the Sphinx book into ``out``; return ``out``.

    With ``stored_outputs`` (a jupyter-cache folder written by
    ``tools/execute_chapters.py jupyter-cache``) the book shows the outputs stored there
    and executes nothing; without it, myst-nb executes every chapter.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    toc_path = out / "_sphinx_toc.yml"
    with open(toc_path, "w", encoding="utf-8") as f:
        f.write("# Generated by tools/myst_project.py from myst.yml: do not edit.\n")
        yaml.safe_dump(sphinx_toc(project), f, sort_keys=False)
    meta = project["project"]
    authors = ", ".join(a["name"] if isinstance(a, dict) else str(a)
                        for a in meta.get("authors", [])) or "aobook"
    bibfiles = [str((ROOT / b).resolve()) for b in meta.get("bibliography", [])]
    values = {"TITLE": meta["title"], "AUTHOR": authors, "COPYRIGHT": authors,
              "TOC_PATH": str(toc_path.resolve()), "TIMEOUT": int(timeout),
              "BIBFILES": bibfiles, "MACROS": mathjax_macros(project),
              "STORED_OUTPUTS": str(Path(stored_outputs).resolve()) if stored_outputs else None}
    conf = CONF_TEMPLATE
    for key, value in values.items():
        conf = conf.replace(f"@{key}@", repr(value))
    (out / "conf.py").write_text(conf, encoding="utf-8")
    return out


# --- JupyterLab -----------------------------------------------------------------------

#: JupyterLab settings of ``make lab``: MyST chapters (.md) open as Jupytext notebooks
#: (double-click); no autosave, because jupytext writes a saved chapter back in its own
#: style (the code cells' ``:label:``/``:caption:`` options as YAML blocks, expanded
#: front matter) and a notebook is "modified" as soon as its kernel starts, so autosave
#: would rewrite every chapter merely opened (saving stays explicit); and the lab neither
#: fetches news nor checks for updates (offline).
LAB_SETTINGS = {
    "@jupyterlab/docmanager-extension:plugin": {
        "defaultViewers": {"markdown": "Jupytext Notebook", "myst": "Jupytext Notebook"},
        "autosave": False},
    "@jupyterlab/apputils-extension:notification": {
        "checkForUpdates": False, "fetchNews": "false"},
}


def lab_frontmatter(project):
    """The MyST page frontmatter that JupyterLab needs from myst.yml: its ``math:`` macros.

    jupyterlab-myst takes a notebook's frontmatter from a YAML block at the top of its
    first Markdown cell only; the macros are given in myst.yml's own form
    (``'\\sigBW': '\\sigma_{...}'``, arguments as ``#1``), which page frontmatter shares.
    """
    math = project["project"].get("math") or {}
    return {"math": dict(math)} if math else {}


def write_lab_config(project, out):
    """Write ``out/settings/overrides.json`` and ``out/frontmatter.json``; return ``out``."""
    out = Path(out)
    (out / "settings").mkdir(parents=True, exist_ok=True)
    (out / "settings" / "overrides.json").write_text(
        json.dumps(LAB_SETTINGS, indent=1) + "\n", encoding="utf-8")
    (out / "frontmatter.json").write_text(
        json.dumps(lab_frontmatter(project), indent=1, ensure_ascii=False) + "\n",
        encoding="utf-8")
    return out


# --- the offline myst build -----------------------------------------------------------

def offline_copy(project, dest):
    """Copy myst.yml and book/ to ``dest`` with the local site template; return dest."""
    dest = Path(dest)
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    shutil.copytree(BOOK, dest / "book",
                    ignore=shutil.ignore_patterns("_build", ".ipynb_checkpoints", "*.ipynb"))
    offline = json.loads(json.dumps(project))  # a deep copy
    offline.setdefault("site", {})["template"] = LOCAL_TEMPLATE
    offline["site"].pop("options", None)  # theme options the minimal template lacks
    with open(dest / "myst.yml", "w", encoding="utf-8") as f:
        f.write("# Generated by tools/myst_project.py offline-copy from ../myst.yml.\n")
        yaml.safe_dump(offline, f, sort_keys=False, allow_unicode=True)
    return dest


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", default=str(ROOT),
                        help="project folder holding myst.yml and book/ (default: this repo)")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("check", help="check myst.yml's toc against book/")
    sub.add_parser("chapters", help="print the chapter files, one a line")
    p = sub.add_parser("sphinx-conf", help="write conf.py and the toc for Sphinx")
    p.add_argument("out")
    p.add_argument("--timeout", type=int, default=1800, help="seconds per cell")
    p.add_argument("--stored-outputs", default=None, metavar="CACHE",
                   help="show the outputs stored in this jupyter-cache (written by "
                        "tools/execute_chapters.py) instead of executing the chapters")
    p = sub.add_parser("lab-config", help="write JupyterLab's settings and frontmatter")
    p.add_argument("out")
    p = sub.add_parser("offline-copy", help="copy the project with the local template")
    p.add_argument("dest")
    args = parser.parse_args(argv)

    set_root(args.root)
    project = load()
    problems = check(project)
    if problems:
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return 1
    if args.command == "chapters":
        print("\n".join(chapters(project)))
    elif args.command == "sphinx-conf":
        print(write_sphinx_conf(project, args.out, args.timeout, args.stored_outputs))
    elif args.command == "lab-config":
        print(write_lab_config(project, args.out))
    elif args.command == "offline-copy":
        print(offline_copy(project, args.dest))
    return 0


if __name__ == "__main__":
    sys.exit(main())
