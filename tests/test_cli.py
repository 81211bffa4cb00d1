"""The command line as a whole: every command has help text and is documented in the README."""
from pathlib import Path

from click.testing import CliRunner

from emse3_cli import __version__
from emse3_cli.cli import main

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_version_and_help():
    r = CliRunner().invoke(main, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0
    for name in ("run", "synth", "eval", "demo"):
        assert name in main.commands


def test_every_command_has_help_and_is_in_the_readme():
    for name, cmd in main.commands.items():
        r = CliRunner().invoke(main, [name, "--help"])
        assert r.exit_code == 0, name
        assert (cmd.help or "").strip(), f"{name} has no help text"
        for p in cmd.params:
            if p.param_type_name == "option" and p.name != "help":
                assert getattr(p, "help", None), f"{name} --{p.name} has no help text"
        assert f"emse3 {name}" in README, f"`emse3 {name}` is not documented in README.md"


def test_readme_opens_with_the_two_commands():
    head = README.split("```bash", 1)[1].split("```", 1)[0]
    lines = [line for line in head.splitlines() if line.strip() and not line.startswith("#")]
    assert len(lines) == 2
    assert "emse3 demo" in lines[0] and "pytest" in lines[1]
    assert lines[1].strip() in (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()


def test_unknown_command_is_a_clear_error():
    r = CliRunner().invoke(main, ["nope"])
    assert r.exit_code != 0 and "No such command" in r.output
