"""``loadtwin serve``: the live service: UDP sensor packets in, estimates out, browser display.

For every sensor packet: the streaming payload estimator of the calibration file and the
stability assessment (:class:`loadtwin.realtime.pipeline.AssessmentPipeline`); the result
packets are published over UDP (``--publish``), recorded (``--record``) and shown on the
operator display (``--http``, unless ``--no-display``). Binds 127.0.0.1 unless told otherwise;
Ctrl-C (or SIGTERM) stops cleanly.

In-process use (tests, ``loadtwin demo``): :func:`start_service` returns a :class:`Serving`
handle with the bound addresses and ``close()``.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from loadtwin.commands import add_machine_option, add_weighing_option, weighed
from loadtwin.commands.canopts import add_can_options, can_input
from loadtwin.errors import LoadtwinError
from loadtwin.machine import Machine, load_machine
from loadtwin.realtime.can_source import CanInput, CanServer, open_bus
from loadtwin.realtime.pipeline import RULE_NAMES, AssessmentPipeline, Estimator
from loadtwin.realtime.recorder import McapRecorder
from loadtwin.realtime.service import Service
from loadtwin.realtime.stream import SensorWatchdog
from loadtwin.realtime.udp import UdpServer, parse_hostport

__all__ = ["Serving", "load_estimator", "register", "run", "start_service"]


def load_estimator(path: str | Path, machine: Machine) -> Estimator:
    """The streaming estimator of a calibration file (``loadtwin calibrate``'s output).

    Raises:
        LoadtwinError: Unreadable file, another machine, or an unknown method (from
            ``loadtwin.estimation``).
    """
    from loadtwin.estimation import load_calibration

    est: Estimator = load_calibration(path, machine)
    return est


@dataclass
class Serving:
    """A running service (UDP server thread, display, recorder). Close it (or use ``with``).

    Attributes:
        server: The UDP server (thread running).
        service: The service core (``counters()``).
        pipeline: The assessment pipeline.
        display: The operator display, or None.
        recorder: The MCAP recorder, or None.
        bridge: The display callback (``frames`` built), or None.
    """

    server: UdpServer | CanServer
    service: Service
    pipeline: AssessmentPipeline
    display: Any = None
    recorder: McapRecorder | None = None
    bridge: Any = None
    _closed: bool = field(default=False, repr=False)

    @property
    def udp_address(self) -> tuple[str, int]:
        """``(host, port)`` the sensor packets go to (a CAN source has none: AttributeError)."""
        if not isinstance(self.server, UdpServer):
            raise AttributeError(f"the service reads CAN ({self.server.address}), not UDP")
        return self.server.address

    @property
    def url(self) -> str | None:
        """The display's URL, or None without a display."""
        return None if self.display is None else str(self.display.url)

    def close(self) -> None:
        """Stop the server, then the display and the recorder. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.server.stop()
        if self.display is not None:
            self.display.close()
        if self.recorder is not None:
            self.recorder.close()

    def __enter__(self) -> Serving:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def start_service(
    machine: Machine,
    estimator: Estimator,
    *,
    udp: str | tuple[str, int] = ("127.0.0.1", 5005),
    http: str | tuple[str, int] | None = ("127.0.0.1", 8080),
    publish: str | tuple[str, int] | None = None,
    record: str | Path | None = None,
    rule: str = "tipping",
    watchdog: SensorWatchdog | None = None,
    display_rate_hz: float = 30.0,
    stability_machine: Machine | None = None,
    can: CanInput | None = None,
) -> Serving:
    """Build and start the service; see the module docstring.

    Args:
        machine: The machine.
        estimator: The streaming payload estimator.
        udp: Where to receive sensor packets (port 0: any free port).
        http: Where to serve the display (port 0: any free port); None: no display.
        publish: Where to send result packets, or None.
        record: MCAP file to record to, or None.
        rule: Allowable-weight rule (:data:`~loadtwin.realtime.pipeline.RULE_NAMES`).
        watchdog: Sensor watchdog (default settings).
        display_rate_hz: Most display pushes per second.
        stability_machine: The machine of the stability assessment (e.g. the machine as
            weighed, :mod:`loadtwin.stability.weighing`); default ``machine``.
        can: Read the sensors from this CAN bus (DBC + map) instead of UDP
            (:mod:`loadtwin.realtime.can_source`); ``udp`` is then not bound.
    """
    uh, up = parse_hostport(udp, allow_port_zero=True) if isinstance(udp, str) else udp
    codec = can.codec() if can is not None else None
    stab = machine if stability_machine is None else stability_machine
    pipeline = AssessmentPipeline(stab, estimator, rule=rule)
    service = Service(pipeline, watchdog)
    recorder = McapRecorder(record, scene=True) if record is not None else None
    display = bridge = None
    try:
        if http is not None:
            from loadtwin.display import OperatorDisplay
            from loadtwin.display.adapter import DisplayBridge, geometry_from_machine

            hh, hp = parse_hostport(http, allow_port_zero=True) if isinstance(http, str) else http
            display = OperatorDisplay(
                hh, hp, geometry=geometry_from_machine(machine), max_rate_hz=display_rate_hz
            )
            bridge = DisplayBridge(machine, display, rate_hz=2.0 * display_rate_hz)
        server: UdpServer | CanServer
        if can is not None and codec is not None:
            pub = parse_hostport(publish) if isinstance(publish, str) else publish
            server = CanServer(
                service,
                open_bus(can.interface, can.channel, codec.bitrate),
                codec,
                publish=pub,
                on_result=bridge,
                recorder=recorder,
                name=f"{can.interface}:{can.channel}",
            )
        else:
            server = UdpServer(
                service, uh, up, publish=publish, on_result=bridge, recorder=recorder
            )
    except BaseException:
        if display is not None:
            display.close()
        if recorder is not None:
            recorder.close()
        raise
    server.start()
    return Serving(server, service, pipeline, display, recorder, bridge)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "serve",
        help="live service: UDP sensor packets in, payload and stability out, browser display",
        description="For every UDP sensor packet: the calibration's streaming payload "
        "estimator and the stability assessment; results published over UDP, recorded to MCAP "
        "and shown on the browser display. Binds 127.0.0.1 unless told otherwise; Ctrl-C stops.",
    )
    add_machine_option(p)
    p.add_argument(
        "--calibration",
        required=True,
        metavar="CAL.json",
        help="calibration file (loadtwin calibrate) of this machine",
    )
    add_weighing_option(p)
    p.add_argument(
        "--udp",
        default="127.0.0.1:5005",
        metavar="HOST:PORT",
        help="where sensor packets arrive (default 127.0.0.1:5005)",
    )
    p.add_argument(
        "--http",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="operator display address (default 127.0.0.1:8080)",
    )
    p.add_argument("--publish", default=None, metavar="HOST:PORT", help="send result packets there")
    p.add_argument(
        "--record",
        default=None,
        metavar="RUN.mcap",
        help="record sensor and result packets to an MCAP file",
    )
    p.add_argument(
        "--rule",
        default="tipping",
        choices=RULE_NAMES,
        help="allowable-weight rule (default tipping)",
    )
    add_can_options(p, "read the sensors from this CAN bus instead of UDP")
    p.add_argument("--no-display", action="store_true", help="no browser display")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop by itself after S seconds (default: until Ctrl-C)",
    )
    p.set_defaults(run=run)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """In the main thread, turn SIGTERM into KeyboardInterrupt (a clean stop) meanwhile."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def wait(duration: float | None) -> None:
    """Sleep ``duration`` seconds (None: forever) in short steps; Ctrl-C ends it."""
    end = None if duration is None else time.monotonic() + duration
    while end is None or time.monotonic() < end:
        time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))


