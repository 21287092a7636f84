"""Every option of every ``pembjax`` command shows its default in --help, and no help text uses internal
wording."""

import argparse
import re

import pytest

from pembjax.cli import HelpFormatter, build_parser

PARSER = build_parser()
SUB = next(a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction))
COMMANDS = sorted(SUB.choices)
UNIT = re.compile(
    r"\[[^\]]+\]|DEGREES|\bdeg\b|folder|file|CSV|seed|JSON|comma list|model|optimiser|mode|"
    r"preparation|every this many"
)


def _option_help(sp, action):
    """The rendered help of one option (argparse's own formatter, as --help shows it)."""
    f = sp._get_formatter()
    return " ".join(f._expand_help(action).split()) if action.help else ""


@pytest.mark.parametrize("name", COMMANDS)
def test_every_option_shows_its_default(name):
    sp = SUB.choices[name]
    assert sp.formatter_class is HelpFormatter
    missing = []
    for a in sp._actions:
        if not a.option_strings or a.help == argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
            continue
        h = _option_help(sp, a)
        if a.nargs == 0 or a.required:  # flags and required options have no default to show
            assert "(default: False)" not in h
            continue
        if "(default:" not in h or h.count("(default") != 1:
            missing.append((a.option_strings[0], h))
    assert not missing, missing


@pytest.mark.parametrize("name", COMMANDS)
def test_every_value_option_names_its_unit_or_kind(name):
    sp = SUB.choices[name]
    bad = [
        (a.option_strings[0], a.help)
        for a in sp._actions
        if a.option_strings
        and a.nargs != 0
        and a.help not in (None, argparse.SUPPRESS)
        and not isinstance(a, argparse._HelpAction)
        and not a.choices
        and not UNIT.search(a.help)
    ]
    assert not bad, bad


def test_no_internal_wording_in_any_help():
    texts = [PARSER.format_help()] + [SUB.choices[n].format_help() for n in COMMANDS]
    for t in texts:
        assert "budget" not in t.lower()


def test_shown_default_is_the_real_default():
    h = " ".join(SUB.choices["biaxial"].format_help().split())
    assert "particle normal stiffness [N/m] (default: 22500000.0)" in h
    assert "sample width = height [m] (default: 0.2)" in h  # "(default 0.2)" written as "(default: 0.2)"
