"""``loadtwin serve``: the live service: UDP sensor packets in, estimates out, browser display.

For every sensor packet: the streaming payload estimator of the calibration file and the
stability assessment (:class:`loadtwin.realtime.pipeline.AssessmentPipeline`); the result
packets are published over UDP (``--publish``), recorded (``--record``) and shown on the
operator display (``--http``, unless ``--no-display``). Binds 127.0.0.1 unless told otherwise;
another address needs ``--allow-remote`` (and prints a warning); a taken port is an error that
names the address and the flag. Sensor packets are taken from one sender only (the first, or
``--source``), optionally authenticated (``--key``). Ctrl-C, SIGTERM or SIGHUP stop cleanly;
counters go to a log line every ``--stats-every`` seconds and to ``--stats FILE`` (JSON,
replaced atomically).

In-process use (tests, ``loadtwin demo``): :func:`start_service` returns a :class:`Serving`
handle with the bound addresses and ``close()``.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import ipaddress
import json
import logging
import math
import os
import signal
import socket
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
from loadtwin.display import OperatorDisplay
from loadtwin.display.adapter import DisplayBridge, geometry_from_machine
from loadtwin.errors import LoadtwinError
from loadtwin.estimation import load_calibration
from loadtwin.estimation.weighing import write_ticket
from loadtwin.machine import Machine, load_machine
from loadtwin.realtime.can_source import CanInput, CanServer, open_bus
from loadtwin.realtime.link import LinkConfig, SourceGate, read_key
from loadtwin.realtime.pipeline import RULE_NAMES, AssessmentPipeline, Estimator
from loadtwin.realtime.recorder import McapRecorder
from loadtwin.realtime.service import Service
from loadtwin.realtime.stream import SensorWatchdog
from loadtwin.realtime.udp import UdpServer, parse_hostport

__all__ = ["BindError", "Serving", "load_estimator", "register", "run", "start_service"]

log = logging.getLogger("loadtwin.serve")


class BindError(OSError):
    """An address that cannot be bound (taken, or not allowed); the message names the flag."""


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_tcp_free(host: str, port: int, flag: str) -> None:
    """Raise :class:`BindError` naming ``flag`` when ``host:port`` cannot be bound for TCP."""
    if port == 0:
        return
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            raise BindError(
                e.errno,
                f"cannot bind {host}:{port} ({flag}): {e.strerror}; pick another with {flag}",
            ) from None


def write_stats(path: str | Path, counters: dict[str, object]) -> None:
    """Write the counters as JSON to ``path``, atomically (a reader never sees half a file)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(counters, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, p)


