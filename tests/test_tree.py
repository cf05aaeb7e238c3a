"""The body tree helpers (mjx_iad.sim.tree) on a hand-written nested model and a converted object."""

import mujoco
import numpy as np
import pytest

from mjx_iad.sim import tree

NESTED = """<mujoco><worldbody>
  <body name="carcass"><geom size="0.1"/>
    <body name="door"><joint type="hinge"/><geom size="0.1"/>
      <body name="panel"><geom size="0.1"/>
        <body name="knob"><joint type="hinge"/><geom size="0.1"/></body></body>
      <body name="hinge_cover"><geom size="0.1"/></body></body>
    <body name="drawer"><joint type="slide"/><geom size="0.1"/></body></body>
  <body name="floor_box"><geom size="0.1"/></body>
</worldbody></mujoco>"""


@pytest.fixture(scope="module")
def nested():
    return mujoco.MjModel.from_xml_string(NESTED)


def test_subtree_and_ancestors_of_a_nested_model(nested):
    ids = {nested.body(i).name: i for i in range(nested.nbody)}
    names = {i: n for n, i in ids.items()}
    assert [names[b] for b in tree.subtree(nested, ids["door"])] == ["door", "panel", "knob", "hinge_cover"]
    assert [names[b] for b in tree.subtree(nested, ids["knob"])] == ["knob"]
    assert tree.subtree(nested, 0) == list(range(nested.nbody))  # preorder of ids in MJCF order
    assert [names[b] for b in tree.ancestors(nested, ids["knob"])] == ["knob", "panel", "door", "carcass"]
    assert tree.ancestors(nested, ids["floor_box"]) == [ids["floor_box"]]
    assert tree.ancestors(nested, 0) == []


def _brute_force_subtree(model, body):
    """b is below ``body`` when walking b's parents reaches it (the definition, one body at a time)."""
    out = []
    for b in range(model.nbody):
        a = b
        while a != body and a > 0:
            a = model.body_parentid[a]
        if a == body:
            out.append(b)
    return out


def test_subtree_is_the_inverse_of_ancestors_on_a_converted_object(two_link_model):
    model = mujoco.MjModel.from_xml_path(str(two_link_model))
    for body in range(model.nbody):
        sub = tree.subtree(model, body)
        assert len(sub) == len(set(sub)) and sub[0] == body
        assert sorted(sub) == _brute_force_subtree(model, body)
        for b in range(1, model.nbody):
            assert (b in sub) == (body in tree.ancestors(model, b) or body == 0)
    # a real model's body tree: every joint-carrying body's ancestors end below the world
    jointed = np.flatnonzero(model.body_jntnum > 0)
    assert len(jointed) >= 2
    assert all(tree.ancestors(model, b)[-1] == model.body_rootid[b] for b in jointed)
