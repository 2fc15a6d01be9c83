"""A chapter run in JupyterLab as a reader runs it: ``make lab``, in headless Chromium.

JupyterLab is started by ``tools/lab.py``, the script behind ``make lab`` (same
settings: jupytext's contents manager with myst.yml's frontmatter added, the
jupyterlab-myst extension, ``book/`` as root), on a free loopback port with a random
token, with its settings and workspaces in a temporary folder, and stopped by its PID
at the end. The only option added is ``--LabApp.expose_app_in_browser=True``, so that
the test can run cells through the lab's own commands (what Shift+Enter does).

Headless Chromium (``tests/test_browser.py``'s DevTools-over-a-pipe driver) opens the
lab's start page, which must show the first chapter, ``book/latency.md``, as a notebook
with a Python kernel; the test runs its cells up to the second code cell and checks
what a reader sees:

- the admonition is rendered by jupyterlab-myst as an admonition (``aside``), not text;
- the maths is typeset, with no MathJax (``mjx-merror``), KaTeX or MyST maths error on
  the page: the book's own macros (myst.yml's ``math:``) reach JupyterLab;
- the citations are rendered as citations (their keys; jupyterlab-myst 2.x reads no
  bibliography), not as literal ``{cite}`` roles, and the labelled equation is numbered;
- the first two code cells ran in the kernel and show their printed output.

A screenshot is written to ``_build/lab/screenshots/latency.png``. The test is skipped
when Chromium is absent, except under CI (``CI`` set), where that is a failure. The unit
tests at the top (the frontmatter added on opening never reaches a saved chapter) need
no browser.
"""

from __future__ import annotations

import base64
import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import lab  # noqa: E402
import myst_project  # noqa: E402
from test_browser import browser  # noqa: E402,F401 - the Chromium fixture (skip/fail rules)
from with_jupyter_server import free_port, stop, wait_ready  # noqa: E402

CHAPTER = "book/latency.md"
SCREENSHOTS = ROOT / "_build" / "lab" / "screenshots"
TIMEOUT = 90.0  # s, for the lab to show the chapter and for the cells to run


# --- the frontmatter that tools/lab.py adds (no browser) --------------------------------

def test_lab_frontmatter_is_myst_yml_math():
    project = myst_project.load()
    assert myst_project.lab_frontmatter(project) == {"math": project["project"]["math"]}
    assert "\\sigBW" in myst_project.lab_frontmatter(project)["math"]


def test_lab_config_sets_the_jupytext_viewer_and_no_autosave(tmp_path):
    myst_project.write_lab_config(myst_project.load(), tmp_path)
    settings = json.loads((tmp_path / "settings" / "overrides.json").read_text())
    docmanager = settings["@jupyterlab/docmanager-extension:plugin"]
    assert docmanager["defaultViewers"]["markdown"] == "Jupytext Notebook"
    assert docmanager["autosave"] is False
    assert json.loads((tmp_path / "frontmatter.json").read_text())["math"]


def test_make_lab_starts_tools_lab_py():
    recipe = (ROOT / "Makefile").read_text().split("\nlab:", 1)[1].split("\n\n", 1)[0]
    assert "tools/lab.py" in recipe, "make lab must start JupyterLab through tools/lab.py"


def test_merge_arguments_lets_a_given_option_replace_the_default():
    merged = lab.merge_arguments(["--A.x=1", "--B.y=2"], ["--A.x=3", "--port=5"])
    assert merged == ["--B.y=2", "--A.x=3", "--port=5"]


def _saved(tmp_path, name, frontmatter):
    """Open book/latency.md through BookContentsManager as a notebook and save it."""
    folder = tmp_path / name
    folder.mkdir()
    shutil.copy(ROOT / CHAPTER, folder / "chapter.md")
    (folder / "frontmatter.json").write_text(json.dumps(frontmatter))
    manager = lab.BookContentsManager(root_dir=str(folder),
                                      frontmatter_file=str(folder / "frontmatter.json"))
    model = manager.get("chapter.md", type="notebook")
    first = next(c for c in model["content"]["cells"] if c["cell_type"] == "markdown")
    opened = first["source"]
    manager.save({"type": "notebook", "format": "json",
                  "content": json.loads(json.dumps(model["content"]))}, "chapter.md")
    return opened, (folder / "chapter.md").read_text(encoding="utf-8")