def load_estimator(path: str | Path, machine: Machine) -> Estimator:
    """The streaming estimator of a calibration file (``loadtwin calibrate``'s output).

    Raises:
        LoadtwinError: Unreadable file, another machine, or an unknown method (from
            ``loadtwin.estimation``).
    """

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
    source: tuple[str, int] | None = None,
    key: bytes | None = None,
    link: LinkConfig | None = None,
    allow_remote: bool = False,
    segment_s: float | None = None,
    token: str | None = None,
    on_stats: Any = None,
    stats_interval: float = 10.0,
    can: CanInput | None = None,
    target_kg: float | None = None,
    tickets: str | Path | None = None,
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
        source: The only sender accepted ``(host, port)``; None: the first one is pinned.
        key: HMAC-SHA256 key of the sensor packets (:mod:`loadtwin.realtime.link`), or None.
        link: Reordering, bridging and lag settings.
        allow_remote: Allow binding an address that is not loopback.
        segment_s: Recording segment length [s] (None: one file).
        token: Access token of the display (None: none).
        on_stats, stats_interval: Periodic counters callback (in the server thread) [s].
        can: Read the sensors from this CAN bus (DBC + map) instead of UDP
            (:mod:`loadtwin.realtime.can_source`); ``udp`` is then not bound.
        target_kg: Target weight of each load [kg] (None: none; the display can set one).
        tickets: Directory the closed loads' tickets are written to (JSON and
            ``tickets.csv``, atomically); None: only the recording has them.

    Raises:
        BindError: A port taken, or a non-loopback address without ``allow_remote``; the
            message names the address and the flag.
    """
    uh, up = parse_hostport(udp, allow_port_zero=True) if isinstance(udp, str) else udp
    codec = can.codec() if can is not None else None
    hh, hp = (
        (parse_hostport(http, allow_port_zero=True) if isinstance(http, str) else http)
        if http is not None
        else ("127.0.0.1", 0)
    )
    for host, flag, used in ((uh, "--udp", can is None), (hh, "--http", http is not None)):
        if used and not is_loopback(host) and not allow_remote:
            raise BindError(
                f"{host} ({flag}) is not a loopback address: anyone on that network could "
                "reach it; add --allow-remote to bind it anyway"
            )
    if http is not None:
        check_tcp_free(hh, hp, "--http")
    stab = machine if stability_machine is None else stability_machine
    pipeline = AssessmentPipeline(stab, estimator, rule=rule, target_kg=target_kg)
    service = Service(pipeline, watchdog, link=link, gate=SourceGate(source, key))
    if tickets is not None:
        ticket_dir = Path(tickets)

        def save_ticket(ticket: dict[str, Any]) -> None:
            try:
                write_ticket(ticket, ticket_dir)
            except OSError as e:  # the load is closed; its ticket stays in the recording
                log.error("ticket %s not written to %s: %s", ticket["ticket"], ticket_dir, e)

        pipeline.loads.on_ticket = save_ticket
    server: UdpServer | CanServer
    if can is not None and codec is not None:
        pub = parse_hostport(publish) if isinstance(publish, str) else publish
        server = CanServer(
            service,
            open_bus(can.interface, can.channel, codec.bitrate),
            codec,
            publish=pub,
            name=f"{can.interface}:{can.channel}",
        )
    else:
        try:
            server = UdpServer(
                service, uh, up, publish=publish, on_stats=on_stats, stats_interval=stats_interval
            )
        except OSError as e:
            raise BindError(
                e.errno,
                f"cannot bind udp {uh}:{up} (--udp): {e.strerror}; pick another with --udp",
            ) from None
    recorder = display = bridge = None
    try:
        recorder = (
            McapRecorder(record, segment_s=segment_s, scene=True) if record is not None else None
        )
        if http is not None:
            display = OperatorDisplay(
                hh,
                hp,
                geometry=geometry_from_machine(machine),
                max_rate_hz=display_rate_hz,
                token=token,
            )
            if hp != 0 and display.port != hp:  # taken between the check and viser's bind
                raise BindError(f"cannot bind {hh}:{hp} (--http): taken; pick another with --http")
            bridge = DisplayBridge(machine, display, rate_hz=2.0 * display_rate_hz)
            display.add_weigh_controls(weigh_actions(service, pipeline, bridge.refresh))
        server.on_result = bridge
        server.recorder = recorder
    except BaseException:
        server.stop()
        if display is not None:
            display.close()
        if recorder is not None:
            recorder.close()
        raise
    # Everything built so far lives as long as the service: out of the cyclic collector's
    # sight (a full collection over the start-up heap pauses the service thread for tens of ms)
    gc.collect()
    gc.freeze()
    server.start()
    return Serving(server, service, pipeline, display, recorder, bridge)


def weigh_actions(
    service: Service, pipeline: AssessmentPipeline, refresh: Any = None
) -> dict[str, Any]:
    """The display's scale controls, each run with the stream paused (``Service.paused``),
    then ``refresh()`` (the page shows the effect at once)."""

    def act(fn: Any) -> Any:
        def run(*a: Any) -> str:
            with service.paused():
                msg = str(fn(*a))
            if refresh is not None:
                refresh()
            return msg

        return run

    def zero() -> str:
        return f"zeroed: tare {pipeline.buckets.zero():.0f} kg"

    def new_load() -> str:
        t = pipeline.loads.close()
        return f"load {t['ticket']} closed: {t['total_kg']:.0f} kg in {len(t['buckets'])} buckets"

    def undo() -> str:
        b = pipeline.loads.undo_last()
        return "no bucket to undo" if b is None else f"bucket {b.index} ({b.weight_kg:.0f} kg) out"

    def target(kg: float | None) -> str:
        pipeline.loads.set_target(kg)
        return "no target" if kg is None else f"target {kg:.0f} kg"

    actions = {"zero": zero, "new_load": new_load, "undo": undo, "target": target}
    return {k: act(f) for k, f in actions.items()}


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
    p.add_argument(
        "--target",
        type=float,
        default=None,
        metavar="KG",
        help="target weight of each load [kg]; a load closes (its ticket issued) once a bucket "
        "brings it within the fill threshold of the target",
    )
    p.add_argument(
        "--tickets", default=None, metavar="DIR", help="write the closed loads' tickets here"
    )
    p.add_argument(
        "--segment",
        type=float,
        default=60.0,
        metavar="S",
        help="recording segment length (default 60 s): NAME-0000.mcap, NAME-0001.mcap, ...; "
        "after a crash: loadtwin record recover on the last one",
    )
    p.add_argument(
        "--source",
        default=None,
        metavar="HOST:PORT",
        help="accept sensor packets from this sender only (default: the first sender)",
    )
    p.add_argument(
        "--key",
        default=None,
        metavar="FILE",
        help="HMAC-SHA256 key file: each sensor packet must carry its 32-byte tag",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow --udp/--http on an address other than loopback (prints a warning)",
    )
    p.add_argument(
        "--token-file",
        default=None,
        metavar="FILE",
        help="display access token: open the page as URL?token=TOKEN",
    )
    p.add_argument(
        "--stats",
        default=None,
        metavar="FILE",
        help="write the counters there as JSON every --stats-every seconds and at exit",
    )
    p.add_argument(
        "--stats-every",
        type=float,
        default=10.0,
        metavar="S",
        help="period of the counters log line and the stats file (default 10 s)",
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
    """In the main thread, turn SIGTERM and SIGHUP into KeyboardInterrupt (a clean stop,
    like Ctrl-C) meanwhile."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    sigs = [signal.SIGTERM] + ([signal.SIGHUP] if hasattr(signal, "SIGHUP") else [])
    old = {sig: signal.signal(sig, handler) for sig in sigs}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def wait(duration: float | None) -> None:
    """Sleep ``duration`` seconds (None: forever) in short steps; Ctrl-C ends it."""
    end = None if duration is None else time.monotonic() + duration
    while end is None or time.monotonic() < end:
        time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))


