"""The chain-member contract (nodes/member.py): every node chain_node composes provides its role's protocol,
checked on real instances of the nodes, composed as the chain builds them, in both modes."""
from __future__ import annotations

import inspect
import uuid

import pytest
import rclpy

from eha_control.nodes import member
from eha_control.nodes.chain_node import MEMBER_CLASSES, member_class

ROLES = {  # member -> the protocols the chain uses it through
    "plant_node": (member.SimSource,),
    "can_bridge_node": (member.CanSource,),
    "dob_node": (member.Estimator,),
    "controller_node": (member.Controller,),
    "reference_node": (member.Ticked,),
    "recorder_node": (member.Recorder,),
}
PROTOCOLS = (member.ChainMember, member.Pumped, member.SimSource, member.CanSource,
             member.Estimator, member.Controller, member.Recorder, member.Ticked)


def _methods(proto: type) -> dict[str, inspect.Signature]:
    """The protocol's methods (its own and inherited) with their signatures."""
    return {n: inspect.signature(f) for c in proto.__mro__ if c not in (object,) and c.__module__ == member.__name__
            for n, f in vars(c).items() if inspect.isfunction(f) and not n.startswith("_")}


def test_every_member_has_a_role():
    assert set(ROLES) == set(MEMBER_CLASSES)


@pytest.mark.parametrize("name", sorted(ROLES))
def test_member_class_has_the_protocols_methods_with_their_signatures(name):
    """Structural check of the class: each method the chain calls exists with the protocol's parameters."""
    cls = member_class(name)
    for proto in ROLES[name]:
        for meth, sig in _methods(proto).items():
            assert callable(getattr(cls, meth, None)), f"{name} has no {meth}()"
            params = list(inspect.signature(getattr(cls, meth)).parameters.values())
            want = list(sig.parameters)
            extra = params[len(want):]  # more parameters only with defaults: the chain's call still fits
            assert [p.name for p in params[:len(want)]] == want and all(p.default is not p.empty for p in extra), \
                f"{name}.{meth}{inspect.signature(getattr(cls, meth))} is not {meth}{sig}"


def _build(names: list[str], args: list[str]) -> dict[str, object]:
    nodes: dict[str, object] = {}
    for name in names:
        nodes[name] = member_class(name)(composed=True)
    return nodes


def _destroy(nodes: dict[str, object]) -> None:
    for name, node in nodes.items():
        if name in ("recorder_node", "can_bridge_node"):  # a writer thread, a CAN I/O thread
            node.on_shutdown()
        inputs = getattr(node, "inputs", None)
        if inputs is not None:
            inputs.destroy()
        node.destroy_node()


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_composed_members_satisfy_their_protocols(tmp_path, lockstep):
    """isinstance on the real composed nodes (the data attributes exist only on instances); a realtime plant and
    controller also have their deadline loop. A node is not what it does not provide (the check can fail)."""
    names = [n for n in ROLES if lockstep is False or n != "can_bridge_node"]  # the bridge is realtime only
    args = ["--ros-args", "-p", f"lockstep:={str(lockstep).lower()}", "-p", f"output:={tmp_path / 'm.mcap'}",
            "-p", "interface:=virtual", "-p", f"channel:=member_{uuid.uuid4().hex}"]
    rclpy.init(args=args)
    nodes: dict[str, object] = {}
    try:
        nodes = _build(names, args)
        for name, node in nodes.items():
            for proto in ROLES[name]:
                assert isinstance(node, proto), f"{name} is not a {proto.__name__}"
            held = {p.__name__ for p in PROTOCOLS if isinstance(node, p)}
            assert "ChainMember" in held, name
            if name in ("reference_node", "recorder_node"):  # no pump(): the chain never takes their inputs
                assert "Pumped" not in held, name
            if name == "dob_node":
                assert not {"Controller", "SimSource", "CanSource"} & held, held  # no publish_u, no realtime_step
        for name in ("plant_node", "controller_node"):
            assert isinstance(nodes[name], member.Looped) is (not lockstep), name
    finally:
        _destroy(nodes)
        rclpy.shutdown()
