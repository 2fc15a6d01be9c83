"""Unit tests of the book's tooling: the myst.yml-derived Sphinx configuration, the plot
style and figure helpers, and the chapter setup call. Fast; no chapter is executed."""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import myst_project  # noqa: E402

from aobook import plotting  # noqa: E402
from aobook.book import setup_chapter  # noqa: E402


# --- myst.yml -> Sphinx ---------------------------------------------------------------

def project(toc, math=None):
    return {"version": 1, "project": {"title": "T", "authors": [{"name": "A"}],
                                      "toc": toc, "math": math or {}}}


def test_sphinx_toc_numbers_the_chapters_after_the_index():
    toc = myst_project.sphinx_toc(project([
        {"file": "book/index.md"}, {"file": "book/latency.md"},
        {"file": "book/frozen-flow.md"}]))
    assert toc["root"] == "index"
    assert toc["subtrees"] == [{"caption": "Chapters", "numbered": True, "hidden": False,
                                "entries": [{"file": "latency"}, {"file": "frozen-flow"}]}]


def test_sphinx_toc_keeps_groups_and_children():
    toc = myst_project.sphinx_toc(project([
        {"file": "book/index.md"},
        {"title": "Part I", "children": [
            {"file": "book/latency.md", "children": [{"file": "book/sub.md"}]}]}]))
    (part,) = toc["subtrees"]
    assert part["caption"] == "Part I"
    assert part["entries"][0] == {"file": "latency",
                                  "subtrees": [{"entries": [{"file": "sub"}]}]}


def test_mathjax_macros_count_arguments():
    macros = myst_project.mathjax_macros(project(
        [{"file": "book/index.md"}],
        math={r"\WFE": r"\mathrm{WFE}", r"\abs": r"\left|#1\right|",
              r"\pair": {"macro": r"(#1, #2)", "description": "long form"}}))
    assert macros == {"WFE": r"\mathrm{WFE}", "abs": [r"\left|#1\right|", 1],
                      "pair": [r"(#1, #2)", 2]}


def test_the_repository_myst_yml_is_the_source_of_the_macros():
    real = myst_project.load()
    macros = myst_project.mathjax_macros(real)
    assert set(macros) == {name.lstrip("\\") for name in real["project"]["math"]}
    assert real["project"]["bibliography"] == ["book/references.bib"]
    assert myst_project.toc_files(real["project"]["toc"])[0] == "book/index.md"


def test_check_finds_missing_and_unlisted_chapters(tmp_path):
    (tmp_path / "book").mkdir()
    (tmp_path / "book" / "index.md").write_text("# Index\n")
    (tmp_path / "book" / "orphan.md").write_text("# Orphan\n")
    (tmp_path / "book" / "_templates").mkdir()
    (tmp_path / "book" / "_templates" / "ignored.md").write_text("# not a chapter\n")
    saved = myst_project.ROOT
    try:
        myst_project.set_root(tmp_path)
        problems = myst_project.check(project([{"file": "book/index.md"},
                                               {"file": "book/missing.md"}]))
    finally:
        myst_project.set_root(saved)
    assert any("book/missing.md, which does not exist" in p for p in problems)
    assert any("book/orphan.md is not listed" in p for p in problems)
    assert not any("ignored.md" in p for p in problems)


def test_check_rejects_captions_that_yaml_reads_differently(tmp_path):
    (tmp_path / "book").mkdir()
    (tmp_path / "book" / "index.md").write_text("# Index\n")
    (tmp_path / "book" / "ch.md").write_text(
        "```{code-cell} ipython3\n:label: fig-ok\n:caption: Fine, with $\\WFE$ maths.\n"
        "x = 1\n```\n\n```{code-cell} ipython3\n:caption: Bad: a colon\nx = 2\n```\n\n"
        "```{code-cell} ipython3\n:caption: {numref}`fig-ok` again\nx = 3\n```\n")
    saved = myst_project.ROOT
    try:
        myst_project.set_root(tmp_path)
        problems = myst_project.check(project([{"file": "book/index.md"},
                                               {"file": "book/ch.md"}]))
    finally:
        myst_project.set_root(saved)
    assert [p.split(":")[0:2] for p in problems] == [["book/ch.md", "8"], ["book/ch.md", "13"]]


