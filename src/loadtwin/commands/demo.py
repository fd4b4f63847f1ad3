"""``loadtwin demo``: the twin as a live machine, the service, the operator display.

The MuJoCo twin runs in real time in a thread and sends UDP sensor packets to the service
exactly as a machine would (``encode_sensor`` of each twin sample, to the service's UDP port);
the service (the same as ``loadtwin serve``) estimates the payload, assesses the stability and
feeds the browser display. The script, repeated until Ctrl-C or ``--duration``:

1. loading a truck toward a 3000 kg target: five buckets (620, 780, 540, 700, 450 kg) filled,
   lifted to the side board, held, tipped and emptied (the ``truck-loading`` scenario); the
   display weighs each bucket, adds it into the load and shows the remaining weight; the load
   closes (its ticket issued) when a bucket brings it within reach of the target;
2. a heavy load (2400 kg) filled, carried low, then raised toward the tipping limit (status
   DANGER), held, lowered and dumped.

The estimator (``dynamic`` with the options beyond the paper: friction terms by one least
squares, identified latency, moving median) is calibrated on the fly at the first start from a
twin run of the ``calibration-carry`` scenario (empty bucket: the calibration excitation and
steady lifts at the carry pose; its accuracy on three machines as built is in
docs/estimators.md) and cached in ``$XDG_CACHE_HOME/loadtwin/`` (else
``~/.cache/loadtwin/``), keyed by the machine's hash, the seed, the package version and a hash
of the estimation code, so that
``pip install -e . && loadtwin demo`` works on a fresh machine. Before the service starts, the
twin's machine as built is weighed on the twin's wheel scales (level, ±10° nose; a fraction of
a second) and the stability assessment uses the machine file fitted to those readings
(:mod:`loadtwin.stability.weighing`; ``--no-weighing``: the drawing), as a user would weigh
their machine once; the estimator keeps the nominal file.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loadtwin import __version__
from loadtwin.commands import add_machine_option
from loadtwin.commands.serve import (
    Serving,
    load_estimator,
    sigterm_as_interrupt,
    start_service,
    summary,
    wait,
)
from loadtwin.errors import LoadtwinError
from loadtwin.estimation import make_estimator
from loadtwin.estimation.presets import ALL_OPTIONS
from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.machine import Machine, load_machine
from loadtwin.realtime.packets import SEQ_MOD, encode_sensor
from loadtwin.realtime.pipeline import Estimator
from loadtwin.realtime.udp import parse_hostport
from loadtwin.stability.weighing import fit_weighing
from loadtwin.twin import Twin, simulate
from loadtwin.twin.scenario import parse_scenario_dict
from loadtwin.twin.weighbridge import weighbridge

__all__ = [
    "SEGMENTS",
    "Segment",
    "TwinSource",
    "cache_dir",
    "demo_calibration",
    "heavy_scenario",
    "register",
    "run",
]

PROG = "loadtwin demo"
_N = len(SENSOR_NAMES)


def heavy_scenario(payload: float = 2400.0) -> Any:
    """A heavy load: filled over 2.5 s at the work cycle's start pose (arm −0.6 rad, bucket
    level; a load dropped in at once would bounce the rear wheels off the ground), carried
    low, raised to the arm chord level (0 rad: the load furthest forward, the tipping limit
    closest), held there, lowered,
    dumped, back to the start pose (50 s)."""

    return parse_scenario_dict(
        {
            "name": "demo-heavy",
            "description": "Heavy load filled, carried low, raised toward the tipping limit, "
            "lowered and dumped.",
            "payload": float(payload),
            "initial_arm": -0.6,
            "initial_implement": 0.0,
            "phases": [
                {"name": "approach", "duration": 2.0, "implement": 0.0},
                {
                    "name": "fill",
                    "duration": 3.0,
                    "payload_rate": float(payload) / 2.5,
                    "payload_max": float(payload),
                    "implement": 0.3,
                    "implement_speed": 0.4,
                },
                {"name": "carry", "duration": 8.0, "arm": -0.6, "implement": 0.3},
                {"name": "raise", "duration": 8.0, "arm": 0.0, "arm_speed": 0.1, "implement": 0.3},
                {"name": "hold-out", "duration": 8.0, "arm": 0.0, "implement": 0.3},
                {"name": "lower", "duration": 8.0, "arm": -0.6, "arm_speed": 0.1, "implement": 0.3},
                {
                    "name": "dump",
                    "duration": 4.0,
                    "arm": -0.6,
                    "implement": -0.75,
                    "implement_speed": 0.6,
                },
                {"name": "emptied", "duration": 1.0, "dump": True, "arm": -0.6, "implement": -0.75},
                {
                    "name": "return",
                    "duration": 4.0,
                    "arm": -0.6,
                    "implement": 0.0,
                    "implement_speed": 0.5,
                },
            ],
        }
    )


@dataclass(frozen=True)
class Segment:
    """One part of the demo script: a twin scenario and its payload."""

    title: str
    scenario: Any  # a built-in name or a Scenario
    payload: float | None = None


TARGET_KG = 3000.0
"""The demo truck's target weight [kg]."""

