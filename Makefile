# aobook: the book, its tests and its environment.
#
#   make book    set up .venv, execute every chapter, build the HTML book, print its path
#   make test    set up .venv, then unit tests, every chapter executed (AOBOOK_QUICK=1;
#                twice, figures compared), the Jupyter Book 2 acceptance build and the
#                offline Sphinx book (-W) from those outputs side by side, and
#                headless-Chromium checks of the built pages and of a chapter in JupyterLab
#   make lab     open the chapters as notebooks in JupyterLab (jupytext, jupyterlab-myst)
#   make venv    create or update .venv from environment.txt (cheap when up to date)
#   make clean   remove build outputs (not .venv)
#
# `make book` runs the chapters in full mode unless AOBOOK_QUICK=1 is set:
#   AOBOOK_QUICK=1 make book

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help
.DELETE_ON_ERROR:

PYTHON ?= python3
VENV := .venv
BIN := $(CURDIR)/$(VENV)/bin
STAMP := $(VENV)/.aobook-environment
BUILD := _build
SPHINX_CONF := $(BUILD)/sphinx/conf
SPHINX_HTML := $(BUILD)/sphinx/html
MYST_OUT := $(BUILD)/myst
# Every chapter executed once (tests/run_chapters.sh): notebooks with outputs + manifest
EXECUTED := $(BUILD)/executed
# Those outputs as a jupyter-cache, which the Sphinx book of `make test` shows
SPHINX_CACHE := $(BUILD)/sphinx/jupyter-cache
TIMINGS := $(BUILD)/timings.txt
TIMED := $(CURDIR)/tools/timed.sh $(CURDIR)/$(TIMINGS)
# pip's notes about local index folders that lack a package (this machine's pip config)
PIP_NOISE := /^WARNING: Location 'file:.* is ignored/d
# ipykernel's note, once per chapter kernel, that it talks over loopback TCP
KERNEL_NOISE := /Kernel is running over TCP without encryption/d

# Every recipe finds the venv's tools (jupyter-book, sphinx-build, jupytext, python)
# first on PATH.
export PATH := $(BIN):$(PATH)

.PHONY: help venv book test test-unit test-chapters test-myst test-sphinx test-browser \
        test-lab test-reproducible check-toc sphinx-conf sphinx-html-stored lab clean

help:
	@sed -n '3,14p' Makefile | sed 's/^# \{0,1\}//'

# --- environment ------------------------------------------------------------------------
venv: $(STAMP)

# Reinstalls when environment.txt or pyproject.toml changes; otherwise does nothing.
$(STAMP): environment.txt pyproject.toml
	@test -x $(BIN)/python || { echo "make venv: creating $(VENV) with $(PYTHON)"; $(PYTHON) -m venv $(VENV); }
	$(BIN)/python -m pip install --quiet -r environment.txt 2>&1 | sed "$(PIP_NOISE)"
	$(BIN)/python -m pip install --quiet --no-build-isolation -e . 2>&1 | sed "$(PIP_NOISE)"
	@touch $@
	@echo "make venv: $(VENV) matches environment.txt"

# --- the book ---------------------------------------------------------------------------
check-toc: venv
	@$(BIN)/python tools/myst_project.py check

sphinx-conf: check-toc
	@$(BIN)/python tools/myst_project.py sphinx-conf $(SPHINX_CONF) > /dev/null

# Jupyter Book 2 HTML where its theme can be fetched; otherwise (offline) the Sphinx
# book from the same chapters and the same myst.yml. myst's execution cache
# (_build/execute) is removed first: it keys on the cell text only, so it would reuse
# outputs after a change to aobook or to AOBOOK_QUICK.
book: check-toc
	@mkdir -p $(BUILD) && rm -rf $(BUILD)/html $(BUILD)/execute
	@echo "make book: executing every chapter in $(if $(filter 1,$(AOBOOK_QUICK)),quick,full) mode"
	@if $(BIN)/python tools/with_jupyter_server.py -- jupyter-book build --html --execute --strict \
	      > $(BUILD)/jupyter-book-html.log 2>&1; then \
	  echo "make book: open $(CURDIR)/$(BUILD)/html/index.html"; \
	else \
	  if grep -q -E 'ENOTFOUND|ECONNREFUSED|EAI_AGAIN|ETIMEDOUT|fetch failed|Querying template' $(BUILD)/jupyter-book-html.log \
	     && ! grep -q 'Executing notebook' $(BUILD)/jupyter-book-html.log; then \
	    echo "make book: the Jupyter Book 2 theme cannot be fetched (offline); building the offline Sphinx HTML book instead"; \
	  else \
	    cat $(BUILD)/jupyter-book-html.log; echo "make book: Jupyter Book 2 build FAILED" >&2; exit 1; \
	  fi; \
	  $(MAKE) --no-print-directory sphinx-conf; \
	  rm -rf $(SPHINX_HTML); \
	  sphinx-build -b html -W --keep-going -q -c $(SPHINX_CONF) book $(SPHINX_HTML) 2>&1 | sed "$(KERNEL_NOISE)"; \
	  echo "make book: open $(CURDIR)/$(SPHINX_HTML)/index.html"; \
	fi

# JupyterLab with jupytext's contents manager: the MyST chapters open as notebooks
# (double-click), and saving writes the .md back; no .ipynb is created. jupyterlab-myst
# renders their Markdown as MyST, with myst.yml's macros. It opens the first chapter in
# a fresh workspace (the URL it prints). tools/lab.py holds every setting (tests/test_lab.py
# starts the same); extra jupyter lab options: make lab LAB_ARGS=--port=8890
lab: venv
	$(BIN)/python tools/lab.py $(LAB_ARGS)

