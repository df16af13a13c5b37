"""docker-compose.yml: the demo as services from the project's one Dockerfile, wired by service
names. Every service's command is one of the package's console scripts with subcommands and
options that exist (its parser accepts the whole command line, and ``--help`` of its
subcommand runs); a service marked ``x-coming`` names a command that does not exist yet, and
this test fails once it does (drop the mark then). Each vehicle has its SITL and its companion,
and the companion talks to its own SITL's port by the SITL service's name."""

from __future__ import annotations

import argparse
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

import companion.cli
import mission_io.cli
import sitl.cli
from companion.demo.layout import OutLayout
from mission_io.link.urls import parse_url

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "docker-compose.yml"

#: each console script's argparse parser, by the name pyproject.toml gives the script
PARSERS: dict[str, Callable[[], argparse.ArgumentParser]] = {
    "companion": companion.cli._parser,
    "mission-io": mission_io.cli._parser,
    "sitl": sitl.cli.build_parser,
}
VEHICLES = ("plane", "copter", "rover")


def services() -> dict[str, dict[str, Any]]:
    data = yaml.safe_load(COMPOSE.read_text())
    result: dict[str, dict[str, Any]] = data["services"]
    return result


def console_scripts() -> dict[str, str]:
    scripts: dict[str, str] = tomllib.loads((ROOT / "pyproject.toml").read_text())[
        "project"]["scripts"]
    return scripts


def subcommand_path(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """The leading words of `argv` that name (nested) subcommands of `parser`."""
    path: list[str] = []
    current = parser
    for word in argv:
        actions = [a for a in current._actions if isinstance(a, argparse._SubParsersAction)]
        if not actions or word not in actions[0].choices:
            break
        path.append(word)
        current = actions[0].choices[word]
    return path


def check_command(argv: list[str]) -> str | None:
    """None if the package has this command line, else why not (argparse's own message)."""
    program, *rest = argv
    if program not in console_scripts():
        return f"{program!r} is not a console script of pyproject.toml"
    parser = PARSERS[program]()
    parser.exit_on_error = False
    errors: list[str] = []

    def record(message: str) -> None:
        errors.append(message)
        raise SystemExit(2)

    def no_exit_errors(p: argparse.ArgumentParser) -> None:
        p.error = record  # type: ignore[method-assign,assignment]
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    no_exit_errors(sub)

    no_exit_errors(parser)
    try:
        parser.parse_args(rest)
    except SystemExit:
        return errors[0] if errors else "exited"
    except argparse.ArgumentError as exc:
        return str(exc)
    # and the installed script runs its subcommand's --help
    script = Path(sys.executable).parent / program
    path = subcommand_path(parser, rest)
    done = subprocess.run([str(script), *path, "--help"], capture_output=True, text=True,
                          timeout=120, check=False)
    if done.returncode != 0:
        return f"{program} {' '.join(path)} --help: exit {done.returncode}: {done.stderr}"
    return None


def test_every_service_is_built_from_the_one_dockerfile() -> None:
    assert (ROOT / "Dockerfile").is_file()
    for name, service in services().items():
        assert service.get("build") == ".", name
        assert service.get("image") == "vineyard-companion", name
        assert "demo-out:/demo-out" in service.get("volumes", []), name


def test_each_vehicle_has_a_sitl_and_a_companion_wired_by_name() -> None:
    s = services()
    sysids = set()
    for vehicle in VEHICLES:
        sim, comp = s[f"sitl-{vehicle}"]["command"], s[f"companion-{vehicle}"]["command"]
        assert sim[:1] == ["sitl"] and comp[:2] == ["companion", "run"]
        listen = parse_url(sim[sim.index("--connect") + 1])
        talk = parse_url(comp[comp.index("--connect") + 1])
        assert listen.kind == "udpin" and listen.host == "0.0.0.0"
        assert talk.kind == "udpout"
        assert (talk.host, talk.port) == (f"sitl-{vehicle}", listen.port)
        assert f"sitl-{vehicle}" in s[f"companion-{vehicle}"]["depends_on"]
        sysids.add(sim[sim.index("--sysid") + 1])
    assert len(sysids) == len(VEHICLES)
    assert "coordinator" in s


def test_dependencies_name_services() -> None:
    s = services()
    for name, service in s.items():
        for dependency in service.get("depends_on", {}):
            assert dependency in s, f"{name} depends on {dependency}, which is no service"


@pytest.mark.parametrize("name", sorted(services()))
def test_every_service_command_exists_in_the_package(name: str) -> None:
    service = services()[name]
    argv = service["command"]
    assert isinstance(argv, list) and all(isinstance(w, str) for w in argv), \
        f"{name}: write the command as a list (exec form), not a shell string"
    problem = check_command(argv)
    if "x-coming" in service:
        assert problem is not None, (
            f"{name}: {' '.join(argv[:2])} exists now: remove the service's x-coming mark")
        assert "invalid choice" in problem, problem  # the coming subcommand, nothing else
    else:
        assert problem is None, f"{name}: {' '.join(argv)}: {problem}"


def test_the_coordinator_is_the_demo_on_the_services_files() -> None:
    """The coordinator runs `companion demo` (no longer marked x-coming) in the folder the
    services fill, laid out as the demo lays out its own (`companion.demo.layout`)."""
    s = services()
    coordinator = s["coordinator"]
    assert "x-coming" not in coordinator
    argv = coordinator["command"]
    assert argv[:2] == ["companion", "demo"]
    layout = OutLayout(Path(argv[argv.index("--out") + 1]))
    built = s["map"]["command"]
    assert Path(built[built.index("--out") + 1]) == layout.seen
    synth = s["cloud"]["command"]
    assert Path(synth[synth.index("--out") + 1]) == layout.cloud
    assert str(layout.map) in s["field-plan"]["command"]


def test_a_command_that_does_not_exist_is_caught() -> None:
    assert check_command(["companion", "fly-away"]) is not None
    assert "unrecognized arguments" in str(check_command(
        ["companion", "map", "build", "c.laz", "--out", "d", "--colour", "red"]))
    assert check_command(["sitl", "--vehicle", "boat", "--autopilot", "px4", "--connect",
                          "udpin:0.0.0.0:1"]) is not None
    assert check_command(["docker", "run"]) is not None