def test_check_finds_a_code_cell_that_ends_with_a_blank_line(tmp_path):
    (tmp_path / "book").mkdir()
    (tmp_path / "book" / "index.md").write_text("# Index\n")
    (tmp_path / "book" / "ch.md").write_text(
        "```{code-cell} ipython3\nx = 1\n\ny = 2\n```\n\nText.\n\n"   # a blank line inside is fine
        "```{code-cell} ipython3\nx = 3\n\n```\n\n```python\nnot a cell\n\n```\n")
    saved = myst_project.ROOT
    try:
        myst_project.set_root(tmp_path)
        problems = myst_project.check(project([{"file": "book/index.md"}, {"file": "book/ch.md"}]))
    finally:
        myst_project.set_root(saved)
    assert len(problems) == 1 and problems[0].startswith("book/ch.md:11: a code cell ends with a blank line")


@pytest.fixture(scope="module")
def conf(tmp_path_factory):
    """The generated conf.py, imported as a module."""
    out = myst_project.write_sphinx_conf(myst_project.load(), tmp_path_factory.mktemp("conf"))
    spec = importlib.util.spec_from_file_location("aobook_generated_conf", out / "conf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (out / "_sphinx_toc.yml").is_file()
    return module


def test_conf_executes_chapters_and_fails_on_errors(conf):
    assert conf.nb_execution_mode == "force"
    # A failing cell is a myst-nb warning naming the chapter and cell; -W fails the build.
    assert not getattr(conf, "nb_execution_allow_errors", False)
    assert conf.nb_execution_show_tb is True
    assert "sphinx-mathjax-offline" in conf.extensions
    assert conf.html_theme == "sphinx_book_theme"
    assert conf.mathjax3_config["tex"]["macros"]["WFE"] == r"\mathrm{WFE}"


def test_code_cell_caption_becomes_mystnb_figure_metadata(conf):
    text = ("```{code-cell} ipython3\n:label: fig-x\n:caption: A caption, it's $x$.\n"
            ":tags: [remove-input]\nplot()\n```\n")
    rewritten = conf._rewrite_cell_options(text)
    assert rewritten == ("```{code-cell} ipython3\n---\ntags: [remove-input]\nmystnb:\n"
                         "  figure:\n    name: fig-x\n    caption: 'A caption, it''s $x$.'\n"
                         "---\nplot()\n```\n")
    plain = "```{code-cell} ipython3\n:tags: [hide-input]\nx = 1\n```\n"
    assert conf._rewrite_cell_options(plain) == plain


def test_citations_become_per_page_footnotes(conf):
    source = ["See {cite}`Liu2020` and {cite:t}`Noll1976`.\n"]
    conf._source_read(None, "latency", source)
    assert "{footcite:p}`Liu2020`" in source[0] and "{footcite:t}`Noll1976`" in source[0]
    assert source[0].rstrip().endswith("```{footbibliography}\n```")
    untouched = ["No citations here.\n"]
    conf._source_read(None, "index", untouched)
    assert untouched == ["No citations here.\n"]


def test_offline_copy_points_at_the_local_template(tmp_path):
    dest = myst_project.offline_copy(myst_project.load(), tmp_path / "site")
    import yaml

    copied = yaml.safe_load((dest / "myst.yml").read_text())
    assert copied["site"]["template"] == "book/_templates/site"
    assert (dest / "book" / "_templates" / "site" / "template.yml").is_file()
    assert copied["project"]["toc"] == myst_project.load()["project"]["toc"]


# --- plot style and helpers -------------------------------------------------------------

def test_set_style_applies_the_book_style():
    plotting.set_style()
    assert matplotlib.rcParams["figure.constrained_layout.use"] is True
    assert matplotlib.rcParams["savefig.dpi"] == plotting.STYLE["savefig.dpi"]
    cycle = [c["color"] for c in matplotlib.rcParams["axes.prop_cycle"]]
    assert cycle[:3] == [plotting.LOOP_COLORS[k] for k in ("zero-delay", "delayed", "predictive")]


def test_loop_names_are_normalised_and_checked():
    assert plotting.loop_color("zero_delay") == plotting.loop_color("Zero delay")
    assert plotting.loop_style("delayed")["linestyle"] == "--"
    assert plotting.loop_style("my predictor") == {"label": "my predictor"}
    with pytest.raises(KeyError, match="known loops"):
        plotting.loop_color("closed-loop")


def test_simulate_latency_keys_map_to_the_loops():
    assert plotting.loop_style("latency 0") == plotting.loop_style("zero-delay")
    one, two = plotting.loop_style("latency 1"), plotting.loop_style("latency 2")
    assert one["color"] == two["color"] == plotting.LOOP_COLORS["delayed"]
    assert one["linestyle"] != two["linestyle"]
    assert one["label"] == "delayed (1 frame)" and two["label"] == "delayed (2 frames)"
    assert plotting.loop_color("latency 3") == plotting.LOOP_COLORS["delayed"]


def test_wfe_time_series_plots_means_and_returns_them():
    frames = np.arange(10)
    wfe = {"zero-delay": np.full((4, 10), 100.0), "delayed": np.linspace(100, 200, 10)}
    fig, ax = plt.subplots()
    means = plotting.wfe_time_series(ax, frames, wfe, start=5)
    assert means["zero-delay"] == pytest.approx(100.0)
    assert means["delayed"] == pytest.approx(np.linspace(100, 200, 10)[5:].mean())
    assert ax.get_ylabel() == "RMS WFE [nm]" and ax.get_xlabel() == "frame"
    assert [line.get_label() for line in ax.get_lines()[:2]] == ["zero-delay", "delayed"]
    with pytest.raises(ValueError, match="expected"):
        plotting.wfe_time_series(ax, frames, {"delayed": np.zeros(9)})
    plt.close(fig)


def test_image_labels_unit_and_centres_signed_maps():
    fig, ax = plt.subplots()
    data = np.array([[-1.0, 3.0], [np.nan, 0.5]])
    im = plotting.image(ax, data, "residual", "nm", symmetric=True)
    assert im.get_clim() == (-3.0, 3.0)
    assert ax.get_title() == "residual"
    assert fig.axes[-1].get_ylabel() == "nm"  # the colour bar
    with pytest.raises(ValueError, match="2-D"):
        plotting.image(ax, np.zeros(3), "x", "rad")
    plt.close(fig)


# --- chapter setup ----------------------------------------------------------------------

def test_setup_chapter_prints_the_mode_and_seeds_a_generator(capsys):
    from aobook import __version__, config

    seed, rng = setup_chapter(seed=7)
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"aobook {__version__}: {config.run_mode()} mode")
    assert seed == 7
    assert rng.random() == np.random.default_rng(7).random()
    with pytest.raises(ValueError):
        setup_chapter(seed=-1)
    with pytest.raises(ValueError):
        setup_chapter(seed=1.5)


