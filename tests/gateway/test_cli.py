"""The command-line frame: one-line usage errors with exit code 2, lazy subcommand import."""

from __future__ import annotations

import pytest

from gateway import cli
from tests.helpers import run_probe


def test_unknown_command_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["no-such-command"])
    assert exit_info.value.code == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "invalid choice: 'no-such-command'" in err


def test_missing_command_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main([])
    assert exit_info.value.code == cli.EXIT_USAGE
    assert capsys.readouterr().err.count("\n") == 1


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


@pytest.mark.parametrize(
    ("argv", "chosen"),
    [
        (["analyze", "seed-9"], "analyze"),
        (["-h"], None),
        (["demo"], "demo"),
        (["nonsense"], None),
    ],
)
def test_only_the_chosen_subcommand_is_registered(argv: list[str], chosen: str | None) -> None:
    assert cli._chosen_command(argv) == chosen
    parser = cli.build_parser(chosen)
    sub = next(a for a in parser._actions if a.dest == "command")
    names = set(getattr(sub, "choices", {}))
    if chosen is None:
        assert names == set(cli.COMMANDS)
    else:  # the chosen one and the others its module registers, nothing else
        siblings = {c for c, m in cli.COMMANDS.items() if m == cli.COMMANDS[chosen]}
        assert chosen in names and names <= siblings


def test_bench_lists_every_target_and_all() -> None:
    from gateway.bench import TARGETS

    parser = cli.build_parser("bench")
    sub = next(a for a in parser._actions if a.dest == "command")
    bench = getattr(sub, "choices", {})["bench"]
    targets = next(a for a in bench._actions if a.dest == "target")
    assert set(getattr(targets, "choices", {})) == {*TARGETS, "all"}
    assert {"pipeline", "drivers", "selfcal", "fdir"} <= set(TARGETS)


def test_help_lists_without_importing_the_subcommands() -> None:
    probe = (
        "import sys, contextlib, io\n"
        "from gateway import cli\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "    cli.main(['--help'])\n"
        "print(sorted(m for m in sys.modules if m.startswith('gateway.commands.')))\n"
    )
    loaded = run_probe(probe)
    imported = {m for m in cli.COMMANDS.values() if f"gateway.commands.{m}" in loaded}
    assert imported == {m for c, m in cli.COMMANDS.items() if c not in cli.COMMAND_HELP}


def test_a_subcommand_without_help_text_is_imported_for_the_listing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a subcommand merged in without a COMMAND_HELP entry still lists and parses
    monkeypatch.setattr(
        cli, "COMMAND_HELP", {k: v for k, v in cli.COMMAND_HELP.items() if k != "demo"}
    )
    parser = cli.build_parser(None)
    sub = next(a for a in parser._actions if a.dest == "command")
    choices = getattr(sub, "choices", {})
    assert set(choices) == set(cli.COMMANDS)
    assert any(a.dest == "speed" for a in choices["demo"]._actions)  # registered by its module
    args = parser.parse_args(["demo", "--speed", "3"])
    assert args.speed == 3.0 and args.func is not None


@pytest.mark.parametrize("name", sorted(cli.COMMAND_HELP))
def test_help_table_matches_each_modules_own_help(name: str) -> None:
    parser = cli.build_parser(name)
    sub = next(a for a in parser._actions if a.dest == "command")
    helps = {action.dest: action.help for action in sub._choices_actions}
    assert helps[name] == cli.COMMAND_HELP[name]


@pytest.mark.parametrize("argv", [["demo", "--help"], ["bench", "--help"], ["--help"]])
def test_help_shows_no_markup(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "``" not in out and "`" not in out and ":func:" not in out


def test_python_dash_m_gives_one_line_errors() -> None:
    # ``python -m gateway.cli`` loads the module twice (as __main__ and as gateway.cli)
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "analyze", "no-such-layout"],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == cli.EXIT_USAGE, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
