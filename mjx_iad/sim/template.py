"""The articulated template: ONE small MJCF model whose per-env fields describe any part of any object.

Scheme (docs/engine.md): an interaction moves one part; the base is fixed, parts are independent
(part contacts and gravity off), so the interacted part's dynamics do not depend on the rest of
the object. The template is therefore a single "part" body attached to the world with a fixed
sequence of joint slots (default slide, hinge, slide), a mocap "gripper" body and one weld. Per env,
``jax.vmap`` batches the fields MJX lets vary (FACTS.md): body pose (the part frame at zero joint
values), inertia, joint anchors/axes/ranges, damping, armature, weld data. A part's joint chain
(1 joint, or 2 stacked through a helper link, or a spurious extra DoF) maps onto the slots in order;
unused slots get a zero axis (no Jacobian, no motion). One compile serves every object.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_iad.sim.suction import SuctionConfig

KINDS = {"hinge": 0, "slide": 1}
JOINT_KIND = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}
UNLIMITED = 1.0e3  # range used for continuous joints (limits are static in MJX)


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
        for i, kind in enumerate(tcfg.slots))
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


def template_model(cfg: SuctionConfig = SuctionConfig(), tcfg: TemplateConfig = TemplateConfig()) -> mujoco.MjModel:
    m = mujoco.MjModel.from_xml_string(template_xml(cfg, tcfg))
    assert not m.body_sameframe[2], "template inertial frame must not coincide with the body frame"
    return m


def slot_kinds(tcfg: TemplateConfig) -> np.ndarray:
    return np.array([KINDS[s] for s in tcfg.slots], dtype=np.int32)
