"""The tables' LaTeX compiles with pdflatex (Debian's texlive), as a paper that includes them would."""

import os
import shutil
import subprocess

import numpy as np
import pytest
from fake_results import write_eval_tables

from paperlib.experiment.profiles import get_profile
from paperlib.reporting import plots, registry

PDFLATEX = shutil.which("pdflatex")
pytestmark = pytest.mark.skipif(
    PDFLATEX is None and not os.environ.get("PAPERLIB_REQUIRE_LATEX"),
    reason="no pdflatex here (apt-get install texlive-latex-base texlive-latex-recommended)",
)
DOCUMENT = r"""\documentclass{article}
\usepackage[T1]{fontenc}
\usepackage{booktabs}
\begin{document}
\input{%s}
\end{document}
"""


def compiles(tex, folder):
    doc = folder / f"{tex.stem}-doc.tex"
    doc.write_text(DOCUMENT % tex.name)
    r = subprocess.run(
        [PDFLATEX or "pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return r.returncode == 0, r.stdout[-2000:]


def test_table_a1_and_table_3_1_compile(tmp_path):
    p = get_profile("tiny")
    write_eval_tables(registry.get_figure_runs("table-A.1", p), tmp_path, p, np.random.default_rng(0))
    tables = [f for f in registry.make_figure("table-A.1", p, tmp_path) if f.suffix == ".tex"]
    tables += [f for f in registry.make_figure("table-3.1", p, tmp_path) if f.suffix == ".tex"]
    assert len(tables) == 2
    for tex in tables:
        ok, log = compiles(tex, tex.parent)
        assert ok, f"{tex.name} does not compile:\n{log}"
        assert "±" not in tex.read_text() and "_" not in tex.read_text().replace(r"\_", "")


def test_latex_text_escapes_what_pdflatex_would_refuse(tmp_path):
    raw = "same_mean 134±8 on <task>, 50% & z̃ = (1/16)·1 #1 {a}"
    (tmp_path / "t.tex").write_text(plots.latex_text(raw) + "\n")
    ok, log = compiles(tmp_path / "t.tex", tmp_path)
    assert ok, log
    (tmp_path / "raw.tex").write_text(raw + "\n")
    assert not compiles(tmp_path / "raw.tex", tmp_path)[0], "the unescaped text is what failed"
