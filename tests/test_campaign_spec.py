"""`companion campaign` specs: the grid's product, [zip] and listed scenarios; files resolved
against the spec's folder; a scenario's identity (its hash) stable across loads and folders,
changed by its inputs' contents and not by run settings or bounds; every bad spec is one line
`spec:line: what` and exit 2 before anything runs (unknown keys, bad values, jobs not built
yet, a survey the planner refuses); the shipped example specs load."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from companion.campaign import jobs
from companion.campaign.driver import check
from companion.campaign.errors import SpecError
from companion.campaign.spec import Scenario, iter_keys, load_spec
from companion.cli import main

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples" / "campaigns"
PARCEL_F = ROOT / "tests" / "fixtures" / "parcels" / "parcel_f.geojson"

GOOD = """\
[campaign]
name = "t"
deadline_s = 600

[fixed]
vehicle = "copter"
controller = "autopilot"
mission = "m.waypoints"
wind_dir_deg = 270

[grid]
wind_m_s = [0.0, 2.0, 4.0]
seed = [1, 2]

[zip]
mass_scale = [0.9, 1.1]
aero_scale = [0.95, 1.05]

[[scenarios]]
wind_m_s = 1.5
seed = 7

[bounds]
cross_track_rms_m = 2.5
"""


def write(folder: Path, text: str, name: str = "spec.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "m.waypoints").write_text(
        "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t44.6\t7.9\t270\t1\n"
        "1\t0\t3\t22\t0\t0\t0\t0\t44.6\t7.9\t10\t1\n")
    path = folder / name
    path.write_text(text)
    return path


def test_grid_zip_and_listed_scenarios(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path, GOOD))
    assert len(spec.scenarios) == 3 * 2 * 2 + 1
    first, last = spec.scenarios[0], spec.scenarios[-1]
    assert (first.wind_m_s, first.seed, first.mass_scale, first.aero_scale) == (
        0.0, 1, 0.9, 0.95)
    assert (spec.scenarios[1].mass_scale, spec.scenarios[1].aero_scale) == (1.1, 1.05)
    assert (spec.scenarios[2].wind_m_s, spec.scenarios[2].seed) == (0.0, 2)
    assert (last.wind_m_s, last.seed, last.mass_scale) == (1.5, 7, 1.0)  # [fixed] + its own
    assert all(s.mission == str(tmp_path / "m.waypoints") for s in spec.scenarios)
    assert spec.varying == ("wind_m_s", "seed", "mass_scale", "aero_scale")
    assert (spec.run.name, spec.run.deadline_s) == ("t", 600.0)
    assert spec.bounds.cross_track_rms_m == 2.5 and spec.bounds.height_fraction == 0.10


def test_a_spec_of_fixed_values_only_is_one_scenario(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path, '[fixed]\nvehicle = "copter"\ncontroller = "autopilot"\n'
                                     'mission = "m.waypoints"\n'))
    assert len(spec.scenarios) == 1 and spec.varying == ()


def test_identity_is_stable_and_follows_the_inputs(tmp_path: Path) -> None:
    keys = [k for k, _ in iter_keys(load_spec(write(tmp_path / "a", GOOD)).scenarios)]
    assert len(set(keys)) == len(keys)
    assert [k for k, _ in iter_keys(load_spec(tmp_path / "a" / "spec.toml").scenarios)] == keys
    # the same spec and files in another folder: the same scenarios
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    assert [k for k, _ in iter_keys(load_spec(tmp_path / "b" / "spec.toml").scenarios)] == keys
    # how a scenario is run and judged is not what it is
    other = GOOD.replace("deadline_s = 600", "deadline_s = 60").replace(
        "cross_track_rms_m = 2.5", "cross_track_rms_m = 1.0")
    assert [k for k, _ in iter_keys(load_spec(write(tmp_path / "c", other)).scenarios)] == keys
    # a mission file with other contents is another scenario
    path = tmp_path / "b" / "m.waypoints"
    path.write_text(path.read_text().replace("\t10\t", "\t20\t"))
    changed = [k for k, _ in iter_keys(load_spec(tmp_path / "b" / "spec.toml").scenarios)]
    assert not set(changed) & set(keys)


def test_a_map_folder_counts_by_its_files(tmp_path: Path) -> None:
    text = '[fixed]\nvehicle = "rover4ws"\ncontroller = "cascade"\nmap = "maps/f"\n'
    (tmp_path / "a" / "maps" / "f" / "rows").mkdir(parents=True)
    (tmp_path / "a" / "maps" / "f" / "rows" / "rows.geojson").write_text("{}")
    (scenario,) = load_spec(write(tmp_path / "a", text)).scenarios
    assert scenario.map == str(tmp_path / "a" / "maps" / "f")
    ((key, _),) = iter_keys([scenario])
    shutil.copytree(tmp_path / "a", tmp_path / "b")  # elsewhere, the same files: the same
    ((moved, _),) = iter_keys(load_spec(tmp_path / "b" / "spec.toml").scenarios)
    assert moved == key
    (tmp_path / "b" / "maps" / "f" / "rows" / "rows.geojson").write_text("{ }")
    ((changed, _),) = iter_keys(load_spec(tmp_path / "b" / "spec.toml").scenarios)
    assert changed != key


FIXED = '[fixed]\nvehicle = "copter"\ncontroller = "autopilot"\nmission = "m.waypoints"\n'


@pytest.mark.parametrize(("text", "line", "says"), [
    (FIXED + "windspeed = 3\n", 5, "unknown key 'windspeed' in [fixed] (known: vehicle,"),
    (FIXED + "[grid]\nseed = [1]\ngust = [1, 2]\n", 7, "unknown key 'gust' in [grid]"),
    (FIXED + "[[scenarios]]\nseed = 1\n[[scenarios]]\nseed = 2\nwnd = 3\n", 9,
     "unknown key 'wnd' in [[scenarios]] #2"),
    (FIXED + "[grids]\nseed = [1]\n", 5, "unknown table 'grids'"),
    ('name = "x"\n' + FIXED, 1, "unknown key 'name'"),
    (FIXED + "[campaign]\ndeadline = 5\n", 6, "unknown key 'deadline' in [campaign]"),
    (FIXED + "[bounds]\nxtrack_m = 5\n", 6, "unknown key 'xtrack_m' in [bounds]"),
    (FIXED + "seed = [1, 2]\n", 5, "[fixed] seed: one value, not a list"),
    (FIXED + "[grid]\nseed = 3\n", 6, "[grid] seed: expected a non-empty list"),
    (FIXED + "[grid]\nseed = [1, 1]\n", 6, "[grid] seed: 1 is listed twice"),
    (FIXED + "wind_m_s = 1\n[grid]\nwind_m_s = [1, 2]\n", 7,
     "'wind_m_s' is in both [fixed] and [grid]"),
    (FIXED + "[zip]\nmass_scale = [0.9, 1.1]\naero_scale = [1.0]\n", 5,
     "[zip]: every list must have one length (mass_scale 2, aero_scale 1)"),
    (FIXED + "[grid]\nwind_m_s = [0, -2]\n", 6, "wind_m_s: must be >= 0, not -2"),
    (FIXED + "loss = 1.0\n", 5, "loss: must be in [0, 1), not 1"),
    (FIXED + "seed = 1.5\n", 5, "seed: expected an integer >= 0, got 1.5"),
    (FIXED.replace('"copter"', '"boat"'), 2, "vehicle: 'boat' is not one of plane, copter"),
    (FIXED.replace('controller = "autopilot"\n', ""), 1, "missing 'controller'"),
    (FIXED.replace("m.waypoints", "nope.waypoints"), 4, "[fixed] mission: no such file "
                                                        "'nope.waypoints'"),
    (FIXED + 'map = "maps/none"\n', 5, "[fixed] map: no such folder 'maps/none'"),
    (FIXED + 'route = "m.waypoints"\n', 5, "[fixed] route: no such folder 'm.waypoints'"),
    (FIXED + "[campaign]\ndeadline_s = 0\n", 6, "deadline_s: must be > 0, not 0"),
    (FIXED + "mass_scale = true\n", 5, "mass_scale: expected a number, got True"),
    (FIXED + "wind_m_s = = 1\n", 5, "not valid TOML: Invalid value"),
    (FIXED + "wind_m_s = [1\n", 5, "not valid TOML: Unclosed array"),
])
def test_a_bad_spec_is_one_line_naming_where(tmp_path: Path, text: str, line: int, says: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, text)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert info.value.line == line, str(info.value)
    assert says in str(info.value) and str(info.value).startswith(f"{path}:{line}: ")
    # the command line: that one line, exit 2, nothing run or written
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"companion campaign: {info.value}"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("text", "says"), [
    ('[fixed]\nvehicle = "copter"\ncontroller = "pid"\nmission = "m.waypoints"\n',
     "cannot run copter/pid: controller 'pid' is unknown for the copter (known: autopilot, "
     "mpc)"),
    ('[fixed]\nvehicle = "rover4ws"\ncontroller = "trmpc"\nmap = "."\n',
     "cannot run rover4ws/trmpc: controller 'trmpc' is unknown for the rover4ws (known: "
     "cascade)"),
    ('[fixed]\nvehicle = "copter"\ncontroller = "autopilot"\n',
     "scenario 1 (vehicle=copter): copter/autopilot flies a mission file: give mission"),
    ('[fixed]\nvehicle = "copter"\ncontroller = "autopilot"\nmission = "m.waypoints"\n'
     "height_m = 10\n", "copter/autopilot flies its mission file as written"),
    ('[fixed]\nvehicle = "copter"\ncontroller = "autopilot"\nmission = "m.waypoints"\n'
     'map = "."\n', "copter/autopilot flies a mission file: map and route do not apply"),
    ('[fixed]\nvehicle = "plane"\ncontroller = "trmpc"\nparcel = "P"\n',
     "plane/trmpc flies a survey (parcel and height_m) or a mission file (mission)"),
    ('[fixed]\nvehicle = "copter"\ncontroller = "mpc"\n',
     "copter/mpc drives a `companion map build` folder: give map"),
    ('[fixed]\nvehicle = "rover4ws"\ncontroller = "cascade"\nmap = "."\n'
     'mission = "m.waypoints"\n', "rover4ws/cascade follows the map's rows: parcel, height_m"),
])
def test_a_spec_that_cannot_run_is_refused_before_anything_runs(
        tmp_path: Path, text: str, says: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, text.replace('"P"', f'"{PARCEL_F}"'))
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not (out / "scenarios").exists()  # no scenario started


def test_a_job_this_companion_run_does_not_take_is_one_line_naming_the_pair(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
        ) -> None:
    # a pair whose command line no build of `companion run` takes (an option it has not got)
    monkeypatch.setitem(jobs.JOBS, ("copter", "future"), jobs.Job(
        ("--flight-plan", "{mission}"), "mission", "a job from the future"))
    path = write(tmp_path, FIXED.replace('"autopilot"', '"future"'))
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"companion campaign: {path}: cannot run copter/future: copter/future (a "
                   "job from the future): this build's `companion run` refuses `--vehicle "
                   "copter --flight-plan m.waypoints`: unrecognized arguments: --flight-plan "
                   f"{tmp_path / 'm.waypoints'}")
    assert not out.exists()  # refused before anything is written


def test_each_pair_runs_its_jobs_command_line() -> None:
    """The contracts of `companion run` (docs: README, companion run's docstring) as the
    campaign fills them in; optional arguments left out when the scenario has no value."""
    plane = Scenario("plane", "trmpc", parcel="/p.geojson", height_m=150.0, terrain="parcel-f")
    assert jobs.companion_args(plane, "/m/s.waypoints") == [
        "--controller", "trmpc", "--mission", "/m/s.waypoints", "--terrain", "parcel-f"]
    flat = Scenario("plane", "mpc", parcel="/p.geojson", height_m=150.0)
    assert jobs.companion_args(flat, "/m/s.waypoints") == [
        "--controller", "mpc", "--mission", "/m/s.waypoints"]
    copter = Scenario("copter", "autopilot", mission="/c.waypoints")
    assert jobs.companion_args(copter, "/c.waypoints") == ["--mission", "/c.waypoints"]
    for vehicle, controller in (("copter", "mpc"), ("rover4ws", "cascade")):
        alone = Scenario(vehicle, controller, map="/maps/f")
        assert jobs.companion_args(alone, None) == ["--map", "/maps/f"]
        routed = Scenario(vehicle, controller, map="/maps/f", route="/routes/r")
        assert jobs.companion_args(routed, None) == ["--map", "/maps/f", "--route", "/routes/r"]


@pytest.mark.parametrize(("vehicle", "controller", "keys"), [
    ("plane", "trmpc", f'parcel = "{PARCEL_F}"\nheight_m = 150.0\nterrain = "parcel-f"\n'),
    ("plane", "mpc", f'parcel = "{PARCEL_F}"\nheight_m = 150.0\n'),
    ("copter", "mpc", 'map = "maps"\n'),
    ("rover4ws", "cascade", 'map = "maps"\nroute = "maps"\n'),
])
def test_a_pair_runs_when_this_builds_companion_run_takes_its_job(
        tmp_path: Path, vehicle: str, controller: str, keys: str) -> None:
    """The jobs being built on other branches: a spec error naming the pair and `companion
    run`'s own reason while this build refuses the job's command line, and taken as it is once
    the job is here (the check asks `companion run`, it does not keep a list)."""
    (tmp_path / "maps").mkdir()
    path = write(tmp_path, f'[fixed]\nvehicle = "{vehicle}"\ncontroller = "{controller}"\n'
                           + keys)
    spec = load_spec(path)
    (scenario,) = spec.scenarios
    problem = jobs.command_problem(vehicle, jobs.companion_args(scenario, None))
    if problem is None:
        check(spec)
    else:
        with pytest.raises(SpecError) as info:
            check(spec)
        text = str(info.value)
        assert len(text.splitlines()) == 1
        assert text.startswith(f"{path}: cannot run {vehicle}/{controller}: ")
        assert text.endswith(problem)


def test_the_shipped_examples() -> None:
    fig12 = load_spec(EXAMPLES / "fig12_heights.toml")
    assert {s.height_m for s in fig12.scenarios} == {59.04, 104.52, 150.0}
    assert sorted({s.turbulence_m_s for s in fig12.scenarios}) == [0.0, 1.0]
    assert {s.pair for s in fig12.scenarios} == {("plane", "trmpc")}
    sweep = load_spec(EXAMPLES / "robustness.toml")
    assert len(sweep.scenarios) == 2 * 6 * 3 * 5
    assert {(s.mass_scale, s.aero_scale) for s in sweep.scenarios} == {
        (0.9, 0.9), (1.0, 1.0), (1.1, 1.1)}
    assert {s.pair for s in sweep.scenarios} == {("plane", "trmpc"), ("plane", "mpc")}
    # runnable exactly when this build's `companion run` flies the plane's survey job
    for spec in (fig12, sweep):
        if jobs.command_problem("plane", ["--controller", "trmpc", "--terrain", "parcel-f"]):
            with pytest.raises(SpecError, match=r": cannot run plane/trmpc"):
                check(spec)
        else:
            check(spec)


def test_workers_go_with_a_local_cluster_only(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, FIXED)
    assert main(["campaign", str(path), "--out", str(tmp_path / "o"), "--scheduler",
                 "tcp://127.0.0.1:9", "--workers", "2"]) == 2
    assert "--workers is for the LocalCluster" in capsys.readouterr().err
    assert main(["campaign", str(path), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "--workers must be >= 1, not 0" in capsys.readouterr().err
