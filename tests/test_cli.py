"""Mistakes on the command line: each is refused before anything starts, in one line naming the option."""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from launch.cli import build_parser
from launch.cli import main as swarm_main
from tests.procs import ROOT, env, free_port, stopped_while_writing, swarm_cmd


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["launch", "paper", "--speed", "0"], "argument --speed: must be > 0, got 0"),
        (["launch", "paper", "--speed", "-1"], "argument --speed: must be > 0, got -1"),
        (["launch", "paper", "--speed", "fast"], "argument --speed: expected a number, got 'fast'"),
        (["launch", "paper", "--window", "0"], "argument --window: must be >= 1, got 0"),
        (["launch", "paper", "--dashboard-port", "70000"],
         "argument --dashboard-port: must be a port from 1 to 65535, got 70000"),
        (["sim", "paper", "--robots", "5", "--topology", "tree", "--branching", "0"],
         "argument --branching: must be >= 1, got 0"),
        (["sim", "paper", "--record-every", "0"], "argument --record-every: must be >= 1, got 0"),
        (["dashboard", "--port", "0"], "argument --port: must be a port from 1 to 65535, got 0"),
        (["launch", "paper", "--listen", "tcp/127.0.0.1:99999"],
         "argument --listen: must have a port from 0 to 65535, got 'tcp/127.0.0.1:99999'"),
        (["fault", "--connect", "tcp/[::1]:70000", "*:drop=0.1"],
         "argument --connect: must have a port from 0 to 65535, got 'tcp/[::1]:70000'"),
    ],
)
def test_a_bad_option_value_is_refused_by_the_parser(argv: list[str], message: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2
    cmd = "swarm " + argv[0]
    assert capsys.readouterr().err.strip().splitlines() == [f"{cmd}: {message} (see {cmd} --help)"]  # one line


def commands() -> list[tuple[str, list[str]]]:
    """Every sub-command, and those under it (swarm bench faults): its name, and the arguments it needs."""
    needs = {"sim": ["paper"], "launch": ["paper"], "report": ["paper", "folder"], "fault": ["*:drop=0.1"]}
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    out = []
    for name, parser in sub.choices.items():
        out.append((f"swarm {name}", [name, *needs.get(name, [])]))
        out += [(f"swarm {name} {inner}", [name, inner]) for a in parser._actions
                if isinstance(a, argparse._SubParsersAction) for inner in a.choices]
    return out


@pytest.mark.parametrize(("name", "argv", "unknown"), [
    *((name, argv, ["--no-such-option"]) for name, argv in commands()),
    ("swarm launch", ["launch", "paper"], ["--record-every", "2"]),  # an option of swarm sim's
])
def test_an_unknown_option_is_refused_in_the_name_of_its_command(name: str, argv: list[str], unknown: list[str],
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """It said "swarm: unrecognized arguments: ... (see swarm --help)", whose help lists only the commands."""
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*argv, *unknown])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"{name}: unrecognized arguments: {' '.join(unknown)} (see {name} --help)"]


