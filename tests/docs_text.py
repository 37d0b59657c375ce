"""Reading the guide's reST the way the docs tests need it (shared by test_docs and test_readme)."""

from __future__ import annotations

import re


def console_lines(text: str) -> list[str]:
    """The ``$ `` lines of the reST ``code-block:: console`` blocks of ``text``, without ``$ ``."""
    out, lines = [], text.splitlines()
    for k, line in enumerate(lines):
        if re.match(r"\s*\.\. code-block:: console\s*$", line):
            for body in lines[k + 1:]:
                if body.strip() and not body.startswith(" "):
                    break
                if body.strip().startswith("$ "):
                    out.append(body.strip()[2:])
    return out
