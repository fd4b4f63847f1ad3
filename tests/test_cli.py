"""The command line's start-up structure: ``--help`` and ``--version`` import no command module
and no numerical library; each verb's one-line help is the one its module registers; and every
verb still parses its own arguments. (Start-up times are in ``loadtwin bench``, not here.)"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from loadtwin.cli import VERBS, build_parser, main

HEAVY = ("scipy", "pandas", "matplotlib", "mujoco", "viser", "numpy", "loadtwin.commands")


def _modules_after(*args: str) -> set[str]:
    code = (
        "import json, sys\n"
        "from loadtwin.cli import main\n"
        "try:\n"
        f"    main({list(args)!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return set(json.loads(r.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("args", [("--help",), ("--version",), ()])
def test_listing_imports_nothing_heavy(args: tuple[str, ...]) -> None:
    mods = _modules_after(*args)
    loaded = sorted(m for m in mods if any(m == h or m.startswith(h + ".") for h in HEAVY))
    assert loaded == [], loaded


def test_machine_check_does_not_import_the_twin() -> None:
    mods = _modules_after("machine", "show", "reference")
    assert "loadtwin.commands.machine" in mods
    for m in ("mujoco", "pandas", "scipy", "matplotlib", "viser", "loadtwin.twin"):
        assert m not in mods, m


def _help_of(parser: argparse.ArgumentParser, verb: str) -> str | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                if choice.dest == verb:
                    return choice.help
    return None


def test_verb_help_matches_its_module() -> None:
    full = build_parser()  # every module registers itself
    assert {_help_of(full, v) for v in VERBS} == set(VERBS.values())
    for verb, text in VERBS.items():
        assert _help_of(full, verb) == text, verb
        assert _help_of(build_parser(verb=""), verb) == text, verb


def test_each_verb_parses_its_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    for verb in VERBS:
        with pytest.raises(SystemExit) as exc:
            main([verb, "--help"])
        assert exc.value.code == 0, verb
        assert f"usage: loadtwin {verb}" in capsys.readouterr().out, verb


def test_unknown_verb_and_no_verb(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-verb"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main([]) == 2
    assert "machine" in capsys.readouterr().out
