"""Server-side scene state: the nodes exist, and the drawn poses follow the PCC formulas for known q."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.live.scene import LEGEND, PLAN_COLOR, JointGeometry, JointScene, pressure_colors
from core.physics import kinematics as kin

NODES = (
    "/joint/base",
    "/joint/tip",
    "/joint/disks",
    "/joint/bellows",
    "/reference/disks",
    "/reference/tip",
    "/true/disks",
    "/true/tip",
    "/plan/best",
    "/plan/points",
    "/plan/ahead",
    "/plan/elites",
    "/trail/measured",
)


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


@pytest.fixture
def scene(server: viser.ViserServer) -> JointScene:
    return JointScene(server)  # re-adding nodes under the same names replaces them


def pcc_tip(u: float, v: float, h: float) -> np.ndarray:
    phi = np.hypot(u, v)
    s, e = np.sin(phi) / phi, (1 - np.cos(phi)) / phi**2
    return h * np.array([e * v, -e * u, s])


def test_nodes_exist(server: viser.ViserServer, scene: JointScene) -> None:
    names = set(server.scene._handle_from_node_name)  # viser 1.1.1 (pinned): the server's node registry
    missing = [n for n in NODES if n not in names]
    assert not missing, missing
    assert len(scene.disks.batched_positions) == JointGeometry().n_disks


def test_tip_at_pcc_position(scene: JointScene) -> None:
    g = scene.geometry
    x = np.array([300.0, 8.0, 150.0, 60.0, 0.0, 0.0, 0.7, -0.4])
    scene.show(x, ref=[0.2, 0.1])
    np.testing.assert_allclose(scene.tip.position, pcc_tip(0.7, -0.4, g.length), atol=1e-9)
    np.testing.assert_allclose(scene.ref_tip.position, pcc_tip(0.2, 0.1, g.length), atol=1e-9)
    # The tip frame's orientation is the PCC rotation.
    w, qx, qy, qz = scene.tip.wxyz
    r = kin.rotation(np.array([0.7, -0.4]))
    np.testing.assert_allclose(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - w * qz)],
            [2 * (qx * qy + w * qz), 1 - 2 * (qx * qx + qz * qz)],
        ],
        r[:2, :2],
        atol=1e-6,
    )
    # The last disk sits at the tip, the first at the base (float32 on the wire).
    np.testing.assert_allclose(scene.disks.batched_positions[-1], scene.tip.position, atol=1e-6)
    np.testing.assert_allclose(scene.disks.batched_positions[0], 0.0, atol=1e-7)


def test_bellows_coloured_by_pressure(scene: JointScene) -> None:
    x = np.array([400.0, 8.0, 200.0, 8.0, 0.0, 0.0, 0.1, 0.1])
    scene.show(x)
    n_seg = scene.geometry.n_disks - 1
    colors = np.asarray(scene.bellows.colors).reshape(4, n_seg, 2, 3)
    np.testing.assert_array_equal(colors[:, 0, 0], pressure_colors(x[:4]))
    assert colors[0, 0, 0, 0] > colors[1, 0, 0, 0]  # 400 kPa is redder than 8 kPa
    # The four chambers sit at the chamber offset from the backbone at the base: p1 +y, p2 −y, p3 −x, p4 +x.
    base_points = np.asarray(scene.bellows.points).reshape(4, n_seg, 2, 3)[:, 0, 0]
    d = scene.geometry.chamber_offset
    np.testing.assert_allclose(base_points, [[0, d, 0], [0, -d, 0], [-d, 0, 0], [d, 0, 0]], atol=1e-6)


def test_plan_trail_and_true_pose(scene: JointScene) -> None:
    g = scene.geometry
    x = np.array([8.0, 8.0, 8.0, 8.0, 0.0, 0.0, 0.3, 0.0])
    plan = [[0.3, 0.0], [0.35, 0.05], [0.4, 0.1]]
    scene.show(x, plan=plan, x_true=x)  # identical truth: hidden
    assert scene.plan.visible and not scene.true_tip.visible
    points = np.asarray(scene.plan.points)
    assert points.shape == (3, 2, 3)  # from the tip through the predicted tips
    np.testing.assert_allclose(points[-1, 1], pcc_tip(0.4, 0.1, g.length), atol=1e-6)
    x_true = x.copy()
    x_true[6:8] = [0.25, 0.02]
    scene.show(x, x_true=x_true, elites=[plan, plan])
    assert scene.true_tip.visible and scene.elites.visible
    np.testing.assert_allclose(scene.true_tip.position, pcc_tip(0.25, 0.02, g.length), atol=1e-9)
    assert np.asarray(scene.trail.points).shape == (1, 2, 3)  # two shown poses → one trail segment
    scene.show(x)
    assert not scene.plan.visible and not scene.elites.visible and not scene.true_tip.visible


def test_a_short_plan_is_drawn_visibly_with_its_direction_ahead(scene: JointScene) -> None:
    """Issue 18 item 6: at the default horizon (5 × 0.02 s) the plan spans millimetres and was a dot. It is drawn
    thick, fading from the tip to the horizon, with a marker per predicted step, and continued as a look-ahead
    (the last predicted step's angular velocity for lookahead_s) that reaches centimetres."""
    g = scene.geometry
    x = np.array([200.0, 8.0, 8.0, 100.0, 0.0, 0.0, 0.3, 0.0])
    plan = [[0.3 + 0.004 * k, 0.0] for k in range(1, 6)]  # 5 steps, 0.2 rad/s
    scene.show(x, plan=plan, elites=[plan])
    assert g.plan_thickness >= 0.01 and scene.plan.thickness == g.plan_thickness
    span = np.linalg.norm(scene.tip_path(plan)[-1] - scene.tip.position)
    assert span < 0.005  # the plan itself: millimetres
    colors = np.asarray(scene.plan.colors)
    np.testing.assert_array_equal(colors[0, 0], PLAN_COLOR)  # strong at the tip …
    assert colors[-1, 1].astype(int).sum() > colors[0, 0].astype(int).sum()  # … paler at the horizon
    assert np.asarray(scene.plan_points.points).shape == (5, 3)
    assert scene.ahead.visible
    ahead = np.asarray(scene.ahead.points)
    n = round(g.lookahead_s / g.plan_dt)
    assert ahead.shape == (n, 2, 3)
    np.testing.assert_allclose(ahead[0, 0], pcc_tip(0.32, 0.0, g.length), atol=1e-6)  # from the plan's end
    np.testing.assert_allclose(ahead[-1, 1], pcc_tip(0.32 + 0.004 * n, 0.0, g.length), atol=1e-6)
    assert np.linalg.norm(ahead[-1, 1] - ahead[0, 0]) > 5 * span
    # A plan that holds still has no direction to show.
    scene.show(x, plan=[[0.3, 0.0]] * 5)
    assert scene.plan.visible and not scene.ahead.visible


def test_the_legend_names_every_drawn_colour() -> None:
    texts = " ".join(t for _, t in LEGEND)
    for word in ("measured", "reference", "true", "plan", "elite", "trail", "kPa"):
        assert word in texts


def test_a_rooted_scene_prefixes_its_nodes(server: viser.ViserServer) -> None:
    JointScene(server, root="/second")
    names = set(server.scene._handle_from_node_name)
    assert {"/second/joint/tip", "/second/plan/best"} <= names
