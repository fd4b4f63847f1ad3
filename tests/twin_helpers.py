"""Helpers for tests that compare the twin's MuJoCo state with the project's mechanics."""

from __future__ import annotations

import mujoco
import numpy as np

from loadtwin.twin import Twin


def chassis_com_as_drawn(tw: Twin) -> np.ndarray:
    """MuJoCo's whole-model COM [m] in the chassis frame with the joints that
    :func:`loadtwin.dynamics.vehicle_com` does not model (the tyre slides, the suspension) put
    back at their drawing positions, every other joint as simulated (``mj_kinematics`` on a
    copy of the data). On the first twin's linear tyres these hardly move; the progressive
    tyres settle a few centimetres from the drawing, so the raw COM differs by the wheel
    bodies' share of that."""
    m = tw.model
    d = mujoco.MjData(m)
    d.qpos[:] = tw.data.qpos
    for j, a in tw.tm.qadr.items():
        if j.startswith("tyre_") or j == "suspension":
            d.qpos[a] = m.qpos0[a]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    b = tw.layout.body_chassis
    R = d.xmat[b].reshape(3, 3)
    out: np.ndarray = R.T @ (d.subtree_com[0] - d.xpos[b])
    return out