def test_the_added_frontmatter_is_in_the_notebook_but_never_saved(tmp_path):
    frontmatter = myst_project.lab_frontmatter(myst_project.load())
    opened, saved = _saved(tmp_path, "with", frontmatter)
    assert opened.startswith(lab.frontmatter_block(frontmatter))
    assert "\\sigBW" in opened.split("\n---\n", 1)[0]
    _, saved_plain = _saved(tmp_path, "without", {})
    assert lab.MARKER not in saved
    assert saved == saved_plain, "saving wrote the added frontmatter into the chapter"


def test_a_first_cell_with_its_own_frontmatter_is_left_alone():
    notebook = {"cells": [{"cell_type": "raw", "source": "---\nx: 1\n---"},
                          {"cell_type": "markdown", "source": "---\ntitle: T\n---\n# T"}]}
    lab.add_frontmatter(notebook, lab.frontmatter_block({"math": {"\\a": "b"}}))
    assert notebook["cells"][1]["source"] == "---\ntitle: T\n---\n# T"
    assert lab.remove_frontmatter(notebook)["cells"][1]["source"] == "---\ntitle: T\n---\n# T"


# --- the chapter in JupyterLab, in headless Chromium -----------------------------------

@pytest.fixture(scope="module")
def jupyterlab(browser, tmp_path_factory):  # noqa: F811 - browser first: it may skip
    """JupyterLab as `make lab` starts it, on a free port with a token: (url, token)."""
    folder = tmp_path_factory.mktemp("lab")
    port, token = free_port(), secrets.token_hex(16)
    env = dict(os.environ, JUPYTERLAB_SETTINGS_DIR=str(folder / "user-settings"))
    log = open(folder / "server.log", "w")
    server = subprocess.Popen(
        [sys.executable, str(ROOT / "tools" / "lab.py"), f"--lab-dir={folder / 'lab'}",
         "--ServerApp.ip=127.0.0.1", f"--ServerApp.port={port}",
         f"--IdentityProvider.token={token}", "--LabApp.expose_app_in_browser=True"],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_ready(url, token, server)
        yield url, token
    finally:
        stop(server)
        log.close()
        if server.returncode not in (0, -15, 143):
            print((folder / "server.log").read_text(), file=sys.stderr)


class Page:
    """One Chromium tab, driven over the browser fixture's DevTools connection."""

    def __init__(self, chromium):
        self.chromium = chromium
        self.target = chromium.send("Target.createTarget", url="about:blank")["targetId"]
        self.session = chromium.send("Target.attachToTarget", targetId=self.target,
                                     flatten=True)["sessionId"]
        chromium.send("Page.enable", session=self.session)

    def navigate(self, url):
        self.chromium.send("Page.navigate", session=self.session, url=url)

    def evaluate(self, expression):
        result = self.chromium.send("Runtime.evaluate", session=self.session,
                                    expression=expression, awaitPromise=True,
                                    returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"in the page: {result['exceptionDetails']}")
        value = result["result"].get("value")
        return json.loads(value) if isinstance(value, str) else value

    def wait_for(self, expression, what, timeout=TIMEOUT):
        """Evaluate ``expression`` (JSON text or null) until it is truthy; return it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value and (not isinstance(value, dict) or value.get("done", True)):
                return value
            time.sleep(0.25)
        raise TimeoutError(f"after {timeout:.0f} s, {what}; last state: {value}")

    def settle(self, expression, ready, timeout=20.0):
        """Evaluate ``expression`` until ``ready(value)`` or ``timeout`` s; return the last value.

        For what a test then judges itself: a value that never settles is returned as it
        stands, so that the assertion that reads it says what was wrong.
        """
        deadline = time.monotonic() + timeout
        value = self.evaluate(expression)
        while not ready(value) and time.monotonic() < deadline:
            time.sleep(0.25)
            value = self.evaluate(expression)
        return value

    def screenshot(self, path):
        shot = self.chromium.send("Page.captureScreenshot", session=self.session,
                                  format="png")
        Path(path).write_bytes(base64.b64decode(shot["data"]))

    def close(self):
        self.chromium.send("Target.closeTarget", targetId=self.target)


#: The open notebook, once the lab shows it with its kernel idle and its cells rendered.
NOTEBOOK_STATE = r"""
(() => {
  const app = window.jupyterapp;
  const panel = app && app.shell.currentWidget;
  if (!panel || !panel.context || !panel.sessionContext || !panel.content) return null;
  const kernel = panel.sessionContext.session && panel.sessionContext.session.kernel;
  const opened = [...app.shell.widgets("main")].map((w) => w.context && w.context.path);
  return JSON.stringify({
    path: panel.context.path, opened: opened, url: location.pathname,
    kernel: kernel ? kernel.status : null, kernel_name: kernel ? kernel.name : null,
    rendered: panel.content.node.querySelectorAll(".jp-MarkdownCell .jp-RenderedMySTMarkdown, "
                                                  + ".jp-MarkdownCell aside").length,
    done: !!kernel && kernel.status === "idle" && panel.context.isReady
          && !!panel.content.node.querySelector(".jp-MarkdownCell aside"),
  });
})()
"""

#: Run the cells from the first through the second code cell, as Shift+Enter does.
RUN_CELLS = r"""
(async () => {
  const app = window.jupyterapp;
  const notebook = app.shell.currentWidget.content;
  const code = notebook.widgets.map((c, i) => [c.model.type, i])
                               .filter(([type]) => type === "code").map(([, i]) => i);
  notebook.activeCellIndex = 0;
  notebook.deselectAll();
  window.__aobookRun = {done: false, error: null};
  (async () => {
    for (let i = 0; i <= code[1]; i++) {
      await app.commands.execute("notebook:run-cell-and-select-next");
    }
  })().then(() => { window.__aobookRun.done = true; },
            (e) => { window.__aobookRun.error = String(e); window.__aobookRun.done = true; });
  return JSON.stringify(code.slice(0, 2));
})()
"""

#: The code cells' execution counts and printed outputs; done once each output is rendered
#: (the DOM can lag the model on a loaded machine).
OUTPUTS = r"""
((indices) => {
  const notebook = window.jupyterapp.shell.currentWidget.content;
  const cells = indices.map((i) => {
    const cell = notebook.widgets[i], area = cell.node.querySelector(".jp-OutputArea");
    return {count: cell.model.executionCount, outputs: cell.model.outputs.length,
            text: area ? area.innerText : ""};
  });
  return JSON.stringify({cells: cells, run: window.__aobookRun,
                         done: window.__aobookRun.done
                               && cells.every((c) => c.count && c.outputs && c.text.trim())});
})(%s)
"""

#: What a reader sees in the rendered Markdown cells.
REPORT = r"""
(() => {
  const notebook = window.jupyterapp.shell.currentWidget.content;
  notebook.activeCellIndex = 0;
  notebook.scrollToItem(0, "start");
  const markdown = [...notebook.node.querySelectorAll(".jp-MarkdownCell")];
  const text = markdown.map((c) => c.innerText).join("\n");
  const all = (selector) => markdown.flatMap((c) => [...c.querySelectorAll(selector)]);
  const admonitions = all("aside.myst-admonition");
  return JSON.stringify({
    admonitions: admonitions.length,
    admonition_title: admonitions.length
      ? admonitions[0].querySelector(".myst-admonition-header").innerText.trim() : null,
    katex: all(".katex").length,
    mathjax_errors: document.querySelectorAll("mjx-merror").length,
    katex_errors: document.querySelectorAll(".katex-error").length,
    // MyST's rendering of maths that KaTeX rejects: a red message in place of the maths
    myst_math_errors: all(".text-red-500").map((e) => e.innerText.trim()),
    citations: all("cite, span[title^='Citation']").map((e) => e.innerText.trim()),
    literal_roles: (text.match(/\{(cite|eq|numref|ref|doc)[^}]*\}/g) || []),
    literal_directives: (text.match(/:::\{?[a-z]+|:class:/g) || []),
    equation_label_literal: text.includes("(eq-latency-shift)"),
    // a labelled equation: its target, with its number at the end
    equation: all("[id='eq-latency-shift']").map((e) => e.innerText.trim().slice(-3)),
  });
})()
"""


def rendered_at_top(report):
    """Whether the cells at the top are painted: Chromium gives an empty ``innerText`` for
    cells that JupyterLab's content-visibility windowing has not laid out yet, as happens
    for a moment after the scroll back from the cells just run."""
    return bool(report["admonition_title"]) and all(report["citations"])


@pytest.fixture(scope="module")
def chapter(browser, jupyterlab):  # noqa: F811
    """Open the lab's start page, run the chapter's first cells, report what shows."""
    url, token = jupyterlab
    started = time.monotonic()
    page = Page(browser)
    try:
        page.navigate(f"{url}/?token={token}")
        state = page.wait_for(NOTEBOOK_STATE, "the lab shows no notebook with an idle kernel")
        code = page.evaluate(RUN_CELLS)
        outputs = page.wait_for(OUTPUTS % json.dumps(code), "the first code cells did not run")
        report = page.settle(REPORT, rendered_at_top)
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(SCREENSHOTS / f"{Path(CHAPTER).stem}.png")
    finally:
        page.close()
    print(f"\nJupyterLab: {CHAPTER} shown and its first cells run in "
          f"{time.monotonic() - started:.1f} s; screenshot {SCREENSHOTS}/latency.png")
    return {"state": state, "outputs": outputs, **report}


def test_make_lab_opens_the_first_chapter_as_a_notebook(chapter):
    first = Path(myst_project.chapters(myst_project.load())[0]).relative_to("book").as_posix()
    assert first == Path(CHAPTER).name
    state = chapter["state"]
    assert state["path"] == first and state["url"].endswith(f"/lab/tree/{first}"), state
    assert state["opened"] == [first], f"a fresh workspace shows only the chapter: {state}"
    assert state["kernel_name"] == "python3", state


def test_the_admonition_is_rendered_as_an_admonition(chapter):
    assert chapter["admonitions"] >= 1, chapter
    assert chapter["admonition_title"] == "What you will learn / need", chapter
    assert not chapter["literal_directives"], f"MyST markup shown raw: {chapter}"


def test_the_maths_is_typeset_with_the_books_macros(chapter):
    assert chapter["katex"] > 0, f"no typeset maths: {chapter}"
    assert chapter["mathjax_errors"] == 0, chapter
    assert chapter["katex_errors"] == 0, chapter
    assert not chapter["myst_math_errors"], f"maths errors: {chapter['myst_math_errors']}"


def test_citations_and_equation_labels_are_rendered(chapter):
    assert {"Liu2020", "Roddier1981"} <= set(chapter["citations"]), chapter
    assert not chapter["literal_roles"], f"roles shown raw: {chapter['literal_roles']}"
    assert not chapter["equation_label_literal"], "the equation label is shown raw"
    assert chapter["equation"] == ["(1)"], f"eq-latency-shift is not numbered: {chapter}"


def test_the_first_code_cells_run_and_show_their_output(chapter):
    first, second = chapter["outputs"]["cells"]
    assert chapter["outputs"]["run"]["error"] is None, chapter["outputs"]
    assert "mode" in first["text"] and "seed 2020" in first["text"], first
    assert "wind speed 15 m/s" in second["text"], second
