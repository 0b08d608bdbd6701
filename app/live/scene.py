"""The viser scene of the joint: built once, then updated by assigning handle properties inside ``atomic()``.

Node names (stable; tests and the browser read them):

- ``/joint/base``, ``/joint/tip``: frames of the measured pose (tip at the PCC position for the measured q).
- ``/joint/disks``: batched disk meshes along the measured arc; ``/joint/bellows``: the four chambers as
  line segments coloured by pressure (8 kPa blue → 400 kPa red).
- ``/reference/disks``, ``/reference/tip``: the reference pose as a translucent ghost.
- ``/true/disks``, ``/true/tip``: the true pose (shown only when the frame carries a different ``x_true``).
- ``/plan/best``: the best member's predicted tip path, thick, fading from magenta at the tip to pale at the
  horizon's end, with ``/plan/points`` marking each predicted step; ``/plan/ahead``: the plan's last predicted
  step continued at its angular velocity for ``lookahead_s`` (a thin fading line: at the paper's horizon of
  5 × 0.02 s the plan itself spans millimetres, the look-ahead shows where it is heading); ``/plan/elites``: a
  few of the planner's sampled paths (the next-best by cost: NEMPC's elites, MPPI's / predictive sampling's
  best samples, CEM's elites), thinner, in the colour of the planner that drew them (:data:`ELITE_COLORS`).
- ``/trail/measured``: the last tip positions.

``JointScene(target, root="/x")`` prefixes every name with ``/x`` (a scene that must not collide with another
one's nodes in the same browser). ``LEGEND`` names each colour for the view's panel.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from app.live.geometry import rotation_to_wxyz
from core.physics import kinematics as kin
from core.state import P_MAX, P_MIN

#: Chamber directions in the base frame (rad about +z): p1 at +y, p2 at −y, p3 at −x, p4 at +x (physics.md).
CHAMBER_ANGLES = np.array([np.pi / 2, -np.pi / 2, np.pi, 0.0])

MEASURED_COLOR = (120, 150, 190)
REFERENCE_COLOR = (40, 200, 90)
TRUE_COLOR = (250, 150, 30)
PLAN_COLOR = (230, 40, 200)
PLAN_FADED = (250, 200, 245)
ELITE_COLOR = (170, 90, 200)
#: The sampled paths' colour per planner (``planner`` key of the spec), and its name in the legend.
ELITE_COLORS: dict[str, tuple[int, int, int]] = {
    "nempc": ELITE_COLOR,
    "mppi": (150, 95, 40),
    "cem": (60, 60, 60),
    "ps": (215, 45, 45),
}
PLANNER_NAMES: dict[str, str] = {
    "nempc": "NEMPC",
    "mppi": "MPPI",
    "cem": "CEM",
    "ps": "predictive sampling",
}
TRAIL_COLOR = (250, 220, 40)
#: The colours of the scene in words, for the panel's legend: (colour, what it shows).
LEGEND: tuple[tuple[tuple[int, int, int], str], ...] = (
    (MEASURED_COLOR, "joint (measured pose)"),
    (REFERENCE_COLOR, "reference pose (ghost)"),
    (TRUE_COLOR, "true pose (where it differs from the measured one)"),
    (PLAN_COLOR, "plan: predicted tip path (fading to the horizon), then its direction"),
    *(
        (ELITE_COLORS[k], f"elite plans of {PLANNER_NAMES[k]}: its next-best sampled paths (thinner)")
        for k in ELITE_COLORS
    ),
    (TRAIL_COLOR, "tip trail"),
    ((40, 90, 255), "bellows: 8 kPa (blue) … 400 kPa (red)"),
)


@dataclass(frozen=True)
class JointGeometry:
    """Drawing geometry (m). The length is the joint's nominal h = 0.21 m; the disks are drawn smaller than the
    model's inertia radius r = 0.16 m so the bellows, tip frame and plan stay visible."""

    length: float = 0.21
    disk_radius: float = 0.075
    disk_thickness: float = 0.004
    n_disks: int = 15
    chamber_offset: float = 0.045
    bellows_thickness: float = 0.022
    trail_length: int = 120
    max_elites: int = 4
    plan_thickness: float = 0.012
    elite_thickness: float = 0.005
    #: How far ahead the plan's direction is drawn (s), at its last predicted angular velocity.
    lookahead_s: float = 0.6
    #: The model step of a plan's points (s), for the look-ahead.
    plan_dt: float = 0.02
    #: Angles are clamped to this (rad) along the look-ahead (the controller's default angle limit).
    angle_limit: float = 1.6


