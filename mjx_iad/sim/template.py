"""The articulated template: ONE small MJCF model whose per-env fields describe any part of any object.

Scheme (docs/engine.md): an interaction moves one part; the base is fixed, parts are independent
(part contacts and gravity off), so the interacted part's dynamics do not depend on the rest of
the object. The template is therefore a single "part" body attached to the world with a fixed
sequence of joint slots (default slide, hinge, slide), a mocap "gripper" body and one weld. Per env,
``jax.vmap`` batches the fields MJX lets vary (FACTS.md): body pose (the part frame at zero joint
values), inertia, joint anchors/axes/ranges, damping, armature, weld data. A part's joint chain
(1 joint, or 2 stacked through a helper link, or a spurious extra DoF) maps onto the slots in order;
unused slots get a zero axis (no Jacobian, no motion). One compile serves every object.

The specialisation lives here with the XML: the body ids, :class:`PartParams` (the template fields of
one part; the library holds them for every part, ``ObjectLibrary.parts``) and :func:`env_model`.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_iad.sim.suction import SuctionConfig

KINDS = {"hinge": 0, "slide": 1}
JOINT_KIND = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}
UNLIMITED = 1.0e3  # range used for continuous joints (limits are static in MJX)
GRIPPER_BODY, PART_BODY = 1, 2  # template body ids (0 is the world); template_model checks them by name


@dataclass(frozen=True)
class TemplateConfig:
    slots: tuple[str, ...] = ("slide", "hinge", "slide")


class UnsupportedChain(ValueError):
    pass


def map_chain(kinds: list[str], slots: tuple[str, ...]) -> list[int]:
    """Slot index for each joint of a chain, in order (a subsequence match), or UnsupportedChain."""
    out, start = [], 0
    for k in kinds:
        for s in range(start, len(slots)):
            if slots[s] == k:
                out.append(s)
                start = s + 1
                break
        else:
            raise UnsupportedChain(f"joint chain {kinds} does not fit the template slots {slots}")
    return out


def template_xml(cfg: SuctionConfig, tcfg: TemplateConfig) -> str:
    """MJCF of the template. Placeholder values are non-trivial on purpose: MuJoCo marks bodies with
    coinciding frames as simple at compile time and MJX then ignores per-env changes (FACTS.md)."""
    sr = f"{max(cfg.limit_timeconst, 2 * cfg.timestep)} 1"  # per env: direct mode, see suction.limit_solref
    si = " ".join(str(x) for x in cfg.limit_solimp)
    joints = "\n".join(
        f'      <joint name="slot{i}" type="{kind}" pos="0.01 0.02 0.03" axis="0.267 0.535 0.802" range="-1 1" '
        f'limited="true" damping="1" frictionloss="1e-6" armature="0.001" solreflimit="{sr}" solimplimit="{si}"/>'
        for i, kind in enumerate(tcfg.slots)
    )
    gravity = "0 0 -9.81" if cfg.gravity else "0 0 0"
    return f"""<mujoco model="mjx_iad_template">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep}" integrator="Euler" solver="Newton" iterations="{cfg.iterations}"
          ls_iterations="{cfg.ls_iterations}" gravity="{gravity}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="gripper" mocap="true" pos="0 0 1"/>
    <body name="part" pos="0.1 0.2 0.3" quat="0.9 0.1 0.2 0.3">
      <inertial pos="0.011 0.022 0.033" quat="0.95 0.1 0.2 0.2" mass="1" diaginertia="0.1 0.2 0.25"/>
{joints}
      <geom type="sphere" size="0.01" contype="0" conaffinity="0" mass="0"/>
    </body>
  </worldbody>
  <equality>
    <weld name="suction" body1="gripper" body2="part" solref="{" ".join(map(str, cfg.weld_solref))}"
          solimp="{" ".join(map(str, cfg.weld_solimp))}" torquescale="{cfg.torquescale}"/>
  </equality>
