"""Every command-line interface documents each argument in --help and shows an example."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

import pytest

from conftest import REPO

SRC = REPO / "src"
# every module that builds a parser is a CLI, so a new one is covered without being listed here
MODULES = sorted(".".join(p.relative_to(SRC).with_suffix("").parts) for p in (SRC / "dfl").rglob("*.py")
                 if "import argparse" in (text := p.read_text()) and "\ndef main(" in text)


class Caught(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def parser_of(module_name: str, monkeypatch) -> argparse.ArgumentParser:
    """Run the module's main() until it parses its arguments, and take the parser it built."""
    def catch(self, args=None, namespace=None):
        raise Caught(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", catch)
    module = importlib.import_module(module_name)
    with pytest.raises(Caught) as caught:
        module.main([])
    return caught.value.parser


def parsers(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                if sub.add_help:  # add_help=False: a command that hands its arguments to another module's CLI
                    yield from parsers(sub)


def test_the_cli_modules_are_found():
    assert {"dfl.cli", "dfl.silo", "dfl.sfl", "dfl.status", "dfl.overlay_cli", "dfl.cll", "dfl.experiments", "dfl.export",
            "dfl.plot", "dfl.data.synth", "dfl.bench.scale", "dfl.simulate"} <= set(MODULES)


@pytest.mark.parametrize("module_name", MODULES)
def test_every_argument_has_help_and_there_is_an_example(module_name, monkeypatch):
    for parser in parsers(parser_of(module_name, monkeypatch)):
        undocumented = [a.dest for a in parser._actions
                        if not isinstance(a, argparse._HelpAction) and not (a.help and a.help.strip())]
        assert not undocumented, f"{parser.prog}: no help for {undocumented}"
        assert parser.description, f"{parser.prog}: no description"
        assert parser.epilog and "example" in parser.epilog, f"{parser.prog}: no example in the epilog"


def test_dfl_run_help_names_config_set_and_resume():
    proc = subprocess.run([sys.executable, "-m", "dfl.cli", "run", "--help"], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0
    for text in ("config", "--set KEY=VALUE", "--resume RUN_DIR", "--max-restarts N", "dfl run --resume runs/g50"):
        assert text in proc.stdout, text
