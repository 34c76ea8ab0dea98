"""README's command-line synopses list every option each subcommand accepts (issue 12)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from codegen.cli import build_parser

README = Path(__file__).resolve().parent.parent / "README.md"


def _synopses() -> dict[str, str]:
    text = README.read_text(encoding="utf-8")
    block = text.split("## Command line", 1)[1].split("```", 2)[1]
    out: dict[str, str] = {}
    current = None
    for line in block.splitlines():
        m = re.match(r"mpcgen (\w+)\s", line)
        if m:
            current = m.group(1)
            out[current] = line
        elif current and line.startswith(" "):
            out[current] += " " + line.strip()
    return out


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices


@pytest.mark.parametrize("name", sorted(_subparsers()))
def test_every_option_is_in_the_synopsis(name):
    synopses = _synopses()
    assert name in synopses, f"README's Command line block has no `mpcgen {name}` synopsis"
    sub = _subparsers()[name]
    options = [s for a in sub._actions for s in a.option_strings if s.startswith("--") and s != "--help"]
    missing = [o for o in options if not re.search(re.escape(o) + r"(?![\w-])", synopses[name])]
    assert not missing, f"mpcgen {name}: README synopsis lacks {missing}"