def pressure_colors(p: np.ndarray) -> np.ndarray:
    """RGB uint8 colours for pressures ``p`` (kPa, any shape): blue at P_MIN to red at P_MAX. → (..., 3)."""
    f = np.clip((np.asarray(p, dtype=float) - P_MIN) / (P_MAX - P_MIN), 0.0, 1.0)[..., None]
    lo = np.array([40.0, 90.0, 255.0])
    hi = np.array([255.0, 40.0, 30.0])
    return (lo + (hi - lo) * f).astype(np.uint8)


def _disk_mesh(radius: float, thickness: float, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along z centred on the origin: vertices (V, 3) float32, faces (F, 3) uint32."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=-1)
    top = np.concatenate([ring, np.full((segments, 1), thickness / 2)], axis=1)
    bot = np.concatenate([ring, np.full((segments, 1), -thickness / 2)], axis=1)
    verts = np.concatenate([top, bot, [[0, 0, thickness / 2]], [[0, 0, -thickness / 2]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    ct, cb = 2 * segments, 2 * segments + 1
    faces = np.concatenate(
        [
            np.stack([i, j, segments + j], -1),
            np.stack([i, segments + j, segments + i], -1),
            np.stack([np.full(segments, ct), j, i], -1),
            np.stack([np.full(segments, cb), segments + i, segments + j], -1),
        ]
    )
    return verts.astype(np.float32), faces.astype(np.uint32)


def _angles_of(value: Any) -> np.ndarray | None:
    """(u, v) in rad from a state (8,), a pair (2,) or the first row of a trajectory (T, 8) / (T, 2)."""
    if value is None:
        return None
    a = np.asarray(value, dtype=float)
    if a.ndim == 2:
        a = a[0]
    if a.shape == (8,):
        return a[6:8]
    if a.shape == (2,):
        return a
    return None


def _fading_colors(n_seg: int, start: tuple[int, int, int], end: tuple[int, int, int]) -> np.ndarray:
    """Per-segment colours (n_seg, 2, 3) uint8 blending from ``start`` to ``end`` along a polyline."""
    f = np.linspace(0.0, 1.0, n_seg + 1)[:, None]
    pts = (np.asarray(start, float) * (1 - f) + np.asarray(end, float) * f).astype(np.uint8)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def _polyline_segments(points: np.ndarray) -> np.ndarray:
    """Consecutive points (N, 3) → segments (N−1, 2, 3); a single point becomes one degenerate segment."""
    if len(points) < 2:
        points = np.repeat(points[:1], 2, axis=0) if len(points) else np.zeros((2, 3))
    return np.stack([points[:-1], points[1:]], axis=1)


class JointScene:
    """The scene of one viser server. Build once with ``JointScene(server)``, then call ``show(...)``."""

    def __init__(
        self,
        server: viser.ViserServer | viser.ClientHandle,
        geometry: JointGeometry | None = None,
        root: str = "",
    ) -> None:
        self.server = server
        self.root = root.rstrip("/")
        self.geometry = g = geometry or JointGeometry()
        self._trail: deque[np.ndarray] = deque(maxlen=g.trail_length)
        verts, faces = _disk_mesh(g.disk_radius, g.disk_thickness)
        n = g.n_disks
        pos0, rot0 = kin.disk_frames(np.zeros(2), g.length, n)
        wxyz0 = rotation_to_wxyz(rot0)
        tip0 = (0.0, 0.0, g.length)
        scene = server.scene
        r = self.root
        if not r:
            scene.set_up_direction("+z")
        self.grid = scene.add_grid(
            f"{r}/ground", width=1.0, height=1.0, cell_size=0.05, position=(0, 0, -0.001)
        )
        self.base = scene.add_frame(f"{r}/joint/base", axes_length=0.08, axes_radius=0.004)
        self.tip = scene.add_frame(f"{r}/joint/tip", axes_length=0.08, axes_radius=0.004, position=tip0)
        self.disks = scene.add_batched_meshes_simple(
            f"{r}/joint/disks",
            verts,
            faces,
            batched_wxyzs=wxyz0,
            batched_positions=pos0,
            batched_colors=MEASURED_COLOR,
            opacity=0.85,
        )
        self.bellows = scene.add_line_segments(
            f"{r}/joint/bellows",
            self._bellows_segments(pos0, rot0),
            colors=self._bellows_colors(np.full(4, P_MIN)),
            thickness=g.bellows_thickness,
        )
        self.ref_disks = scene.add_batched_meshes_simple(
            f"{r}/reference/disks",
            verts,
            faces,
            batched_wxyzs=wxyz0,
            batched_positions=pos0,
            batched_colors=REFERENCE_COLOR,
            opacity=0.2,
            cast_shadow=False,
            receive_shadow=False,
        )
        self.ref_tip = scene.add_frame(
            f"{r}/reference/tip",
            axes_length=0.05,
            axes_radius=0.003,
            position=tip0,
            origin_color=REFERENCE_COLOR,
        )
        self.true_disks = scene.add_batched_meshes_simple(
            f"{r}/true/disks",
            verts,
            faces,
            batched_wxyzs=wxyz0,
            batched_positions=pos0,
            batched_colors=TRUE_COLOR,
            opacity=0.35,
            visible=False,
            cast_shadow=False,
        )
        self.true_tip = scene.add_frame(
            f"{r}/true/tip",
            axes_length=0.05,
            axes_radius=0.003,
            position=tip0,
            origin_color=TRUE_COLOR,
            visible=False,
        )
        seg0 = _polyline_segments(np.array([tip0, tip0]))
        self.plan = scene.add_line_segments(
            f"{r}/plan/best", seg0, colors=PLAN_COLOR, thickness=g.plan_thickness
        )
        self.plan_points = scene.add_point_cloud(
            f"{r}/plan/points",
            np.array([tip0], dtype=np.float32),
            colors=PLAN_COLOR,
            point_size=0.008,
            point_shape="circle",
        )
        self.ahead = scene.add_line_segments(
            f"{r}/plan/ahead", seg0, colors=PLAN_FADED, thickness=g.plan_thickness / 2, visible=False
        )
        self.elites = scene.add_line_segments(
            f"{r}/plan/elites", seg0, colors=ELITE_COLOR, thickness=g.elite_thickness, visible=False
        )
        self.trail = scene.add_line_segments(f"{r}/trail/measured", seg0, colors=TRAIL_COLOR, thickness=0.004)
        #: The colour the sampled paths are drawn in now (that of the planner of the last frame with elites).
        self.elite_color: tuple[int, int, int] = ELITE_COLOR
        self._frames_shown = 0

    # ----- geometry helpers -------------------------------------------------------------------------------
    def _bellows_segments(self, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Chamber centre lines: (4·(n−1), 2, 3) segments, chamber-major."""
        d = self.geometry.chamber_offset
        offsets = np.stack(
            [d * np.cos(CHAMBER_ANGLES), d * np.sin(CHAMBER_ANGLES), np.zeros(4)], -1
        )  # (4, 3)
        pts = pos[None, :, :] + np.einsum("nij,cj->cni", rot, offsets)  # (4, n, 3)
        segs = np.stack([pts[:, :-1], pts[:, 1:]], axis=2)  # (4, n-1, 2, 3)
        return segs.reshape(-1, 2, 3)

    def _bellows_colors(self, p: np.ndarray) -> np.ndarray:
        n_seg = self.geometry.n_disks - 1
        c = pressure_colors(np.asarray(p, dtype=float)[:4])  # (4, 3)
        return np.broadcast_to(c[:, None, None, :], (4, n_seg, 2, 3)).reshape(-1, 2, 3).copy()

    def _pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Disk positions and rotations, tip position and tip quaternion for angles ``q`` = (u, v)."""
        g = self.geometry
        pos, rot = kin.disk_frames(np.asarray(q[:2], dtype=float), g.length, g.n_disks)
        return pos, rot, pos[-1], rotation_to_wxyz(rot[-1])

    def tip_path(self, plan: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """Predicted tip positions (T, 3) in m for a plan of angles (T, 2) rad (or states (T, 8))."""
        a = np.asarray(plan, dtype=float)
        if a.ndim != 2 or len(a) == 0:
            return np.zeros((0, 3))
        if a.shape[1] == 8:
            a = a[:, 6:8]
        return kin.tip_position(a[:, :2], self.geometry.length)

    def lookahead(self, plan: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """The plan's direction ahead (M, 3) in m: its last predicted step's angular velocity continued for
        ``lookahead_s`` from the plan's end (angles clamped to ±``angle_limit``); empty for < 2 points."""
        a = np.asarray(plan, dtype=float)
        if a.ndim != 2 or len(a) < 2:
            return np.zeros((0, 3))
        if a.shape[1] == 8:
            a = a[:, 6:8]
        g = self.geometry
        step = a[-1, :2] - a[-2, :2]
        n = max(2, round(g.lookahead_s / g.plan_dt))
        k = np.arange(n + 1)[:, None]
        q = np.clip(a[-1, :2] + k * step, -g.angle_limit, g.angle_limit)
        return kin.tip_position(q, g.length)

    # ----- update ---------------------------------------------------------------------------------------------
    def reset_trail(self) -> None:
        self._trail.clear()

    def show(
        self,
        x: Sequence[float] | np.ndarray,
        *,
        ref: Any = None,
        x_true: Sequence[float] | np.ndarray | None = None,
        plan: Sequence[Sequence[float]] | np.ndarray | None = None,
        elites: Sequence[Any] | None = None,
        planner: str | None = None,
    ) -> None:
        """Show a state ``x`` (8,) = [p1..p4 kPa, du, dv rad/s, u, v rad], with optional reference (state,
        (u, v) pair or trajectory), true state (8,), predicted plan (T, 2) of (u, v) and elite plans (k, T, 2),
        drawn in the colour of ``planner`` (the spec's ``planner`` key; None: NEMPC's)."""
        xm = np.asarray(x, dtype=float)
        pos, rot, tip, tip_q = self._pose(xm[6:8])
        self._trail.append(tip)
        q_ref = _angles_of(ref)
        xt = None if x_true is None else np.asarray(x_true, dtype=float)
        show_true = xt is not None and xt.shape == (8,) and not np.allclose(xt[6:8], xm[6:8], atol=1e-6)
        path = self.tip_path(plan) if plan is not None else np.zeros((0, 3))
        elite_paths = [self.tip_path(e) for e in (elites or [])[: self.geometry.max_elites]]
        elite_paths = [p for p in elite_paths if len(p) >= 2]
        wxyz = rotation_to_wxyz(rot)
        with self.server.atomic():
            self.disks.batched_positions = pos
            self.disks.batched_wxyzs = wxyz.astype(np.float32)
            self.bellows.points = self._bellows_segments(pos, rot)
            self.bellows.colors = self._bellows_colors(xm[:4])
            self.tip.position = tip
            self.tip.wxyz = tip_q
            if q_ref is not None:
                rpos, rrot, rtip, rtip_q = self._pose(q_ref)
                self.ref_disks.batched_positions = rpos
                self.ref_disks.batched_wxyzs = rotation_to_wxyz(rrot).astype(np.float32)
                self.ref_tip.position = rtip
                self.ref_tip.wxyz = rtip_q
            if show_true and xt is not None:
                tpos, trot, ttip, ttip_q = self._pose(xt[6:8])
                self.true_disks.batched_positions = tpos
                self.true_disks.batched_wxyzs = rotation_to_wxyz(trot).astype(np.float32)
                self.true_tip.position = ttip
                self.true_tip.wxyz = ttip_q
            self.true_disks.visible = show_true
            self.true_tip.visible = show_true
            if len(path) >= 1:
                pts = np.concatenate([tip[None], path])
                segs = _polyline_segments(pts)
                self.plan.points = segs
                self.plan.colors = _fading_colors(len(segs), PLAN_COLOR, PLAN_FADED)
                self.plan_points.points = path.astype(np.float32)
                self.plan.visible = self.plan_points.visible = True
                ahead = self.lookahead(plan) if plan is not None else np.zeros((0, 3))
                if len(ahead) >= 2 and float(np.linalg.norm(ahead[-1] - ahead[0])) > 1e-4:
                    segs = _polyline_segments(ahead)
                    self.ahead.points = segs
                    self.ahead.colors = _fading_colors(len(segs), PLAN_FADED, (255, 255, 255))
                    self.ahead.visible = True
                else:
                    self.ahead.visible = False
            else:
                self.plan.visible = self.plan_points.visible = self.ahead.visible = False
            if elite_paths:
                self.elites.points = np.concatenate([_polyline_segments(p) for p in elite_paths])
                color = ELITE_COLORS.get(planner or "nempc", ELITE_COLOR)
                if color != self.elite_color:
                    self.elites.colors = np.asarray(color, dtype=np.uint8)
                    self.elite_color = color
                self.elites.visible = True
            else:
                self.elites.visible = False
            self.trail.points = _polyline_segments(np.array(self._trail))
        self._frames_shown += 1

    def show_frame(self, frame: dict[str, Any]) -> None:
        """Show a streamed frame ``{"x_meas", "x_true", "ref", "plan", "elites"?, "metrics": {"planner"?...}}``
        (see docs/live-view.md)."""
        planner = (frame.get("metrics") or {}).get("planner")
        self.show(
            frame["x_meas"],
            ref=frame.get("ref"),
            x_true=frame.get("x_true"),
            plan=frame.get("plan"),
            elites=frame.get("elites"),
            planner=planner if isinstance(planner, str) else None,
        )
