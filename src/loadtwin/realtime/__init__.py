"""Real-time glue: UDP sensor packets in, estimates out (no physics here).

* :mod:`~loadtwin.realtime.packets`: the versioned binary packet formats.
* :mod:`~loadtwin.realtime.ratelimit`: a loop rate limiter.
* :mod:`~loadtwin.realtime.stream`: sequence tracking, sensor watchdog, counters.
* :mod:`~loadtwin.realtime.service`: the socket-free service core (and its adapters,
  :mod:`~loadtwin.realtime.udp` and :mod:`~loadtwin.realtime.recorder`).
* :mod:`~loadtwin.realtime.replay`: stream a log as packets.
"""

from loadtwin.realtime.packets import (
    Fault,
    ResultPacket,
    SensorPacket,
    Status,
    decode_result,
    decode_sensor,
    encode_result,
    encode_sensor,
)
from loadtwin.realtime.ratelimit import RateLimiter
from loadtwin.realtime.recorder import McapRecorder
from loadtwin.realtime.replay import ReplayStats, parse_hostport, replay, run_replay
from loadtwin.realtime.service import Pipeline, PipelineResult, Service, ServiceUpdate
from loadtwin.realtime.stream import Counters, SensorWatchdog, SequenceTracker, WatchdogStatus
from loadtwin.realtime.udp import UdpServer

__all__ = [
    "Counters",
    "Fault",
    "McapRecorder",
    "Pipeline",
    "PipelineResult",
    "RateLimiter",
    "ReplayStats",
    "ResultPacket",
    "SensorPacket",
    "SensorWatchdog",
    "SequenceTracker",
    "Service",
    "ServiceUpdate",
    "Status",
    "UdpServer",
    "WatchdogStatus",
    "decode_result",
    "decode_sensor",
    "encode_result",
    "encode_sensor",
    "parse_hostport",
    "replay",
    "run_replay",
]