def counters_line(c: Any) -> str:
    """One line of the service's counters (the periodic log line)."""
    return (
        f"received {c.received}, accepted {c.accepted}, malformed {c.malformed_total}, "
        f"untrusted {c.untrusted_source}, late {c.late}, duplicate {c.duplicate}, "
        f"lost {c.lost} (kernel drops {c.kernel_drops}), bridged {c.bridged}, shed {c.shed}, "
        f"resyncs {c.resyncs}, stale/frozen/stuck events {c.stale_events}/{c.frozen_events}/"
        f"{c.stuck_events}, recorder errors {c.recorder_errors}, pipeline errors "
        f"{c.pipeline_errors}, published {c.published}"
    )


def summary(s: Serving) -> str:
    """One line of counts for the end of a run."""
    line = counters_line(s.service.counters())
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
        source = parse_hostport(args.source) if args.source else None
        key = read_key(args.key) if args.key else None
        token = read_key(args.token_file).decode("ascii", "strict") if args.token_file else None
        if not (args.segment > 0 and args.stats_every > 0):
            raise ValueError("--segment and --stats-every must be > 0")
        if args.target is not None and not (math.isfinite(args.target) and args.target > 0):
            raise ValueError(f"--target must be a positive mass [kg], got {args.target}")
        estimator = load_estimator(args.calibration, machine)
        stab = weighed(machine, args.weighing)
        can = can_input(args)
        codec = can.codec() if can is not None else None
    except UnicodeDecodeError:
        print(f"{prog}: {args.token_file}: the token must be ASCII", file=sys.stderr)
        return 2
    except (ValueError, OSError, LoadtwinError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    holder: list[Serving] = []

    def on_stats() -> None:
        if not holder:
            return
        c = holder[0].service.counters()
        print(f"{prog}: {counters_line(c)}", file=sys.stderr, flush=True)
        if args.stats:
            write_stats(args.stats, c.as_dict())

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
            source=source,
            key=key,
            allow_remote=args.allow_remote,
            segment_s=args.segment,
            token=token,
            on_stats=on_stats,
            stats_interval=args.stats_every,
            can=can,
            target_kg=args.target,
            tickets=args.tickets,
        )
    except BindError as e:
        print(f"{prog}: {e.strerror if e.strerror else e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"{prog}: cannot start: {e}", file=sys.stderr)
        return 1
    holder.append(serving)
    try:
        with serving, sigterm_as_interrupt():
            if codec is not None:
                print(f"{prog}: sensors from CAN {serving.server.address}, rule {args.rule}")
                print(f"{prog}: {codec.bus_load().line()}", flush=True)
            else:
                h, p = serving.udp_address
                for host in {h, *(() if http is None else (http[0],))}:
                    if not is_loopback(host):
                        print(
                            f"{prog}: WARNING: bound to {host}, reachable from the network "
                            "(--allow-remote)",
                            file=sys.stderr,
                            flush=True,
                        )
                print(f"{prog}: sensor packets to udp {h}:{p}, rule {args.rule}", flush=True)
                if source is not None:
                    print(f"{prog}: accepting sensor packets from {source[0]}:{source[1]} only")
                if key is not None:
                    print(f"{prog}: sensor packets must carry their HMAC-SHA256 tag", flush=True)
            if publish is not None:
                print(f"{prog}: publishing results to udp {publish[0]}:{publish[1]}", flush=True)
            if serving.recorder is not None:
                print(f"{prog}: recording to {serving.recorder.paths[0]} ...", flush=True)
            if serving.url is not None:
                print(f"{prog}: operator display at {serving.url}", flush=True)
            print(f"{prog}: running (Ctrl-C to stop)", flush=True)
            wait(args.duration)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted, stopping", file=sys.stderr, flush=True)
    finally:
        serving.close()
        print(f"{prog}: {summary(serving)}", flush=True)
        if args.stats:
            write_stats(args.stats, serving.service.counters().as_dict())
    return 0
