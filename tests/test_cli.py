"""Every command's bad arguments are one ``error: ...`` line on stderr and exit code 2, as
the README promises for every failure; ``--help`` still prints the usage."""

import importlib

import pytest

# (command, arguments with a mistyped option (the last but one), arguments missing a required
# one, its name)
CASES = [
    ("run", ["--config", "c.toml", "--seed", "3"], ["--out", "x"], "--config"),
    ("plot", ["RUN", "--gallery", "3"], [], "run_dir"),
    ("report", ["RUN", "--ouput", "x"], [], "run_dir"),
    ("export", ["RUN", "--design", "0", "--out", "x", "--thikness", "5"], ["RUN", "--out", "x"],
     "--design"),
    ("analyse", ["RUN", "--front", "1"], [], "run_dir"),
]


def _error_line(main, argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    captured = capsys.readouterr()
    assert exit_info.value.code == 2
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    return lines[0]


@pytest.mark.parametrize("command, mistyped, missing, name", CASES, ids=[c[0] for c in CASES])
def test_bad_arguments_are_one_error_line(command, mistyped, missing, name, capsys):
    main = importlib.import_module(f"pdns_jax.{command}").main
    line = _error_line(main, mistyped, capsys)
    assert "unrecognized arguments" in line and mistyped[-2] in line, line
    line = _error_line(main, missing, capsys)
    assert "required" in line and name in line, line
    assert f"python -m pdns_jax.{command} --help" in line


@pytest.mark.parametrize("command", [c[0] for c in CASES])
def test_help_prints_the_usage(command, capsys):
    main = importlib.import_module(f"pdns_jax.{command}").main
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: python -m pdns_jax.{command}")