def summary(s: Serving) -> str:
    """One line of counts for the end of a run."""
    c = s.service.counters()
    line = (
        f"received {c.received}, accepted {c.accepted}, malformed {c.malformed_total}, "
        f"late {c.late}, lost {c.lost}, pipeline errors {c.pipeline_errors}, "
        f"published {c.published}"
    )
    if s.display is not None:
        line += f", display pushes {s.display.updates_sent}"
    if isinstance(s.server, CanServer):
        v = s.server
        line += (
            f"; CAN frames {v.frames} (unknown ids {v.unknown}, out of order "
            f"{v.out_of_order}), samples {v.samples} ({v.faulted_samples} with a sensor fault)"
        )
        lat = {k: a for k, a in v.latency_max.items() if a == a}  # NaN: never received
        if lat:
            worst = max(lat, key=lambda k: lat[k])
            line += f", largest channel latency {1e3 * lat[worst]:.3g} ms ({worst})"
    return line


def run(args: argparse.Namespace) -> int:
    prog = "loadtwin serve"
    try:
        machine = load_machine(args.machine)
        udp = parse_hostport(args.udp, allow_port_zero=True)
        http = None if args.no_display else parse_hostport(args.http, allow_port_zero=True)
        publish = parse_hostport(args.publish) if args.publish else None
        estimator = load_estimator(args.calibration, machine)
        stab = weighed(machine, args.weighing)
        can = can_input(args)
        codec = can.codec() if can is not None else None
    except (ValueError, OSError, LoadtwinError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    try:
        serving = start_service(
            machine,
            estimator,
            udp=udp,
            http=http,
            publish=publish,
            record=args.record,
            rule=args.rule,
            stability_machine=stab,
            can=can,
        )
    except OSError as e:
        print(f"{prog}: cannot bind: {e}", file=sys.stderr)
        return 1
    try:
        with serving, sigterm_as_interrupt():
            if codec is not None:
                print(f"{prog}: sensors from CAN {serving.server.address}, rule {args.rule}")
                print(f"{prog}: {codec.bus_load().line()}", flush=True)
            else:
                h, p = serving.udp_address
                print(f"{prog}: sensor packets to udp {h}:{p}, rule {args.rule}", flush=True)
            if publish is not None:
                print(f"{prog}: publishing results to udp {publish[0]}:{publish[1]}", flush=True)
            if args.record:
                print(f"{prog}: recording to {args.record}", flush=True)
            if serving.url is not None:
                print(f"{prog}: operator display at {serving.url}", flush=True)
            print(f"{prog}: running (Ctrl-C to stop)", flush=True)
            wait(args.duration)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted, stopping", file=sys.stderr, flush=True)
    finally:
        serving.close()
        print(f"{prog}: {summary(serving)}", flush=True)
    return 0
