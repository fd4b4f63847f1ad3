"""`OperatorDisplay`: the live 3D operator view (viser), as in Tuerlinckx 2025 Fig. 13.

A side view of the tractor with its loader, the stability zone (support polygon) shaded
yellow on the ground, the COG as a sphere with its vertical projection to the ground,
coloured green / amber / red / grey by status, and a GUI panel with the payload, remaining
allowable weight and stability margins as text (also in the page's DOM, see
`loadtwin.display.readout`).

`update()` is cheap and may be called at any rate (e.g. 1 kHz from the service loop): it only
stores the latest frame. A background thread pushes the latest frame to the browsers at most
`max_rate_hz` times a second, each push inside `server.atomic()`; intermediate frames are
dropped.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from . import guard
from .frame import WHEEL_NAMES, DisplayFrame, DisplayGeometry, FloatArray, status_color
from .readout import numbers_html, shown_payload, status_html

log = logging.getLogger(__name__)

_Rx90: FloatArray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Rotation about x by +90 deg: takes a cylinder's local z axis (viser) to -y."""

_ZONE_COLOR = (255, 200, 0)  # yellow stability zone, as in the paper's Fig. 13
_ZONE_EDGE_COLOR = (200, 140, 0)
_BODY_COLOR = (40, 110, 60)
_CAB_COLOR = (70, 80, 90)
_TYRE_COLOR = (35, 35, 35)
_RIM_COLOR = (230, 190, 40)
_ARM_COLOR = (75, 75, 80)
_BUCKET_COLOR = (125, 125, 130)
_LOAD_COLOR = (140, 100, 60)
_TREND_S = 60.0  # [s] payload trend window
_TREND_DT = 0.2  # [s] trend resolution
_TREND_EVERY = 0.5  # [s] of wall time between trend pushes
_LIFT = 0.01  # the zone is drawn this far above the ground [m] (no z-fighting with the grid)


def _wxyz(R: FloatArray) -> FloatArray:
    return np.asarray(vtf.SO3.from_matrix(R).wxyz, dtype=np.float64)


def _bucket_mesh(g: DisplayGeometry) -> tuple[FloatArray, np.ndarray]:
    """An open bucket in the implement frame: floor, back wall, top plate and two sides."""
    d, w, h = g.implement_depth, g.implement_width, g.implement_height
    # Profile in the implement x-z plane: heel, cutting edge, top front, top back.
    prof = np.array([[0.0, 0.0], [d, 0.0], [0.45 * d, h], [0.0, h]])
    heel = np.asarray(g.implement_heel, dtype=np.float64)
    verts = []
    for y in (-w / 2.0, w / 2.0):
        for x, z in prof:
            verts.append(heel + np.array([x, y, z]))
    v = np.array(verts)
    # Indices: right side 0..3, left side 4..7 (same profile order).
    faces = [
        # sides (quad as two triangles)
        [0, 1, 2],
        [0, 2, 3],
        [4, 6, 5],
        [4, 7, 6],
        # floor 0-1, back 3-0, top 2-3 (front 1-2 stays open)
        [0, 4, 5],
        [0, 5, 1],
        [3, 7, 4],
        [3, 4, 0],
        [2, 6, 7],
        [2, 7, 3],
    ]
    return v, np.array(faces, dtype=np.uint32)


