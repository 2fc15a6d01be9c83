# Jupyter Book 2 / MyST project configuration: the ONE source of the table of contents,
# title, authors, numbering and shared LaTeX macros. The offline Sphinx book's conf.py
# and toc are generated from this file by tools/sphinx_from_myst.py; never edit those.
#
# Chapters are listed by their permanent slugs (DESIGN.md, "Chapter plan"). Add a
# chapter by adding its `- file: book/<slug>.md` line here, in reading order.
version: 1
project:
  id: aobook
  title: "aobook: wavefront prediction for open-loop adaptive optics"
  subtitle: "A notebook-first reproduction of Liu et al. (MNRAS 2020)"
  authors:
    - name: The aobook authors
  keywords: [adaptive optics, wavefront prediction, LSTM, Shack-Hartmann]
  license: CC-BY-4.0
  bibliography:
    - book/references.bib
  # Chapters are numbered in reading order; figures, tables and equations per chapter.
  numbering:
    title: true
    headings: true
    figure: true
    table: true
    equation: true
  # Shared LaTeX macros, for every chapter, in mystmd and in the Sphinx book alike.
  # A macro with arguments uses #1, #2, ...
  math:
    '\WFE': '\mathrm{WFE}'
    '\rms': '\mathrm{rms}'
    '\arcsec': '{^{\prime\prime}}'
    '\mas': '\,\mathrm{mas}'
    '\nm': '\,\mathrm{nm}'
    '\ms': '\,\mathrm{ms}'
    '\mps': '\,\mathrm{m\,s^{-1}}'
    '\sigBW': '\sigma_{\mathrm{BW}}'
    '\sigpred': '\sigma_{\mathrm{pred}}'
    '\vect': '\boldsymbol{#1}'
    '\expect': '\left\langle #1 \right\rangle'
    '\abs': '\left| #1 \right|'
    '\T': '^{\mathsf{T}}'
  exclude:
    - _build/**
    - .venv/**
    - benchmarks/**
    - tests/**
    - README.md
  toc:
    - file: book/index.md
    - file: book/latency.md
    - file: book/frozen-flow.md
    - file: book/shack-hartmann.md
    - file: book/correction.md
    - file: book/training-data.md
    - file: book/lstm.md
    - file: book/training-regime.md
    - file: book/guide-star-snr.md
    - file: book/varying-wind.md
    - file: book/multi-layer.md
    - file: book/two-frame-latency.md
    - file: book/closed-loop.md
    - file: book/linear-predictors.md
    - file: book/telemetry.md
    - file: book/conditions.md
    - file: book/reproduction.md
site:
  # Jupyter Book 2's theme is fetched from the network at build time. Offline, the
  # Makefile builds a scratch copy of the project whose template is the local
  # minimal one in book/_templates/site (see `make book` and tests/run_myst.sh).
  template: book-theme
  options:
    folders: false