# --- tests ------------------------------------------------------------------------------
# AOBOOK_QUICK=1 is exported for every recipe of `test` and of all its prerequisites
# (a target-specific exported variable), so each chapter kernel inherits it.
#
# tests/run_chapters.sh executes every chapter (side by side on the cores; a raising
# cell fails the step and is named) into $(EXECUTED), and both book builds then show
# those stored outputs, executing nothing: Jupyter Book 2 from myst's execution cache,
# the Sphinx book from a jupyter-cache. Each build refuses a chapter whose code matches
# no stored execution. So the two builds' figures are the same bytes by construction;
# with AOBOOK_TWICE=1 (the default of `make test`; AOBOOK_TWICE=0 skips it) every
# chapter is executed a second time, in a fresh kernel after the first executions (it
# reads the slope caches they wrote, keyed by seed), and a figure that differs (an
# unseeded random draw) fails the step, naming the chapter and the cell. Each kernel
# runs on its share of the cores (OMP_NUM_THREADS), as each pytest-xdist worker does.
test: export AOBOOK_QUICK := 1
test: export AOBOOK_TWICE ?= 1
test: venv
	@mkdir -p $(BUILD) && : > $(TIMINGS)
	@echo "make test: AOBOOK_QUICK=$$AOBOOK_QUICK"
	@$(TIMED) "toc check" $(BIN)/python tools/myst_project.py check
	@$(TIMED) "unit tests (pytest-xdist, one worker per core)" $(BIN)/python -m pytest tests -q -n auto --durations=10 \
	  --ignore=tests/test_browser.py --ignore=tests/test_reproducible.py --ignore=tests/test_lab.py
	@$(TIMED) "chapters executed (tools/execute_chapters.py; AOBOOK_TWICE=$$AOBOOK_TWICE)" \
	  env AOBOOK_EXECUTED=$(CURDIR)/$(EXECUTED) tests/run_chapters.sh
	@$(TIMED) "Jupyter Book 2 (myst --strict) and Sphinx HTML book (-W) from those outputs, concurrently" \
	  tools/concurrent.sh "Jupyter Book 2" "tests/run_myst.sh $(MYST_OUT) $(EXECUTED)" \
	  "Sphinx HTML book" "$(MAKE) --no-print-directory sphinx-html-stored"
	@$(TIMED) "browser (headless Chromium)" env AOBOOK_HTML_DIR=$(CURDIR)/$(SPHINX_HTML) \
	  $(BIN)/python -m pytest tests/test_browser.py -v -rs
	@$(TIMED) "a chapter run in JupyterLab (make lab's settings, headless Chromium)" \
	  $(BIN)/python -m pytest tests/test_lab.py -v -rs
	@$(TIMED) "same figures in both builds" env AOBOOK_HTML_DIR=$(CURDIR)/$(SPHINX_HTML) \
	  AOBOOK_MYST_DIR=$(CURDIR)/$(MYST_OUT) $(BIN)/python -m pytest tests/test_reproducible.py -v
	@echo "make test: step times"; cat $(TIMINGS)
	@echo "make test: all steps passed"

test-unit: venv
	$(BIN)/python -m pytest tests -q -n auto --ignore=tests/test_browser.py --ignore=tests/test_reproducible.py \
	  --ignore=tests/test_lab.py

# test-chapters executes the chapters into $(EXECUTED); test-myst and test-sphinx
# execute them (once, also when both are given) and build from the stored outputs.
test-chapters: export AOBOOK_QUICK := 1
test-chapters: check-toc
	AOBOOK_EXECUTED=$(CURDIR)/$(EXECUTED) tests/run_chapters.sh

test-myst: export AOBOOK_QUICK := 1
test-myst: test-chapters
	tests/run_myst.sh $(MYST_OUT) $(EXECUTED)

test-sphinx: export AOBOOK_QUICK := 1
test-sphinx: test-chapters
	@$(MAKE) --no-print-directory sphinx-html-stored

# The Sphinx HTML book (-W) from the outputs stored in $(EXECUTED): written as a
# jupyter-cache that myst-nb reads (nb_execution_mode = "cache"); it executes nothing.
sphinx-html-stored: check-toc
	$(BIN)/python tools/execute_chapters.py jupyter-cache $(EXECUTED) $(SPHINX_CACHE)
	$(BIN)/python tools/myst_project.py sphinx-conf $(SPHINX_CONF) --stored-outputs $(SPHINX_CACHE) > /dev/null
	rm -rf $(SPHINX_HTML)
	sphinx-build -b html -W --keep-going -q -c $(SPHINX_CONF) book $(SPHINX_HTML) 2>&1 | sed "$(KERNEL_NOISE)"

test-browser: venv
	AOBOOK_HTML_DIR=$(CURDIR)/$(SPHINX_HTML) $(BIN)/python -m pytest tests/test_browser.py -v -rs

test-lab: export AOBOOK_QUICK := 1
test-lab: venv
	$(BIN)/python -m pytest tests/test_lab.py -v -rs

test-reproducible: venv
	AOBOOK_HTML_DIR=$(CURDIR)/$(SPHINX_HTML) AOBOOK_MYST_DIR=$(CURDIR)/$(MYST_OUT) \
	  $(BIN)/python -m pytest tests/test_reproducible.py -v

clean:
	rm -rf $(BUILD) book/_build .pytest_cache
	find . -name __pycache__ -type d -not -path './$(VENV)/*' -prune -exec rm -rf {} +