# --- layering ---------------------------------------------------------------------------

PHYSICS = ["config", "atmosphere", "wfs", "dm", "loop", "predictors", "training", "datasets",
           "metrics", "evaluation", "recipes"]


@pytest.mark.parametrize("module", PHYSICS)
def test_physics_modules_do_not_import_plotting(module):
    package = ROOT / "aobook" / module
    paths = sorted(package.glob("*.py")) if package.is_dir() else [ROOT / "aobook" / f"{module}.py"]
    assert paths and all(p.is_file() for p in paths), f"aobook/{module} is neither a module nor a package"
    imported = set()
    for node in (n for path in paths for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))):
        if isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
            imported.update(f"{node.module}.{alias.name}" for alias in node.names)
    bad = sorted(n for n in imported if n.startswith(("matplotlib", "aobook.plotting",
                                                       "aobook.book", "aobook.cli")))
    assert not bad, f"aobook/{module}.py imports {bad}: physics never imports plotting or the CLI"


def test_markdown_table_aligns_numbers_right_and_checks_widths():
    from aobook.book import markdown_table

    table = markdown_table(["loop", "mean WFE [nm]", "share"], [["delayed", "165.0 +- 0.6", "1,000"],
                                                               ["a|b", "-1.2", "12%"]], caption="Note.")
    lines = table.data.splitlines()
    assert lines[0] == "Note." and lines[2] == "| loop | mean WFE [nm] | share |"
    assert lines[3] == "|:---|---:|---:|"
    assert lines[5] == "| a\\|b | -1.2 | 12% |"
    with pytest.raises(ValueError, match="2 cells for 3 columns"):
        markdown_table(["a", "b", "c"], [["1", "2"]])