def _fan(poly: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Triangle fan around the centroid (fine for the convex / star-shaped zone)."""
    k = poly.shape[0]
    centroid = poly.mean(axis=0)
    verts = np.vstack([centroid[None, :], poly]) + np.array([0.0, 0.0, _LIFT])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)], dtype=np.uint32)
    return verts, faces


def _ground_point(cog: FloatArray, poly: FloatArray) -> FloatArray:
    """Where the vertical line through the COG meets the ground plane of the polygon.

    The plane is a least-squares fit z = a x + b y + c through the polygon points (a sloped
    ground); with fewer than 3 usable points the ground is the mean height of the points,
    or z = 0 without any.
    """
    pts = poly[np.all(np.isfinite(poly), axis=1)]
    if pts.shape[0] >= 3:
        A = np.column_stack([pts[:, 0], pts[:, 1], np.ones(pts.shape[0])])
        coef, _, rank, _ = np.linalg.lstsq(A, pts[:, 2], rcond=None)
        if rank == 3:
            z = coef[0] * cog[0] + coef[1] * cog[1] + coef[2]
            return np.array([cog[0], cog[1], z])
    z = float(pts[:, 2].mean()) if pts.shape[0] else 0.0
    return np.array([cog[0], cog[1], z])


class OperatorDisplay:
    """The operator's browser display. Open ``display.url`` in a browser.

    Args:
        host: Interface to bind; 127.0.0.1 by default (never all interfaces unless asked).
        port: TCP port; 0 picks a free one. viser moves to the next free port when the
            requested one is taken, so read the real one from `port` (``loadtwin serve``
            checks the port first and refuses to move).
        geometry: Static sizes of the drawn machine.
        max_rate_hz: Most pushes per second to the browsers (default 30). ``math.inf``
            pushes every frame.
        verbose: Let viser print its banner and connection messages.
        title: Browser tab title / panel label.
        token: Access token (``URL?token=...``), or None. Websockets from another origin
            are always refused and the share-URL request is disabled
            (:mod:`loadtwin.display.guard`).

    Attributes:
        updates_sent: Frames actually pushed to the browsers.
        frames_received: Calls to `update`.
        push_errors: Pushes that raised (logged, the display keeps running).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        geometry: DisplayGeometry | None = None,
        max_rate_hz: float = 30.0,
        verbose: bool = False,
        title: str = "loadtwin",
        token: str | None = None,
    ) -> None:
        if not (max_rate_hz > 0.0):
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz}")
        self.geometry = geometry if geometry is not None else DisplayGeometry()
        self.max_rate_hz = float(max_rate_hz)
        self._period = 0.0 if math.isinf(self.max_rate_hz) else 1.0 / self.max_rate_hz

        self.updates_sent = 0
        self.frames_received = 0
        self.push_errors = 0
        self._lock = threading.Lock()
        self._idle = threading.Condition(self._lock)
        self._pending: DisplayFrame | None = None
        self._latest: DisplayFrame | None = None  # last frame pushed
        self._wake = threading.Event()
        self._closing = False
        self._closed = False
        self._poly_k = -1
        self._pushing = False

        self.guard = guard.Guard(token)
        self._guard_key = (host, port)
        guard.register(host, port, self.guard)
        try:
            self.server = viser.ViserServer(host=host, port=port, label=title, verbose=verbose)
        except BaseException:
            guard.unregister(host, port)
            raise
        guard.disable_share_url(self.server)
        self.token = token
        self._build_scene()
        self.server.on_client_connect(self._on_connect)
        self._thread = threading.Thread(target=self._run, name="loadtwin-display-push", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------- properties
    @property
    def host(self) -> str:
        return self.server.get_host()

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        base = f"http://{self.host}:{self.port}/"
        return base if self.token is None else f"{base}?token={self.token}"

    @property
    def frames_pending(self) -> bool:
        with self._lock:
            return self._pending is not None

    @property
    def latest_frame(self) -> DisplayFrame | None:
        """The frame most recently pushed to the browsers."""
        return self._latest

    def default_camera(self) -> tuple[FloatArray, FloatArray]:
        """(eye, look_at) of the default side view for the latest pushed frame (world, m).
        New clients get it on connect."""
        frame = self._latest
        if frame is None:
            return self._camera_pose(np.zeros(3), np.eye(3))
        return self._camera_pose(frame.chassis_position, frame.chassis_rotation)

    # ------------------------------------------------------------------------------ public
    def update(self, frame: DisplayFrame) -> None:
        """Offer a new state. Returns at once; only the latest frame is kept until the next
        push (at most `max_rate_hz` pushes per second)."""
        if not isinstance(frame, DisplayFrame):
            raise TypeError(f"update() needs a DisplayFrame, got {type(frame).__name__}")
        with self._lock:
            if self._closing:
                return
            self._pending = frame
            self.frames_received += 1
        self._wake.set()

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Block until the latest offered frame has been pushed; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._idle:
            while self._pending is not None or self._pushing:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._closing:
                    return False
                self._idle.wait(remaining)
        return True

    def close(self) -> None:
        """Stop the push thread and the server (frees the port). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closing = True
            self._closed = True
            self._idle.notify_all()
        self._wake.set()
        self._thread.join(timeout=5.0)
        self.server.stop()
        guard.unregister(*self._guard_key)

    def __enter__(self) -> OperatorDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        g = self.geometry
        s = self.server
        s.gui.configure_theme(
            control_width="medium",
            show_logo=False,
            show_share_button=False,  # sharing would open a tunnel to the internet
            dark_mode=False,
        )
        s.gui.main_panel.dock_right()  # docked, expanded: the numbers are always on screen
        s.gui.main_panel.expand()
        s.scene.set_up_direction("+z")
        sc = s.scene
        self._grid = sc.add_grid(
            "/ground",
            width=g.ground_size,
            height=g.ground_size,
            plane="xy",
            cell_size=0.5,
            section_size=2.0,
            cell_color=(205, 205, 205),
            section_color=(150, 150, 150),
            plane_color=(238, 236, 230),
            plane_opacity=1.0,
        )
        # Tractor body: a frame posed from the chassis pose, static boxes as children.
        self._tractor = sc.add_frame("/tractor", show_axes=False)
        # Translucent so that the COG (usually inside the body) stays visible.
        sc.add_box(
            "/tractor/body",
            color=_BODY_COLOR,
            dimensions=g.chassis_size,
            position=g.chassis_center,
            opacity=0.55,
            cast_shadow=False,
        )
        sc.add_box(
            "/tractor/cab",
            color=_CAB_COLOR,
            dimensions=g.cab_size,
            position=g.cab_center,
            opacity=0.45,
            cast_shadow=False,
        )
        self._wheels: list[Any] = []
        for name, width in zip(WHEEL_NAMES, g.wheel_widths, strict=True):
            tyre = sc.add_cylinder(
                f"/wheels/{name}",
                radius=0.6,
                height=width,
                color=_TYRE_COLOR,
                radial_segments=40,
            )
            rim = sc.add_cylinder(
                f"/wheels/{name}/rim",
                radius=0.36,
                height=width + 0.02,
                color=_RIM_COLOR,
                radial_segments=24,
            )
            self._wheels.append((tyre, rim))
        # Loader: one or two arms (thin boxes along the chord A-B), the bucket at B.
        offsets = [0.0] if g.arm_spacing == 0.0 else [-g.arm_spacing / 2, g.arm_spacing / 2]
        self._arms = [
            (
                off,
                sc.add_box(
                    f"/loader/arm{i}",
                    color=_ARM_COLOR,
                    dimensions=(1.0, g.arm_width, g.arm_thickness),
                ),
            )
            for i, off in enumerate(offsets)
        ]
        # Loader towers: from the arm pivot straight down (chassis z) to the body's centre.
        self._towers = [
            (
                off,
                sc.add_box(
                    f"/loader/tower{i}",
                    color=_ARM_COLOR,
                    opacity=0.7,
                    dimensions=(g.arm_thickness * 1.2, g.arm_width, 1.0),
                ),
            )
            for i, off in enumerate(offsets)
        ]
        self._implement = sc.add_frame("/implement", show_axes=False)
        bv, bf = _bucket_mesh(g)
        sc.add_mesh_simple(
            "/implement/bucket",
            bv,
            bf,
            color=_BUCKET_COLOR,
            side="double",
            flat_shading=True,
        )
        # The load in the bucket: a heap on the floor, its height scaled to the payload shown
        # (full bucket = full scale); hidden when the bucket is empty or the payload unknown.
        heel = np.asarray(g.implement_heel, dtype=np.float64)
        self._heap = sc.add_box(
            "/implement/load",
            color=_LOAD_COLOR,
            dimensions=(0.6 * g.implement_depth, 0.92 * g.implement_width, 0.1),
            position=tuple(heel + np.array([0.3 * g.implement_depth, 0.0, 0.05])),
            visible=False,
        )
        # Stability zone and COG.
        self._zone: Any = None
        self._zone_edge = sc.add_line_segments(
            "/zone_edge",
            np.zeros((1, 2, 3)),
            _ZONE_EDGE_COLOR,
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )
        self._cog = sc.add_icosphere(
            "/cog",
            radius=g.cog_radius,
            color=status_color("unknown"),
            subdivisions=3,
            visible=False,
        )
        self._cog_line = sc.add_line_segments(
            "/cog_line",
            np.zeros((1, 2, 3)),
            status_color("unknown"),
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )
        self._cog_label = sc.add_label(
            "/cog/label",
            "COG",
            position=(0.0, 0.0, g.cog_radius * 1.3),
            anchor="bottom-center",
            depth_test=False,
            font_screen_scale=0.9,
        )
        self._cog_foot = sc.add_cylinder(
            "/cog_foot",
            radius=g.cog_radius * 0.8,
            height=0.01,
            color=status_color("unknown"),
            visible=False,
        )
        # GUI panel.
        s.gui.set_panel_label("loadtwin")
        self._gui_status = s.gui.add_html(
            '<div data-testid="loadtwin-status" data-status="unknown" role="status" '
            'aria-live="polite">Status: UNKNOWN</div>'
            '<div data-testid="loadtwin-fault" data-fault="false">Sensor fault: none</div>'
        )
        self._gui_numbers = s.gui.add_html(
            '<ul data-testid="loadtwin-readout"><li>Waiting for data…</li></ul>'
        )
        self._trend: list[tuple[float, float, float]] = []  # (t, shown, instant)
        self._trend_next = -math.inf
        self._trend_plot = s.gui.add_uplot(
            (np.array([-1.0, 0.0]), np.full(2, np.nan), np.full(2, np.nan), np.full(2, np.nan)),
            (
                {"label": "t [s]"},
                {"label": "payload [kg]", "stroke": "#1e5aa8", "width": 2},
                {"label": "instant [kg]", "stroke": "#aaaaaa", "width": 1},
                {
                    "label": "fill / dump",
                    "stroke": "#dc1e1e",
                    "width": 0,
                    "points": {"show": True, "size": 9, "fill": "#dc1e1e"},
                },
            ),
            title="Payload, last 60 s",
            scales={"x": {"time": False}},
            aspect=2.0,
        )
        self._controls_status: Any = None
        self._set_initial_camera(np.zeros(3), np.eye(3))

    def _camera_pose(
        self, chassis_position: FloatArray, chassis_rotation: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Side view from the machine's right: camera on the -y side, looking along +y, so
        forward (+x) is to the right of the screen, slightly from above."""
        g = self.geometry
        target = chassis_position + chassis_rotation @ np.asarray(g.view_center)
        # Heading only (yaw), so roll/pitch of the chassis does not swing the camera.
        fwd = chassis_rotation[:, 0].copy()
        fwd[2] = 0.0
        n = float(np.linalg.norm(fwd))
        fwd = np.array([1.0, 0.0, 0.0]) if n < 1e-6 else fwd / n
        right = np.array([fwd[1], -fwd[0], 0.0])  # -y side of the machine
        el = math.radians(g.view_elevation_deg)
        eye = target + g.view_distance * (math.cos(el) * right + np.array([0, 0, math.sin(el)]))
        return eye, target

    def _set_initial_camera(self, pos: FloatArray, R: FloatArray) -> None:
        eye, target = self._camera_pose(pos, R)
        ic = self.server.initial_camera
        ic.position = eye
        ic.look_at = target
        ic.up = (0.0, 0.0, 1.0)
        ic.fov = math.radians(self.geometry.view_fov_deg)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        eye, target = self.default_camera()
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.fov = math.radians(self.geometry.view_fov_deg)
            client.camera.position = eye
            client.camera.look_at = target

    # ------------------------------------------------------------------------------- push
    def _run(self) -> None:
        next_time = 0.0
        while True:
            self._wake.wait()
            if self._closing:
                return
            delay = next_time - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
                if self._closing:
                    return
            with self._lock:
                frame, self._pending = self._pending, None
                self._wake.clear()
                self._pushing = frame is not None
            if frame is None:
                continue
            t0 = time.monotonic()
            try:
                with self.server.atomic():
                    self._apply(frame)
                self._latest = frame
                self.updates_sent += 1
            except Exception:
                self.push_errors += 1
                log.exception("operator display: push failed")
            finally:
                with self._idle:
                    self._pushing = False
                    self._idle.notify_all()
            next_time = t0 + self._period

    def _apply(self, f: DisplayFrame) -> None:
        sc = self.server.scene
        R = f.chassis_rotation
        self._tractor.position = f.chassis_position
        self._tractor.wxyz = _wxyz(R)
        wheel_q = _wxyz(R @ _Rx90)
        for (tyre, rim), c, r in zip(self._wheels, f.wheel_centers, f.wheel_radii, strict=True):
            tyre.position = c
            tyre.wxyz = wheel_q
            if math.isfinite(r) and r > 0.0:
                tyre.radius = round(float(r), 3)
                rim.radius = round(0.6 * float(r), 3)

        # Arms: box x axis along the chord A->B, y along the chassis y (made orthogonal).
        chord = f.implement_pivot - f.arm_pivot
        length = float(np.linalg.norm(chord))
        if length > 1e-6:
            ex = chord / length
            ey = R[:, 1] - ex * float(R[:, 1] @ ex)
            ey /= max(float(np.linalg.norm(ey)), 1e-9)
            q = _wxyz(np.column_stack([ex, ey, np.cross(ex, ey)]))
            mid = 0.5 * (f.arm_pivot + f.implement_pivot)
            g = self.geometry
            for off, arm in self._arms:
                arm.position = mid + off * R[:, 1]
                arm.wxyz = q
                arm.dimensions = (round(length, 3), g.arm_width, g.arm_thickness)
        # Towers, in the chassis frame: from A down to the body's centre height.
        g = self.geometry
        a_c = R.T @ (f.arm_pivot - f.chassis_position)
        height = float(a_c[2]) - g.chassis_center[2]
        if height > 1e-3:
            q_c = _wxyz(R)
            for off, tower in self._towers:
                centre_c = a_c + np.array([0.0, off, -height / 2.0])
                tower.position = f.chassis_position + R @ centre_c
                tower.wxyz = q_c
                tower.dimensions = (g.arm_thickness * 1.2, g.arm_width, round(height, 3))
                tower.visible = True
        else:
            for _off, tower in self._towers:
                tower.visible = False
        self._implement.position = f.implement_pivot
        self._implement.wxyz = _wxyz(f.implement_rotation)

        # Stability zone.
        poly = f.support_polygon
        drawable = poly.shape[0] >= 3 and bool(np.all(np.isfinite(poly)))
        if drawable:
            verts, faces = _fan(poly)
            if self._zone is None or self._poly_k != poly.shape[0]:
                if self._zone is not None:
                    self._zone.remove()
                self._zone = sc.add_mesh_simple(
                    "/zone",
                    verts,
                    faces,
                    color=_ZONE_COLOR,
                    opacity=0.85,
                    side="double",
                    material="toon3",
                    cast_shadow=False,
                    receive_shadow=False,
                )
                self._poly_k = poly.shape[0]
            else:
                self._zone.vertices = verts
                self._zone.visible = True
        elif self._zone is not None:
            self._zone.visible = False
        if poly.shape[0] >= 2 and bool(np.all(np.isfinite(poly))):
            lifted = poly + np.array([0.0, 0.0, 2 * _LIFT])
            segs = np.stack([lifted, np.roll(lifted, -1, axis=0)], axis=1)
            if poly.shape[0] == 2:
                segs = segs[:1]
            self._zone_edge.points = segs
            self._zone_edge.visible = True
        else:
            self._zone_edge.visible = False

        # COG marker, its vertical line and its foot on the ground.
        color = status_color(f.status)
        if bool(np.all(np.isfinite(f.cog))):
            foot = _ground_point(f.cog, poly)
            self._cog.position = f.cog
            self._cog.color = color
            self._cog.visible = True
            self._cog_line.points = np.stack([f.cog, foot])[None, :, :]
            self._cog_line.colors = np.array([[color, color]], dtype=np.uint8)
            self._cog_line.visible = True
            self._cog_foot.position = foot + np.array([0.0, 0.0, 2 * _LIFT])
            self._cog_foot.color = color
            self._cog_foot.visible = True
        else:
            self._cog.visible = False
            self._cog_line.visible = False
            self._cog_foot.visible = False

        # Keep the ground under the machine (snapped to the 2 m sections: no visible jump).
        cx, cy = (float(v) for v in f.chassis_position[:2])
        if math.isfinite(cx) and math.isfinite(cy):
            self._grid.position = (round(cx / 2.0) * 2.0, round(cy / 2.0) * 2.0, 0.0)

        self._gui_status.content = status_html(f)
        self._gui_numbers.content = numbers_html(f)
        self._apply_heap(f)
        self._apply_trend(f)

    def _apply_heap(self, f: DisplayFrame) -> None:
        w, g = f.weighing, self.geometry
        kg = f.payload_shown
        fs = w.full_scale_kg if w is not None else math.nan
        if w is None or w.state == "empty" or not (math.isfinite(kg) and fs > 0):
            self._heap.visible = False
            return
        frac = max(0.05, min(1.0, kg / fs))
        h = round(frac * 0.9 * g.implement_height, 3)
        heel = np.asarray(g.implement_heel, dtype=np.float64)
        self._heap.dimensions = (0.6 * g.implement_depth, 0.92 * g.implement_width, h)
        self._heap.position = tuple(heel + np.array([0.3 * g.implement_depth, 0.0, h / 2]))
        self._heap.visible = True

    def _apply_trend(self, f: DisplayFrame) -> None:
        """Keep the last 60 s of the payload (0.2 s steps) and push it twice a second."""
        if not math.isfinite(f.t):
            return
        tr = self._trend
        if tr and f.t < tr[-1][0]:  # a new recording: a new trend
            tr.clear()
        shown = shown_payload(f)[0]
        if not tr or f.t - tr[-1][0] >= _TREND_DT:
            tr.append((f.t, shown, f.payload_mass))
        while tr and tr[0][0] < f.t - _TREND_S:
            tr.pop(0)
        now = time.monotonic()
        if now < self._trend_next or len(tr) < 2:
            return
        self._trend_next = now + _TREND_EVERY
        t = np.array([p[0] for p in tr]) - f.t
        marks = np.full(t.size, np.nan)
        y = np.array([p[1] for p in tr])
        if f.weighing is not None:
            for tm, _kind in f.weighing.marks:
                k = int(np.argmin(np.abs(t - (tm - f.t))))
                if abs(t[k] - (tm - f.t)) <= _TREND_DT:
                    marks[k] = y[k]
        self._trend_plot.data = (t, y, np.array([p[2] for p in tr]), marks)

    # --------------------------------------------------------------------------- controls
    def add_weigh_controls(self, actions: dict[str, Any]) -> None:
        """Operator controls of the scale: ``actions`` maps ``zero``, ``new_load``, ``undo``
        to a callable ``() -> str`` and ``target`` to ``(kg: float) -> str``; each returns
        the message shown (an exception's text is shown as a refusal). Only clients the
        access guard let in (same origin, the token) can reach them."""
        gui = self.server.gui
        with gui.add_folder("Scale"):
            target = gui.add_number("Target [kg]", initial_value=0.0, min=0.0, step=50.0)
            buttons = gui.add_button_group("Actions", ("Zero", "New load", "Undo last"))
            self._controls_status = gui.add_html('<div data-testid="loadtwin-control">ready</div>')

        def run(name: str, *a: Any) -> None:
            fn = actions.get(name)
            if fn is None:
                return
            try:
                msg = str(fn(*a))
            except Exception as e:  # a refusal (e.g. zero while loaded) is shown, not raised
                msg = f"refused: {e}"
            import html as _html

            self._controls_status.content = (
                f'<div data-testid="loadtwin-control">{_html.escape(msg)}</div>'
            )

        @target.on_update
        def _(_: Any) -> None:
            v = float(target.value)
            run("target", v if v > 0 else None)

        @buttons.on_click
        def _(event: Any) -> None:
            key = {"Zero": "zero", "New load": "new_load", "Undo last": "undo"}[event.target.value]
            run(key)
