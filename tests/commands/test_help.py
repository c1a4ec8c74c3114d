"""Every subcommand's --help: plain text (no Sphinx markup) and a help line for every option."""
import re

import pytest

from maritime_sod.cli import build_parser

# every subcommand is checked (NOT_YET lists any that are exempt while being reworked)
NOT_YET: set = set()
SPHINX = re.compile(r"``|:(?:func|class|meth|mod|data|attr|exc):`|::\s*$", re.M)


def _subparsers():
    parser = build_parser()
    (action,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return action.choices


@pytest.mark.parametrize("name", sorted(set(_subparsers()) - NOT_YET))
def test_help_is_plain_text_and_complete(name):
    sub = _subparsers()[name]
    text = sub.format_help()
    assert not SPHINX.search(text), SPHINX.search(text).group(0)
    undocumented = [a.option_strings or [a.dest] for a in sub._actions if a.help is None]
    assert not undocumented, undocumented


def test_choices_come_from_the_registries():
    from maritime_sod.registry import names

    subs = _subparsers()

    def choices(cmd, option):
        (action,) = [a for a in subs[cmd]._actions if option in a.option_strings]
        return list(action.choices)

    assert choices("synth", "--recipe") == names("recipe")
    assert choices("train-detector", "--preset") == names("detector preset")
    assert choices("train-detector", "--synthetic-scales") == names("scale policy")
    assert choices("train-vae", "--preset") == names("vae preset")
    assert choices("anomaly", "--smoothing") == names("smoothing")
    assert choices("anomaly", "--baseline") == [n for n in names("proposer") if n != "vae"]


def test_a_registered_proposer_can_be_picked_as_anomaly_baseline():
    from maritime_sod.proposers import PROPOSERS, register_proposer

    register_proposer("thermal_test", lambda **kw: None)
    try:
        (action,) = [a for a in _subparsers()["anomaly"]._actions if "--baseline" in a.option_strings]
        assert "thermal_test" in action.choices
    finally:
        del PROPOSERS["thermal_test"]
