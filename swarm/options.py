"""Command-line options that change a scenario before it runs, shared by ``swarm sim``, ``swarm launch``
and ``python -m agents`` so that every process of a run derives the very same scenario."""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from swarm.formation import MAX_GENERATED, TOPOLOGIES
from swarm.messages import key_chunk_problem
from swarm.scenario import Scenario, ScenarioError, load_scenario, with_generated_formation, with_overrides

T = TypeVar("T")


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose mistakes are one line, naming the option and where the help is (argparse
    prints its whole usage first, which buries the one line that says what is wrong)."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")

    def parse_args(self, args: Iterable[str] | None = None, namespace: Any = None) -> Any:
        parsed, extra = self.parse_known_args(args, namespace)
        if extra:
            # argparse leaves what no sub-command took to the top parser, whose "swarm: ... (see swarm --help)"
            # sends the user to the list of commands instead of the options of the one they ran.
            self._chosen(parsed).error(f"unrecognized arguments: {' '.join(extra)}")
        return parsed

    def _chosen(self, parsed: argparse.Namespace) -> argparse.ArgumentParser:
        """The parser of the innermost sub-command the arguments chose (``swarm bench faults``), or this one."""
        parser: argparse.ArgumentParser = self
        while True:
            sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
            name = getattr(parsed, sub.dest, None) if sub is not None else None
            if sub is None or name not in sub.choices:
                return parser
            parser = sub.choices[name]


def _parsed(text: str, parse: Callable[[str], T], expected: str) -> T:
    try:
        return parse(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


_ENDPOINT = re.compile(r"[A-Za-z][A-Za-z0-9-]*/[^?#\s]+([?#]\S*)?")
_PORT = re.compile(r"^(?:tcp|udp|tls|quic|ws)/.*:(\d+)(?:[?#]|$)")  # the port of an IP endpoint


def endpoint(text: str) -> str:
    """An argparse type: a Zenoh endpoint, PROTOCOL/ADDRESS (Zenoh itself checks the rest when it opens it)."""
    if not _ENDPOINT.fullmatch(text):
        raise argparse.ArgumentTypeError(f"expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447, got {text!r}")
    port = _PORT.search(text)
    if port is not None and not 0 <= int(port.group(1)) <= 65535:
        raise argparse.ArgumentTypeError(f"must have a port from 0 to 65535, got {text!r}")
    return text


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (a speed, a time)."""
    v = _parsed(text, float, "a number")
    if not 0.0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def count(text: str) -> int:
    """An argparse type: a whole number >= 1 (ticks, robots, children)."""
    v = _parsed(text, int, "a whole number")
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return v


def robot_count(text: str) -> int:
    """An argparse type: a generated formation's size, 1 to MAX_GENERATED."""
    v = count(text)
    if v > MAX_GENERATED:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_GENERATED}, got {text}")
    return v


def out_folder(text: str) -> Path:
    """An argparse type: an --out folder; "" is refused (it would be the current folder, whose files of the
    results' names a run replaces)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty name (give . for the current folder)")
    return Path(text)


def port(text: str) -> int:
    """An argparse type: a TCP port, 1 to 65535."""
    v = _parsed(text, int, "a port number")
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port from 1 to 65535, got {text}")
    return v


def swarm_name(text: str) -> str:
    """An argparse type: a swarm's name as a scenario file may give it (a wildcard would reach every swarm on
    the router)."""
    problem = key_chunk_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="a scenario TOML file or a built-in name (paper)")
    p.add_argument("--robots", type=robot_count, metavar="N",
                   help=f"replace the file's robots by a generated formation of N (at most {MAX_GENERATED})")
    p.add_argument("--topology", choices=TOPOLOGIES,
                   help="shape of the generated formation (with --robots; default chain)")
    p.add_argument("--branching", type=count, metavar="K", help="children per robot for --topology tree (default 2)")
    p.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    p.add_argument("--dt", type=float, metavar="S", help="override the scenario's tick (s)")


def scenario_options_argv(args: argparse.Namespace) -> list[str]:
    """The options back as argv, to start another process on the same scenario."""
    out = [str(args.scenario)]
    if args.robots is not None:
        out += ["--robots", str(args.robots), "--topology", args.topology or "chain"]
        out += ["--branching", str(args.branching)] if args.branching is not None else []
    if args.duration is not None:
        out += ["--duration", repr(args.duration)]
    if args.dt is not None:
        out += ["--dt", repr(args.dt)]
    return out


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    # An option that would change nothing is refused: the user meant something by it.
    if args.robots is None and (args.topology is not None or args.branching is not None):
        given = "--topology" if args.topology is not None else "--branching"
        raise ScenarioError(f"{given} shapes a generated formation: give --robots N too")
    if args.branching is not None and args.topology != "tree":
        raise ScenarioError("--branching is the children per robot of --topology tree")
    sc = load_scenario(args.scenario)
    if args.robots is not None:
        sc = with_generated_formation(sc, args.topology or "chain", args.robots, args.branching or 2)
    changes: dict[str, Any] = {}
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.dt is not None:
        changes["dt"] = args.dt
    return with_overrides(sc, **changes) if changes else sc
