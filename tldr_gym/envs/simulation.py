"""MuJoCo models of planar serial chains whose physical parameters change between episodes.

A chain is built once from XML; a new episode's parameters are written into the compiled model
exactly (masses, inertias, centres of mass, link attachments, damping and the visual geoms), then
``mj_setConst`` refreshes the derived constants. The result matches a fresh compile of the same
parameters (``tests/test_simulation.py``).

Integrator: Euler with ``eulerdamp`` disabled, so damping is explicit and the finite-difference
acceleration ``(v_{t+1} - v_t) / dt`` obeys the inverse dynamics at ``(q_t, v_t)`` exactly.

MuJoCo's automatic reset is disabled (``autoreset``): on a huge or non-finite acceleration MuJoCo
would otherwise put the state back to rest, zero its own warning counters and carry on, so a
stepper could not tell that the transition is not the physics. With it disabled the state goes
bad for everyone to see and ``data.warning[...].number`` only grows; the env reads both and ends
the episode as diverged. On every valid, stable trajectory the flag changes nothing.

The ``target`` site (the reference marker) hangs from the world body: its ``site_pos`` is a world
position.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

LINK_RADIUS = 0.05
_MINOR_INERTIA = 1e-3  # inertia about the link axis: never excited by a planar hinge


@dataclass(frozen=True)
class Link:
    """One rigid link hanging from a hinge about +y, extending along -z."""

    mass: float
    length: float
    com: float
    inertia: float
    damping: float


def _inertia_diag(link: Link) -> tuple[float, float, float]:
    minor = min(_MINOR_INERTIA, link.inertia)
    return (link.inertia, link.inertia, minor)


def chain_xml(
    links: Sequence[Link],
    actuated: Sequence[int],
    torque_limits: Sequence[float],
    timestep: float,
    gravity: float,
    name: str,
    view_reach: float | None = None,
) -> str:
    """The MJCF of a chain: ``links[0]`` hangs from the origin, each next link from the end of
    the previous one; joint ``i`` is ``joint{i+1}``; the motors drive the ``actuated`` joints.
    The side camera frames where a chain of length ``view_reach`` (default: this one's) moves: the
    lower part of the circle it sweeps (its references hang below the pivot) and a little above
    the pivot. The ``target`` site, a child of the world body, marks the reference: a red sphere
    wider than the links, so it shows around the tip it should meet."""
    reach = sum(link.length for link in links)
    colours = ("0.20 0.45 0.80 1", "0.85 0.45 0.15 1", "0.3 0.7 0.3 1")
    body = ""
    for i, link in reversed(list(enumerate(links))):
        parent_length = links[i - 1].length if i > 0 else 0.0
        ixx, iyy, izz = _inertia_diag(link)
        body = f"""
      <body name="link{i + 1}" pos="0 0 {-parent_length!r}">
        <joint name="joint{i + 1}" type="hinge" axis="0 1 0" damping="{link.damping!r}"/>
        <inertial pos="0 0 {-link.com!r}" mass="{link.mass!r}" diaginertia="{ixx!r} {iyy!r} {izz!r}"/>
        <geom name="geom{i + 1}" type="capsule" pos="0 0 {-link.length / 2!r}"
              size="{LINK_RADIUS} {link.length / 2!r}" rgba="{colours[i % 3]}"/>{body}
      </body>"""
    motors = "".join(
        f'\n    <motor name="motor{j + 1}" joint="joint{j + 1}" gear="1" ctrllimited="true" '
        f'ctrlrange="{-lim!r} {lim!r}"/>'
        for j, lim in zip(actuated, torque_limits)
    )
    extent = view_reach or reach
    # MuJoCo's default vertical field of view is 45 degrees: at this distance the frame's half-width
    # is 0.8 extent, centred 0.25 extent below the pivot
    distance, height = 1.95 * extent, -0.25 * extent
    return f"""<mujoco model="{name}">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{timestep!r}" gravity="0 0 {-gravity!r}" integrator="Euler">
    <flag contact="disable" eulerdamp="disable" autoreset="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="640"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.95 0.95 0.97" rgb2="0.75 0.8 0.85"
             width="64" height="64"/>
  </asset>
  <worldbody>
    <light pos="0 -4 4" dir="0 1 -1" castshadow="false"/>
    <camera name="side" pos="0 {-distance!r} {height!r}" xyaxes="1 0 0 0 0 1"/>
    <geom name="pivot" type="cylinder" size="0.06 0.02" euler="1.5708 0 0" rgba="0.2 0.2 0.2 1"/>
    <site name="target" type="sphere" size="{1.8 * LINK_RADIUS!r}" pos="0 0 {-reach!r}" rgba="0.9 0.1 0.1 0.6"/>{body}
  </worldbody>
  <actuator>{motors}
  </actuator>
</mujoco>
"""


def apply_links(model: mujoco.MjModel, data: mujoco.MjData, links: Sequence[Link]) -> None:
    """Write the links' parameters into a compiled chain model, exactly."""
    for i, link in enumerate(links):
        body = i + 1  # body 0 is the world
        model.body_mass[body] = link.mass
        model.body_inertia[body] = _inertia_diag(link)
        model.body_ipos[body] = (0.0, 0.0, -link.com)
        model.body_iquat[body] = (1.0, 0.0, 0.0, 0.0)
        model.body_pos[body] = (0.0, 0.0, -links[i - 1].length if i > 0 else 0.0)
        model.dof_damping[i] = link.damping
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"geom{i + 1}")
        model.geom_pos[geom] = (0.0, 0.0, -link.length / 2)
        model.geom_size[geom, 1] = link.length / 2
        model.geom_rbound[geom] = link.length / 2 + LINK_RADIUS
        model.geom_aabb[geom, 5] = link.length / 2 + LINK_RADIUS
    mujoco.mj_setConst(model, data)