SEGMENTS: tuple[Segment, ...] = (
    Segment(f"loading a truck: five buckets toward {TARGET_KG:.0f} kg", "truck-loading", None),
    Segment("heavy load (2400 kg) raised toward the tipping limit", "heavy", None),
)


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/loadtwin``, else ``~/.cache/loadtwin``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "loadtwin"


RECIPE = "carry-options"
"""Names the demo's calibration recipe (scenario and settings) in its cache key."""


def _new_estimator(machine: Machine) -> Any:
    """The estimator the demo calibrates: the dynamic method (Tuerlinckx et al. 2025) with the
    options beyond the paper (``loadtwin.estimation.presets.ALL_OPTIONS``), which need only an
    empty-bucket run."""

    return make_estimator("dynamic", machine, **ALL_OPTIONS)


def _estimation_hash() -> str:
    """Hash of the estimation code: a development tree changes the calibration format without
    a version bump, so the cache key includes it (8 hex digits)."""
    import hashlib
    from importlib import resources

    h = hashlib.sha256()
    root = resources.files("loadtwin.estimation")
    for entry in sorted(root.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".py"):
            h.update(entry.name.encode())
            h.update(entry.read_bytes())
    return h.hexdigest()[:8]


def demo_calibration(
    machine: Machine,
    *,
    seed: int = 0,
    directory: Path | None = None,
    duration: float | None = None,
    log: Callable[[str], None] = print,
) -> Path:
    """The cached calibration file for the demo, made from a twin calibration run if missing.

    Args:
        machine: The machine.
        seed: Twin seed (the machine as built and the sensor noise; the demo uses the same).
        directory: Cache directory (default :func:`cache_dir`).
        duration: Length of the calibration run [s] (default the scenario's 118 s).
        log: Where progress lines go.
    """
    d = directory if directory is not None else cache_dir()
    tag = "" if duration is None else f"-{duration:g}s"
    name = (
        f"demo-calibration-{RECIPE}-{machine.hash}-seed{seed}{tag}-{__version__}-"
        f"{_estimation_hash()}"
    )
    path = d / f"{name}.json"
    if path.exists():
        try:
            load_estimator(path, machine)
            return path
        except (LoadtwinError, ValueError, OSError) as e:
            log(f"{PROG}: cached calibration unusable ({e}); making a new one")

    log(f"{PROG}: calibrating the estimator on a twin calibration run (first start only)...")
    t0 = time.perf_counter()
    res = simulate("calibration-carry", machine, seed=seed, duration=duration)
    est = _new_estimator(machine)
    est.calibrate(res.df, 0.0)
    d.mkdir(parents=True, exist_ok=True)
    est.save(path)
    log(f"{PROG}: calibration saved to {path} ({time.perf_counter() - t0:.1f} s)")
    return path