def test_every_option_of_swarm_fault_has_a_help_text(capsys: pytest.CaptureFixture[str]) -> None:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert [a.dest for a in sub.choices["fault"]._actions if not a.help] == []
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["fault", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--zenoh-config FILE a standard Zenoh JSON5 config" in text, text


@pytest.fixture()
def bad_config(tmp_path: Path) -> Path:
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "client", bogus')
    return path


BAD_CONFIG = "at line:column 1:9, expected boolean or null"


@pytest.mark.parametrize("cmd", [["launch", "paper"], ["dashboard"], ["fault", "--clear"]])
def test_a_broken_zenoh_config_is_named(cmd: list[str], bad_config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert swarm_main([*cmd, "--zenoh-config", str(bad_config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(f"--zenoh-config {bad_config}: {BAD_CONFIG}"), err


def test_a_missing_zenoh_config_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nowhere.json5"
    assert swarm_main(["launch", "paper", "--zenoh-config", str(missing)]) == 2
    assert capsys.readouterr().err.strip() == f"swarm: --zenoh-config {missing}: no such file"


@pytest.mark.parametrize("module", ["launch.router", "agents"])
def test_a_process_given_a_broken_zenoh_config_names_it(module: str, bad_config: Path) -> None:
    argv = [sys.executable, "-m", module, "--zenoh-config", str(bad_config)]
    if module == "agents":
        argv += ["paper", "--id", "m"]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
    assert res.returncode == 2, res
    assert res.stderr.strip().endswith(f"--zenoh-config {bad_config}: {BAD_CONFIG}"), res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_listen_and_connect_together_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    code = swarm_main(["launch", "paper", "--listen", "tcp/127.0.0.1:7447", "--connect", "tcp/127.0.0.1:7448"])
    assert code == 2
    assert "give one or the other" in capsys.readouterr().err


def test_robots_that_would_meet_on_the_path_are_warned_about(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """A generated chain of 25 on the paper's path: m and s21, 63 s apart, nearly meet once a period (62.83 s)."""
    import json

    out = tmp_path / "run"
    assert swarm_main(["sim", "paper", "--robots", "25", "--duration", "64", "--dt", "0.05", "--quiet",
                       "--out", str(out)]) == 0
    assert ("warning: robots m and s21 come within 0.012 m of each other on the path (2 delta = 0.2 m)"
            in capsys.readouterr().err)
    pair = json.loads((out / "summary.json").read_text())["closest_pair"]
    assert pair["robots"] == ["m", "s21"] and pair["margin"] == pytest.approx(0.0118 - 0.2, abs=1e-3)


def test_a_duration_of_no_whole_number_of_ticks_is_warned_about(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert swarm_main(["sim", "paper", "--duration", "1.234", "--dt", "0.1", "--quiet", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().err.splitlines() == [
        "warning: duration 1.234 s is not a whole number of ticks of dt = 0.1 s: the run has 12 ticks, 1.2 s"]
    assert swarm_main(["sim", "paper", "--duration", "0.3", "--dt", "0.1", "--quiet", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().err == ""  # 3 ticks (0.1 * 3 is not 0.3 in floating point)


def test_robots_of_the_same_total_delay_get_one_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (ROOT / "swarm" / "scenarios" / "paper.toml").read_text()
    (tmp_path / "same.toml").write_text(text.replace('parent = "s1"', 'parent = "m"'))  # s2 beside s1, 3 s behind m
    assert swarm_main(["sim", str(tmp_path / "same.toml"), "--duration", "1", "--quiet", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["warning: robots s1 and s2 have the same total delay behind the root: they converge onto the "
                   "same point"], err


@pytest.mark.parametrize("argv", [["launch", "paper", "--listen", "foo"], ["launch", "paper", "--connect", "tcp 1"],
                                  ["fault", "--connect", "127.0.0.1:7447", "*:drop=0.1"],
                                  ["dashboard", "--connect", "localhost"]])
def test_an_endpoint_without_its_protocol_is_refused_in_one_line(argv: list[str],
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(argv)
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447" in line, line


def test_zenoh_refusing_a_config_value_is_one_line_naming_it() -> None:
    from launch.zenoh_config import ZenohConfigError, client_config

    with pytest.raises(ZenohConfigError) as exc:
        client_config(["tcp/127.0.0.1:7447", "nonsense"])
    assert str(exc.value).startswith("connect/endpoints tcp/127.0.0.1:7447, nonsense: Endpoints must be of the form")
    assert "\n" not in str(exc.value) and "Json5Err" not in str(exc.value)


@pytest.mark.parametrize(("argv", "message"), [
    (["sim", "paper", "--topology", "star"], "swarm: --topology shapes a generated formation: give --robots N too"),
    (["sim", "paper", "--robots", "5", "--branching", "3"], "swarm: --branching is the children per robot of "
                                                            "--topology tree"),
    (["launch", "paper", "--clock", "lockstep", "--speed", "2"],
     "swarm: --speed is for --clock realtime (this run's clock is lockstep)"),
    (["launch", "paper", "--window", "5"], "swarm: --window is for --clock lockstep (this run's clock is realtime)"),
    (["launch", "paper", "--kill", "s1@80"], "swarm: --kill s1@80: the run's last tick is at t = 79.99 s"),
    (["launch", "paper", "--kill", "m@79.995"], "swarm: --kill m@79.995: the run's last tick is at t = 79.99 s"),
    (["launch", "paper", "--dashboard-port", "9000"],
     "swarm: --dashboard-port is for the dashboard, which --no-dashboard leaves out"),
    (["launch", "paper", "--dashboard-host", "0.0.0.0"],
     "swarm: --dashboard-host is for the dashboard, which --no-dashboard leaves out"),
])
def test_an_option_that_would_change_nothing_is_refused(argv: list[str], message: str, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert swarm_main([*argv, "--no-dashboard" if argv[0] == "launch" else "--quiet", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == message


@pytest.mark.parametrize(("extra", "warning"), [
    ('[[fault]]\nlink = "m->s1"\ndrop = 0.1\n', "warning: left's 1 [[fault]] table(s) are left out: faults act on the "
     "links between robot processes (swarm launch); swarm sim has none"),
    ("", "warning: left's keys brake_time, restart are left out: they say what a robot does when its parent's "
     "samples stop or it dies, which happens between robot processes (swarm launch); in swarm sim neither does"),
    ("restart", "warning: left's key restart is left out: it says what a robot does when its parent's samples stop or "
     "it dies, which happens between robot processes (swarm launch); in swarm sim neither does"),
])
def test_sim_says_what_of_a_scenario_it_leaves_out(tmp_path: Path, extra: str, warning: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    policy = {"": "brake_time = 5.0\nrestart = true\n", "restart": "restart = true\n"}.get(extra, "")
    extra = "" if extra == "restart" else extra
    (tmp_path / "left.toml").write_text(f'name = "left"\nduration = 1.0\n{policy}[reference]\ntype = "lissajous"\n'
                                        f'[formation]\ntopology = "chain"\nrobots = 2\n{extra}')
    assert swarm_main(["sim", str(tmp_path / "left.toml"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert capsys.readouterr().err.strip() == warning
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(tmp_path / "p"), "--quiet"]) == 0
    assert "left out" not in capsys.readouterr().err


def test_robots_that_came_closer_than_two_delta_are_named_after_the_run(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    # A generated star: its siblings head for their parent's initial pose until their own delays pass.
    assert swarm_main(["sim", "paper", "--robots", "5", "--topology", "star", "--duration", "6", "--out",
                       str(tmp_path), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert re.search(r"warning: s2 and s4 came within [\d.e-]+ m of each other at t = 3\.3\d s, closer than 2 delta "
                     r"\(0\.2 m\)", err), err
    near = json.loads((tmp_path / "summary.json").read_text())["closest_approach"]
    assert near["robots"] == ["s2", "s4"] and near["distance"] < 1e-6 and 3.3 <= near["t"] < 3.4


def test_a_sim_too_large_for_the_memory_is_refused_before_it_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import launch.sim_cmd

    monkeypatch.setattr(launch.sim_cmd, "available_memory", lambda: 2**30)
    assert swarm_main(["sim", "paper", "--robots", "1000", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("swarm: this run needs about 1.") and "(8000 recorded ticks x 1000 robots), more than " \
        "the 1 GiB available: record fewer ticks (--record-every K)" in err, err
    assert not (tmp_path / "a" / "trajectory.csv").exists()
    # a tenth of the ticks fits
    assert launch.sim_cmd.room_problem(launch.sim_cmd.scenario_from_args(
        build_parser().parse_args(["sim", "paper", "--robots", "1000"])), 10, tmp_path) is None


def test_a_sim_whose_file_would_not_fit_on_the_disk_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    import launch.sim_cmd

    real = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(launch.sim_cmd.shutil, "disk_usage", lambda p: real._replace(free=10**6))
    assert swarm_main(["sim", "paper", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"swarm: --out {tmp_path / 'a'}: trajectory.csv would take about 0.00576 GB (8000 recorded ticks x 3 robots), "
        "more than the 0.001 GB free there: record fewer ticks (--record-every K), shorten --duration, raise --dt or "
        "use fewer --robots")


def test_running_out_of_memory_is_one_line(monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import launch.cli
    from swarm.cli import main as script_main

    def exhausted(argv: list[str] | None) -> int:
        raise MemoryError

    monkeypatch.setattr(launch.cli, "main", exhausted)
    assert script_main(["sim", "paper"]) == 1
    assert capsys.readouterr().err == "swarm: out of memory: try a smaller run (fewer robots or recorded ticks)\n"


def test_a_generated_formation_larger_than_the_machine_takes_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "paper", "--robots", "1000001"])
    assert "argument --robots: must be at most 1000000, got 1000001" in capsys.readouterr().err


def test_more_robot_processes_than_the_memory_holds_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    import launch.launch_cmd

    monkeypatch.setattr(launch.launch_cmd, "available_memory", lambda: 2**30)
    assert swarm_main(["launch", "paper", "--robots", "100", "--no-dashboard", "--out", str(tmp_path / "a")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "swarm: 100 robot processes need about 1.17 GiB (~12 MiB each), more than the 1 GiB available: use fewer "
        "--robots, or --skip some and start them on other hosts")
    assert launch.launch_cmd.robots_memory_problem(85) is None  # those started elsewhere (--skip) do not count


def test_a_run_too_large_for_its_delay_histories_names_them(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """At dt = 1e-9 the paper's 3 s delay is 3e9 samples a follower, whatever is recorded; the earlier run's
    results in the folder stay, as the run is refused before the folder is touched."""
    out = tmp_path / "a"
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(out), "--quiet"]) == 0
    before = (out / "summary.json").read_text()
    assert swarm_main(["sim", "paper", "--duration", "1e-6", "--dt", "1e-9", "--record-every", "1000",
                       "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert re.fullmatch(r"swarm: this run needs about \d+ GiB of memory \(the followers' delay histories, 3 s / dt = "
                        r"3e\+09 samples each\), more than the [\d.]+ GiB available: raise --dt, or shorten the "
                        r"scenario's delay", err), err
    assert (out / "summary.json").read_text() == before
    new = tmp_path / "new" / "deeper"
    assert swarm_main(["sim", "paper", "--duration", "1e-6", "--dt", "1e-9", "--record-every", "1000",
                       "--out", str(new), "--quiet"]) == 2
    assert not (tmp_path / "new").exists()  # the folders made for it go with the refused run


def test_an_empty_out_is_refused_rather_than_taken_for_the_current_folder(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in (["sim", "paper"], ["launch", "paper"], ["report", "paper", "."]):
        with pytest.raises(SystemExit):
            build_parser().parse_args([*cmd, "--out", ""])
        assert "argument --out: expected a folder, got an empty name (give . for the current folder)" in \
            capsys.readouterr().err


def test_a_new_run_removes_the_earlier_runs_figures(tmp_path: Path) -> None:
    out = tmp_path / "a"
    out.mkdir()
    for name in ("fig3.png", "fig6.png", "notes.txt"):
        (out / name).write_text("earlier")
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "summary.json", "trajectory.csv"]


def test_a_sim_stopped_half_way_leaves_the_earlier_results_whole(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C while simulating or writing: the new files were being written aside, so the folder holds the last
    run's, untouched, and no file cut short."""
    import launch.sim_cmd

    out = tmp_path / "a"
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(out), "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def stopped(path: Path, *args: object, **kwargs: object) -> None:
        path.write_text("t,robot\n0.0,m")  # half a file
        raise KeyboardInterrupt

    monkeypatch.setattr(launch.sim_cmd, "write_trajectory", stopped)
    with pytest.raises(KeyboardInterrupt):
        swarm_main(["sim", "paper", "--duration", "2", "--out", str(out), "--quiet"])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(before) == ["summary.json", "trajectory.csv"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_sim_stopped_by_a_signal_while_writing_leaves_the_earlier_results_whole(tmp_path: Path,
                                                                                  sig: signal.Signals) -> None:
    """`timeout`, a job scheduler or a closed terminal stop a run as Ctrl-C does: it ended at once where it was,
    leaving its half-written trajectory.csv in a hidden folder of --out until the next run there."""
    out = tmp_path / "a"
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(out), "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    res = stopped_while_writing("launch.sim_cmd", "write_trajectory", sig,
                                ["sim", "paper", "--duration", "2", "--out", str(out), "--quiet"])
    assert res.returncode == 128 + sig, res
    assert res.stderr.strip().splitlines() == [f"swarm: stopped by {sig.name}"], res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(before) == ["summary.json", "trajectory.csv"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_launch_stopped_while_writing_its_results_leaves_the_earlier_ones_and_says_so(
        tmp_path: Path, sig: signal.Signals) -> None:
    """Once the run is over, a stop signal stops the writing of its results (the figures of --plot take seconds):
    it used to be taken for the run's own Ctrl-C, and the launch wrote everything and exited 0."""
    out = tmp_path / "a"
    argv = ["launch", "paper", "--clock", "lockstep", "--duration", "1", "--no-dashboard", "--quiet",
            "--listen", f"tcp/127.0.0.1:{free_port()}", "--out", str(out)]
    first = subprocess.run(swarm_cmd(*argv), capture_output=True, text=True, timeout=120, env=env(), cwd=ROOT)
    assert first.returncode == 0 and (out / "summary.json").exists(), first.stderr
    argv[argv.index("--listen") + 1] = f"tcp/127.0.0.1:{free_port()}"
    res = stopped_while_writing("launch.launch_cmd", "write_results", sig, [*argv[:5], "2", *argv[6:]])
    assert res.returncode == 128 + sig, res
    assert res.stderr.strip().splitlines()[-1] == (
        f"swarm: stopped by {sig.name} while writing the run's results: none written; the robots' own records are "
        f"in {out / 'robots'} (`swarm report paper --duration 2.0 {out} --out {out}` joins them)"), res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["logs", "robots"]  # (a launch clears --out as it starts)
    assert len((out / "robots" / "m.csv").read_text().splitlines()) == 200  # the new run's own records are there
    joined = subprocess.run(swarm_cmd("report", "paper", "--duration", "2.0", str(out), "--out", str(out), "--quiet"),
                            capture_output=True, text=True, timeout=120, env=env(), cwd=ROOT)
    assert joined.returncode == 0 and len((out / "trajectory.csv").read_text().splitlines()) == 601, joined.stderr


def test_a_stop_signal_the_caller_ignores_stays_ignored(tmp_path: Path) -> None:
    """Under nohup a closed terminal must not stop the run."""
    out = tmp_path / "a"
    res = stopped_while_writing("launch.sim_cmd", "write_trajectory", signal.SIGHUP,
                                ["sim", "paper", "--duration", "1", "--out", str(out), "--quiet"], ignored=True)
    assert res.returncode == 0, res
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trajectory.csv"]


def test_the_summary_table_keeps_its_numbers_whole_in_80_columns(tmp_path: Path) -> None:
    from rich.console import Console

    from launch.sim_cmd import print_summary

    assert swarm_main(["sim", "paper", "--duration", "5", "--out", str(tmp_path), "--quiet"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    numbers = [format(summary["robots"]["s2"][key], ".2e") for key in ("final_e12", "rms_e12", "final_e3")]
    for width, framed in ((80, False), (120, True)):
        console = Console(width=width, record=True)
        print_summary(console, summary)
        text = console.export_text()
        assert "…" not in text and all(n in text for n in numbers) and ("┃" in text) == framed, text
        assert max(len(line) for line in text.splitlines()) <= width
    for width in (72, 60, 40):  # too narrow even without borders: whole numbers, the terminal wraps the lines
        console = Console(width=width, record=True)
        print_summary(console, summary)
        text = console.export_text()
        assert "…" not in text and all(n in text for n in numbers), (width, text)


def test_the_summary_table_of_a_large_formation_shows_its_worst_robots(capsys: pytest.CaptureFixture[str]) -> None:
    from rich.console import Console

    from launch.sim_cmd import SUMMARY_ROWS, print_summary, shown_robots

    robots = {f"r{i}": {"parent": None if i == 0 else f"r{i - 1}", "initial_e12": 1.0, "final_e12": float(i % 97),
                        "rms_e12": 0.0, "final_e3": 0.0, "observer_rms": None, "min_distance": 0.5,
                        "collision_margin": None} for i in range(500)}
    robots["r7"]["final_e12"] = None  # it did not run to the end: shown first
    shown = shown_robots(robots)
    assert len(shown) == SUMMARY_ROWS and "r7" in shown and shown == sorted(shown, key=lambda r: int(r[1:]))
    assert {robots[r]["final_e12"] for r in shown} - {None} <= set(range(88, 97))
    summary = {"robots": robots, "scenario": "x", "duration": 1.0, "dt": 0.01, "min_distance": 0.5,
               "two_delta": 0.2, "wall_time_s": 1.0}
    console = Console(width=200, record=True)
    print_summary(console, summary)
    text = console.export_text()
    assert "the 40 of 500 robots with the largest final |(e1,e2)|" in text and " r96 " in text and " r10 " not in text
    quiet = Console(width=200, record=True, quiet=True)
    print_summary(quiet, summary)
    assert quiet.export_text() == ""


def test_a_robot_whose_numbers_diverge_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "g.toml"
    # 1e6 m from its path: its speed (alpha = 1) is 1.9e6 m/s, beyond what a message carries (a robot stops there)
    sc.write_text('name = "g"\nduration = 1.0\nalpha = 1.0\n[reference]\ntype = "lissajous"\n[[robot]]\nid = "m"\n'
                  'pose = [0.3, -0.4, 0]\n[[robot]]\nid = "s1"\nparent = "m"\npose = [-9e5, -0.8, 0.3]\n'
                  'gains = [1.9, 1, 1]\n')
    assert swarm_main(["sim", str(sc), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert capsys.readouterr().err.strip().splitlines() == [
        "warning: robot s1's state went beyond 1e6 (or NaN) at t = 0.00 s: its gains, limits or initial errors are "
        "beyond what the law handles (a robot process stops there, its messages carry no more); the figures after "
        "it are of its finite ticks only"]
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["diverged"] == {"s1": 0.0}
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(tmp_path / "p"), "--quiet"]) == 0
    assert json.loads((tmp_path / "p" / "summary.json").read_text())["diverged"] == {}


def test_an_out_folder_that_cannot_be_made_is_named_before_the_disk_is_measured(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The disk was measured first, at the nearest folder that exists: under /proc, "more than the 0 GB free
    there" (as here, where the disk is made to have no room)."""
    import shutil

    import launch.sim_cmd

    real = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(launch.sim_cmd.shutil, "disk_usage", lambda p: real._replace(free=0))
    (tmp_path / "a-file").write_text("")
    assert swarm_main(["sim", "paper", "--duration", "1", "--out", str(tmp_path / "a-file" / "run"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == \
        f"swarm: --out {tmp_path / 'a-file' / 'run'}: {tmp_path / 'a-file'} is a file, not a folder"


@pytest.mark.parametrize("cmd", [["sim", "paper", "--quiet"],
                                 ["launch", "paper", "--no-dashboard", "--listen", "tcp/127.0.0.1:19431"]])
def test_an_out_folder_that_is_a_file_is_called_one(cmd: list[str], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """mkdir's "File exists" read as if the folder were there and could not be used."""
    (tmp_path / "a-file").write_text("mine")
    assert swarm_main([*cmd, "--out", str(tmp_path / "a-file")]) == 2
    assert capsys.readouterr().err.strip() == f"swarm: --out {tmp_path / 'a-file'}: is a file, not a folder"
    assert (tmp_path / "a-file").read_text() == "mine"


def test_a_launch_whose_dashboard_port_is_taken_is_refused_before_it_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert swarm_main(["launch", "paper", "--dashboard-port", str(port), "--out", str(tmp_path / "a")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"swarm: the dashboard cannot listen: port {port} of 127.0.0.1 is in use; choose another --dashboard-port, "
        "or --no-dashboard")
    assert not (tmp_path / "a").exists()  # nothing started, no folder made


@pytest.mark.parametrize("cmd", [["bench"], ["bench", "faults"]])
def test_a_bench_json_file_that_cannot_be_written_is_refused_before_the_work(
        tmp_path: Path, cmd: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "nodir" / "x.json"
    assert swarm_main([*cmd, "--json", str(target)]) == 2
    assert capsys.readouterr().err.strip() == f"swarm: --json {target}: no folder {target.parent} to write it in"
    assert swarm_main([*cmd, "--json", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"swarm: --json {tmp_path}: is a folder, not a file"