</mujoco>
"""


def template_model(
    cfg: SuctionConfig = SuctionConfig(), tcfg: TemplateConfig = TemplateConfig()
) -> mujoco.MjModel:
    m = mujoco.MjModel.from_xml_string(template_xml(cfg, tcfg))
    assert m.body("gripper").id == GRIPPER_BODY and m.body("part").id == PART_BODY
    assert not m.body_sameframe[PART_BODY], "template inertial frame must not coincide with the body frame"
    return m


def slot_kinds(tcfg: TemplateConfig) -> np.ndarray:
    return np.array([KINDS[s] for s in tcfg.slots], dtype=np.int32)


# ---------------------------------------------------------------------------------------------
# The template's per-env specialisation
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class PartParams:
    """The template fields of one part (add leading axes for a table: the library holds (O, K, ...)).

    Part body frame at zero joint values with its parent at rest (world frame, metres); inertia of
    the part's subtree in that body frame (kg, kg m^2); S template slots in ``TemplateConfig`` order.
    """

    frame_pos: jax.Array  # (3,) body frame at zero joint values
    frame_quat: jax.Array  # (4,)
    mass: jax.Array  # () composite mass of the subtree, kg
    ipos: jax.Array  # (3,) composite COM in the body frame
    iquat: jax.Array  # (4,) principal axes in the body frame
    inertia: jax.Array  # (3,) principal moments, kg m^2
    invweight: jax.Array  # (2,) MuJoCo body_invweight0 of the part body (constraint scaling)
    active: jax.Array  # (S,) bool: the slot carries one of the part's joints
    pos: jax.Array  # (S, 3) joint anchor in the body frame
    axis: jax.Array  # (S, 3) unit axis in the body frame
    range: jax.Array  # (S, 2) radians / metres
    limited: jax.Array  # (S,) bool (False: continuous hinge)
    rest: jax.Array  # (S,) joint value at the rest pose
    damping: jax.Array  # (S,)
    frictionloss: jax.Array  # (S,)
    armature: jax.Array  # (S,)
    slot_invweight: jax.Array  # (S,) MuJoCo dof_invweight0 (limit constraint scaling)
    primary: jax.Array  # () int32: the slot whose range defines end states and success

    def __getitem__(self, index) -> PartParams:
        """Index the leading axes of every field at once: ``table[obj, part]`` (one gather per leaf)."""
        return jax.tree_util.tree_map(lambda x: x[index], self)


def env_model(base: mjx.Model, params: PartParams) -> mjx.Model:
    """The template specialised to one part (vmap over ``params`` for a batch).

    Unused slots get a zero axis: their Jacobian columns vanish, so they feel no force and stay at
    exactly 0 (a huge armature instead ruins float32 Newton steps). Armature 1 keeps M invertible.
    """
    act = params.active
    return base.replace(
        body_pos=base.body_pos.at[PART_BODY].set(params.frame_pos),
        body_quat=base.body_quat.at[PART_BODY].set(params.frame_quat),
        body_mass=base.body_mass.at[PART_BODY].set(params.mass),
        body_ipos=base.body_ipos.at[PART_BODY].set(params.ipos),
        body_iquat=base.body_iquat.at[PART_BODY].set(params.iquat),
        body_inertia=base.body_inertia.at[PART_BODY].set(params.inertia),
        body_invweight0=base.body_invweight0.at[PART_BODY].set(params.invweight),
        jnt_pos=jnp.where(act[:, None], params.pos, 0.0),
        jnt_axis=jnp.where(act[:, None], params.axis, 0.0),
        jnt_range=jnp.where(act[:, None], params.range, jnp.array([-1.0, 1.0])),
        dof_damping=jnp.where(act, params.damping, 0.0),
        dof_frictionloss=jnp.where(act, jnp.maximum(params.frictionloss, 1e-6), 1e-6),
        dof_armature=jnp.where(act, params.armature, 1.0),
        dof_invweight0=jnp.where(act, params.slot_invweight, 1.0),
    )
