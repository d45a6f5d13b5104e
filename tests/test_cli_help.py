"""``pipeline --help`` says what every subcommand and flag does: the parser is walked, and every
action of the top-level parser and of every subcommand (positional arguments and flags) has a
non-empty one-line help; ``pipeline run --help`` ends with examples (which
tests/test_doc_examples.py runs)."""

from __future__ import annotations

import argparse
import subprocess
from collections.abc import Callable, Iterator

from pipeline.cli import build_parser


def _parsers(parser: argparse.ArgumentParser,
             name: str = "pipeline") -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, subparser in action.choices.items():
                yield from _parsers(subparser, f"{name} {sub}")


def test_every_subcommand_and_flag_has_a_help() -> None:
    parsers = dict(_parsers(build_parser()))
    assert {"pipeline run", "pipeline info", "pipeline validate", "pipeline report",
            "pipeline verify", "pipeline table2", "pipeline regime-map"} <= set(parsers)
    missing = []
    for name, parser in parsers.items():
        for action in parser._actions:
            text = action.help
            if not text or text == argparse.SUPPRESS or not str(text).strip():
                missing.append(f"{name}: {action.option_strings or action.dest}")
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:  # the one-liners of 'pipeline --help'
                    if not (choice.help or "").strip():
                        missing.append(f"{name} {choice.dest}: no one-line description")
    assert not missing, missing


def test_run_help_ends_with_two_examples(
        run_cli: Callable[..., subprocess.CompletedProcess[str]]) -> None:
    proc = run_cli("run", "--help")
    assert proc.returncode == 0, proc.stderr
    tail = proc.stdout.rstrip().splitlines()[-3:]
    assert tail[0] == "examples:", tail
    assert all(line.startswith("  pipeline run studies/") for line in tail[1:]), tail