class TwinSource(threading.Thread):
    """The twin as a machine: runs the segments in real time and sends UDP sensor packets.

    Sample time ``t`` and ``seq`` run on across segments (the twin restarts at 0 in each).

    Args:
        machine: The machine (nominal).
        dest: Service address ``(host, port)``.
        segments: The script (repeated while ``repeat``).
        seed: Twin seed.
        speed: Real-time factor of the pacing (1 = real time).
        repeat: Loop the script until stopped.
        on_segment: Called with each segment's title as it starts.

    Attributes:
        sent: Packets sent. errors: Send errors. error: An exception that ended the thread.
        segment: Title of the running segment.
    """

    def __init__(
        self,
        machine: Machine,
        dest: tuple[str, int],
        segments: tuple[Segment, ...] = SEGMENTS,
        *,
        seed: int = 0,
        speed: float = 1.0,
        repeat: bool = True,
        on_segment: Callable[[str], None] | None = None,
    ) -> None:
        super().__init__(name="loadtwin-demo-twin", daemon=True)
        self.machine = machine
        self.dest = dest
        self.segments = segments
        self.seed = seed
        self.speed = speed
        self.repeat = repeat
        self.on_segment = on_segment
        self.stop_event = threading.Event()
        self.sent = 0
        self.errors = 0
        self.error: BaseException | None = None
        self.segment = ""

    def stop(self, timeout: float = 5.0) -> None:
        self.stop_event.set()
        if self.is_alive() and self is not threading.current_thread():
            self.join(timeout)

    def run(self) -> None:

        family = socket.AF_INET6 if ":" in self.dest[0] else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        seq = 0
        t_off = 0.0
        start = time.perf_counter()
        try:
            while not self.stop_event.is_set():
                for seg in self.segments:
                    if self.stop_event.is_set():
                        break
                    scenario = heavy_scenario() if seg.scenario == "heavy" else seg.scenario
                    tw = Twin(self.machine, scenario, payload=seg.payload, seed=self.seed)
                    self.segment = seg.title
                    if self.on_segment is not None:
                        self.on_segment(seg.title)
                    t = t_off
                    for row in tw.samples():
                        if self.stop_event.is_set():
                            break
                        t = t_off + row[0]
                        ahead = start + t / self.speed - time.perf_counter()
                        if ahead > 0.002:
                            time.sleep(ahead)
                        try:
                            sock.sendto(encode_sensor(seq, t, row[1 : 1 + _N]), self.dest)
                            self.sent += 1
                        except OSError:
                            self.errors += 1
                        seq = (seq + 1) % SEQ_MOD
                    t_off = t + tw.dt
                if not self.repeat:
                    break
        except BaseException as e:  # reported by the main thread
            self.error = e
        finally:
            sock.close()


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "demo",
        help="the twin as a live machine + the service + the browser display",
        description="The MuJoCo twin sends UDP sensor packets in real time to the service, "
        "which feeds the browser display: work cycles with 300 and 800 kg, then a heavy load "
        "raised toward the tipping limit. Ctrl-C stops.",
    )
    add_machine_option(p)
    p.add_argument(
        "--http",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="operator display address (default 127.0.0.1:8080)",
    )
    p.add_argument(
        "--udp",
        default="127.0.0.1:5005",
        metavar="HOST:PORT",
        help="service UDP address (default 127.0.0.1:5005)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop by itself S seconds after the display is up; the set-up before it (the "
        "first start's calibration, the weighing) is not counted (default: until Ctrl-C)",
    )
    p.add_argument(
        "--no-browser-wait",
        action="store_true",
        help="start the twin at once, not when a browser opens the page",
    )
    p.add_argument("--seed", type=int, default=0, help="twin seed (machine as built, noise)")
    p.add_argument(
        "--no-weighing",
        action="store_true",
        help="assess stability with the drawing (the machine file) instead of the "
        "machine as weighed on the twin's wheel scales",
    )
    p.set_defaults(run=run)


def demo_weighing(machine: Machine, seed: int, log: Callable[[str], None]) -> Machine:
    """The machine file fitted to the twin's weighbridge readings (machine as built ``seed``)."""

    fit = fit_weighing(machine, weighbridge(machine, seed=seed), source="twin weighbridge")
    log(
        f"{PROG}: weighed the twin on its wheel scales: chassis {machine.spec.chassis.mass:.0f}"
        f" -> {fit.mass:.0f} kg, COG x {machine.spec.chassis.cog[0]:.3f} -> {fit.cog[0]:.3f} m"
    )
    return fit.machine


def _say(msg: str) -> None:
    print(msg, flush=True)


def run(args: argparse.Namespace) -> int:
    try:
        machine = load_machine(args.machine)
        udp = parse_hostport(args.udp, allow_port_zero=True)
        http = parse_hostport(args.http, allow_port_zero=True)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration must be > 0 s, got {args.duration}")
        cal = demo_calibration(machine, seed=args.seed, log=_say)
        estimator: Estimator = load_estimator(cal, machine)
        stab = machine if args.no_weighing else demo_weighing(machine, args.seed, _say)
    except (ValueError, OSError, LoadtwinError) as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2
    try:
        serving: Serving = start_service(
            machine, estimator, udp=udp, http=http, stability_machine=stab, target_kg=TARGET_KG
        )
    except OSError as e:
        print(f"{PROG}: cannot bind: {e}", file=sys.stderr)
        return 1
    source: TwinSource | None = None
    code = 0
    try:
        with serving, sigterm_as_interrupt():
            # the duration is the service's: a first start's calibration must not eat it
            end = None if args.duration is None else time.monotonic() + args.duration
            _say(f"{PROG}: operator display at {serving.url}")
            if not args.no_browser_wait:
                _say(f"{PROG}: open it in a browser; the twin starts when the page is open")
                while not serving.display.server.get_clients():
                    if end is not None and time.monotonic() >= end:
                        break
                    time.sleep(0.2)
            source = TwinSource(
                machine,
                serving.udp_address,
                seed=args.seed,
                on_segment=lambda title: _say(f"{PROG}: {title}"),
            )
            source.start()
            _say(f"{PROG}: running (Ctrl-C to stop)")
            remaining = None if end is None else max(0.0, end - time.monotonic())
            while source.is_alive() and (remaining is None or remaining > 0.0):
                wait(0.5 if remaining is None else min(0.5, remaining))
                remaining = None if end is None else end - time.monotonic()
            if source.error is not None:
                print(f"{PROG}: the twin stopped: {source.error}", file=sys.stderr)
                code = 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted, stopping", file=sys.stderr, flush=True)
    finally:
        if source is not None:
            source.stop()
        serving.close()
        sent = 0 if source is None else source.sent
        _say(f"{PROG}: twin sent {sent} packets; {summary(serving)}")
    return code