def mass_matrix(links: Sequence[Link], q: Any) -> np.ndarray:
    """The joint-space inertia matrix ``M(q)`` of the chain (what ``mj_fullM`` gives), closed form:
    shape ``(..., n, n)`` for angles ``q`` of shape ``(..., n)``.

    A planar chain of hinges: ``M_ij = sum_{k >= max(i, j)} I_k + m_k (c_k - p_i) . (c_k - p_j)``
    with ``p_i`` joint ``i``'s position and ``c_k`` link ``k``'s centre of mass (the chains have no
    armature). Pure: no MuJoCo model involved, so it can judge parameters before they are applied."""
    n = len(links)
    phi = np.cumsum(np.asarray(q, dtype=np.float64), axis=-1)
    direction = np.stack([-np.sin(phi), -np.cos(phi)], axis=-1)  # each link's axis in the x-z plane
    lengths = np.array([link.length for link in links])
    ends = np.cumsum(lengths[:, None] * direction, axis=-2)
    joints = np.concatenate([np.zeros_like(ends[..., :1, :]), ends[..., :-1, :]], axis=-2)
    m = np.zeros(phi.shape + (n,))
    for k, link in enumerate(links):
        arms = (joints[..., k, :] + link.com * direction[..., k, :])[..., None, :] - joints[..., : k + 1, :]
        m[..., : k + 1, : k + 1] += link.inertia + link.mass * (arms @ np.swapaxes(arms, -1, -2))
    return m


def inverse_dynamics(model: mujoco.MjModel, data: mujoco.MjData, q, qd, qdd) -> np.ndarray:
    """MuJoCo's ``mj_inverse``: the generalised force that realises ``qdd`` at ``(q, qd)``.

    Uses ``data`` as scratch space: its state is overwritten."""
    data.qpos[:], data.qvel[:], data.qacc[:] = q, qd, qdd
    mujoco.mj_inverse(model, data)
    return data.qfrc_inverse.copy()
