"""``python -m loadtwin.display``: serve an animated demo (made-up frames, no physics)."""

from __future__ import annotations

import argparse
import math
import time

from .sample_frames import demo_frame
from .server import OperatorDisplay


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m loadtwin.display", description=__doc__)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--seconds", type=float, default=math.inf, help="stop after this long")
    ap.add_argument("--rate", type=float, default=200.0, help="frames offered per second")
    args = ap.parse_args(argv)
    with OperatorDisplay(args.host, args.port) as display:
        print(f"loadtwin demo display at {display.url} (Ctrl-C to stop)", flush=True)
        t0 = time.monotonic()
        try:
            while (t := time.monotonic() - t0) < args.seconds:
                phase = 0.5 - 0.5 * math.cos(2 * math.pi * t / 12.0)
                display.update(
                    demo_frame(
                        t=t,
                        payload_kg=300.0 + 900.0 * phase,
                        arm_angle=math.radians(-30.0 + 70.0 * phase),
                        implement_angle=math.radians(5.0 + 20.0 * phase),
                        sensor_fault=8.0 < (t % 24.0) < 10.0,
                        fault_text="arm cap pressure out of range",
                    )
                )
                time.sleep(1.0 / args.rate)
        except KeyboardInterrupt:
            pass
        print(f"pushed {display.updates_sent} of {display.frames_received} frames", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
