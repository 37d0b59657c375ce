"""The paper's reference figures (PAPER_CASES) pinned to the paper's own words.

The sentences below are quoted verbatim from section 5 of Das, Raghunathan and Vaidya (ACC
2017); when the paper's source is named by ``LMCONTROL_PAPER_TEX`` the
quotes are also checked against it. Each case's reference fraction and noise parameter must
be the one its sentence states (changing 0.97 to 0.79 in PAPER_CASES must fail here).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from lmcontrol.apps.paper import PAPER_CASES

QUOTES = {
    "case1_damping_sigma0.1": "We notice that close to $100$ percentage of initial conditions "
                              "are attracted to the origin.",
    "case2_erasure0.15": "with erasure probability of $1-p=0.15$ more than $97\\%$ of initial "
                         "conditions are attracted to the origin.",
    "case2_erasure0.5": "While for $1-p=0.5$ only  $66\\%$  of points are attracted to the "
                        "origin",
}
#: The paper's source, only where LMCONTROL_PAPER_TEX names it: the suite reads nothing outside
#: the repository by itself (e.g. LMCONTROL_PAPER_TEX=../shared/paper/<name>.tex).
TEX = Path(os.environ.get("LMCONTROL_PAPER_TEX", "")) if os.environ.get("LMCONTROL_PAPER_TEX") \
    else None


def _percent(quote: str) -> float:
    return float(re.search(r"\$(\d+)(?:\\%)?\$", quote).group(1)) / 100


def test_every_case_has_its_quote():
    assert {c.case for c in PAPER_CASES} == set(QUOTES)


@pytest.mark.parametrize("case", PAPER_CASES, ids=lambda c: c.case)
def test_reference_fraction_is_the_papers(case):
    quote = QUOTES[case.case]
    assert case.paper_attracted_fraction == pytest.approx(_percent(quote), abs=1e-12)
    erasure = re.search(r"1-p=(0\.\d+)", quote)
    if erasure:
        assert case.noise == "erasure"
        assert 1 - case.p == pytest.approx(float(erasure.group(1)), abs=1e-12)
    else:
        assert case.noise == "damping" and case.sigma == 0.1
    # the report's own wording agrees with the paper's
    words = {"close to": "close to 100%", "more than": "more than 97%", "only": "only 66%"}
    for key, text in words.items():
        if key in quote:
            assert text in case.paper_statement


@pytest.mark.skipif(TEX is None, reason="set LMCONTROL_PAPER_TEX to the paper's LaTeX source")
def test_quotes_are_verbatim_from_the_paper():
    assert TEX is not None and TEX.is_file(), f"LMCONTROL_PAPER_TEX={TEX} is not a file"
    text = " ".join(TEX.read_text(errors="replace").split())
    for quote in QUOTES.values():
        assert " ".join(quote.split()) in text, quote
