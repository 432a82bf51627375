import argparse
import subprocess
import sys

import pytest

from cvarl.shared.cli import build_parser, main


def _subcommand_paths(parser: argparse.ArgumentParser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from _subcommand_paths(sub, (*prefix, name))


PATHS = list(_subcommand_paths(build_parser()))


def test_there_are_subcommands():
    assert ("identify",) in PATHS


@pytest.mark.parametrize("path", PATHS, ids=" ".join)
def test_every_subcommand_has_help(path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*path, "--help"])
    assert exit_info.value.code == 0
    assert "usage: cvarl" in capsys.readouterr().out


def _parsers(parser, path=("cvarl",)):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def test_every_parser_has_a_description_and_every_argument_a_help():
    missing = []
    for path, parser in _parsers(build_parser()):
        name = " ".join(path)
        if not parser.description:
            missing.append(f"{name}: no description")
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                listed = {choice.dest for choice in action._choices_actions if choice.help}
                missing += [f"{name} {sub}: no help line" for sub in set(action.choices) - listed]
            elif not action.help:
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}: no help")
    assert not missing, "\n".join(missing)


def test_building_the_parser_leaves_plotting_and_statistics_unimported():
    # Every cvarl process (the robots' agents too) builds the whole parser; matplotlib and
    # scipy.stats took 2 of its 4.5 s of start-up before the reports imported them lazily.
    probe = (
        "import sys; from cvarl.shared.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('matplotlib', 'scipy.stats') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120
    ).stdout
    assert out.strip() == "[]"
