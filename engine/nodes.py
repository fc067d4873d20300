"""Reading effect node trees and scripted effects from Blender (the engine side of DESIGN.md §5).

effects_from_object(ob, report) is the one call the scene reader makes per object: the node tree's
effects when object.motion_effects.node_tree is set (it replaces the effect list), the effect list
with its Scripted entries checked and loaded when it has any, else None (read the list as usual).

Scripted programs (Text datablocks) run only where Blender would run the file's Python drivers
(engine.trust.script_trust asks Blender; effects.scripted.scripts_allowed words it); otherwise that
effect is skipped, the report callable says why, and everything else renders.
"""
from __future__ import annotations

import bpy

from ..effects import nodegraph, scripted
from ..effects.nodegraph import GraphDesc, LinkDesc, NodeDesc, NodeGraphError
from ..ui import nodes as ui_nodes
from ..ui import properties as props
from . import trust
from .effect_list import read_effects
from .errors import SceneReadError


def _error(msg):
    return SceneReadError(msg)


# -- reading a tree ------------------------------------------------------------------------------

def curve_points(mapping) -> tuple:
    """A CurveMapping as control points: the polyline when every handle is VECTOR, otherwise the
    widget's curve sampled at ui.properties.CURVE_EXPORT_SAMPLES points (the effect list's rule)."""
    curve = mapping.curves[0]
    pts = sorted((float(pt.location[0]), float(pt.location[1])) for pt in curve.points)
    if all(pt.handle_type == "VECTOR" for pt in curve.points):
        return tuple(pts)
    mapping.initialize()
    n = props.CURVE_EXPORT_SAMPLES
    x0, x1 = pts[0][0], pts[-1][0]
    xs = [x0 + (x1 - x0) * i / (n - 1) for i in range(n)]
    return tuple((x, float(mapping.evaluate(curve, x))) for x in xs)


def ramp_elements(ramp, node_name: str) -> tuple:
    if ramp.color_mode != "RGB":
        raise NodeGraphError(f"node '{node_name}' (Color Ramp): color mode {ramp.color_mode} is not supported; "
                             "use RGB", node_name, "elements")
    if ramp.interpolation not in ("LINEAR", "CONSTANT", "EASE"):
        raise NodeGraphError(f"node '{node_name}' (Color Ramp): interpolation {ramp.interpolation} is not "
                             "supported; use Linear, Constant or Ease", node_name, "elements")
    return tuple((float(e.position), tuple(float(c) for c in e.color)) for e in ramp.elements)


def socket_value(sock, size: int | None = None):
    """A socket's unlinked value as Python numbers: a float, or a tuple of floats (its first `size`
    components when given: 3 takes a colour's RGB).  The one reader of socket values (the node
    trees here, the materials in engine/shading.py)."""
    v = sock.default_value
    try:
        out = tuple(float(x) for x in v)
    except TypeError:
        return float(v)
    return out if size is None else out[:size]


def _node_values(node, t, scripts: dict) -> dict:
    values = {}
    for s in t.inputs:
        if s.kind == nodegraph.EFFECT:
            continue
        sock = node.inputs.get(s.name)
        sock = next((x for x in node.inputs if x.identifier == s.identifier), sock)
        if sock is not None and hasattr(sock, "default_value"):
            values[s.identifier] = socket_value(sock, 3)
    for p in t.props:
        attr = ui_nodes.prop_attr(t, p)
        if t.type_id == "COLOR_RAMP" and p.name == "interpolation":
            h = ui_nodes.helper(node, ui_nodes.prop_attr(t, t.prop("elements")))
            values[p.name] = h.color_ramp.interpolation if h is not None else p.default
            continue
        if ui_nodes.is_ramp(t, p):
            h = ui_nodes.helper(node, attr)
            values[p.name] = ramp_elements(h.color_ramp, node.name) if h is not None else ""
        elif p.kind == "CURVE":
            h = ui_nodes.helper(node, attr)
            values[p.name] = curve_points(h.mapping) if h is not None else p.default
        elif ui_nodes.is_text(t, p):
            text = getattr(node, attr)
            values[p.name] = text.name if text is not None else ""
            if text is not None:
                scripts[text.name] = text.as_string()
        elif p.kind == "IMAGE":
            img = getattr(node, attr)
            values[p.name] = bpy.path.abspath(img.filepath, library=img.library) if img is not None else ""
        elif p.kind == "INT_LIST":
            values[p.name] = props.parse_int_list(getattr(node, attr), t.label, p.name)
        elif p.kind in ("COLOR", "VECTOR"):
            values[p.name] = tuple(float(x) for x in getattr(node, attr))
        else:
            values[p.name] = getattr(node, attr)
        if p.kind in ("FLOAT", "COLOR", "VECTOR") and not node.is_property_set(attr):
            # A node saved when this parameter was still a socket (before it was declared
            # per_fragment=False) keeps its typed-in value there; a link into it is reported by the
            # compiler, naming the node and the socket.
            old = next((x for x in node.inputs if x.identifier == p.name and hasattr(x, "default_value")), None)
            if old is not None:
                values[p.name] = socket_value(old, 3)
    return values


def _through_reroutes(link):
    """(node, socket) a link really comes from, following reroute nodes back; None if unconnected."""
    seen = set()
    while link.from_node.bl_idname == "NodeReroute":
        if link.from_node.name in seen:
            return None
        seen.add(link.from_node.name)
        ins = [l for l in link.from_node.inputs[0].links if l.is_valid and not l.is_muted]
        if not ins:
            return None
        link = ins[0]
    return link.from_node, link.from_socket


def graph_from_tree(tree, trusted: bool = False) -> GraphDesc:
    """The pure description of a Motion Effect node tree: our nodes, their values, their links
    (multi-input links in the socket's top-to-bottom order), the Text sources they use."""
    types = nodegraph.node_types()
    nodes, links, scripts = [], [], {}
    ours = {}
    for node in tree.nodes:
        tid = getattr(node, "me_type_id", "")
        if node.bl_idname in ("NodeReroute", "NodeFrame"):
            continue
        if tid not in types:
            raise NodeGraphError(f"tree '{tree.name}': node '{node.name}' ({node.bl_idname}) is not a Motion "
                                 "Effect node; remove it", node.name)
        ours[node.name] = node
        nodes.append(NodeDesc(node.name, tid, _node_values(node, types[tid], scripts), muted=bool(node.mute)))
    for node in ours.values():
        for sock in node.inputs:
            for l in sock.links:
                if l.is_muted:
                    continue
                if not l.is_valid:
                    # Blender marks a link invalid when it closes a cycle or joins incompatible sockets.
                    raise NodeGraphError(f"node '{node.name}' socket '{sock.name}': the link from "
                                         f"'{l.from_node.name}' is invalid (it closes a cycle, or the socket "
                                         "types do not match); remove it", node.name, sock.identifier)
                src = _through_reroutes(l)
                if src is None or src[0].name not in ours:
                    continue
                links.append(LinkDesc(src[0].name, src[1].identifier, node.name, sock.identifier))
    return GraphDesc(nodes, links, name=tree.name, scripts=scripts, trusted=trusted)


# -- scripted effects ----------------------------------------------------------------------------

def scripts_trusted() -> tuple:
    """(allowed, reason): may the open file run scripted effects (exactly when Blender would run its
    Python drivers; engine/trust.py asks Blender)."""
    return trust.script_trust()


def _script_loader(sources: dict, trusted: bool, reason: str):
    def load(name: str):
        if not trusted:
            scripted.unload_script(name)
            raise nodegraph.EffectSkipped(f"scripted effect '{name}' skipped: {reason}")
        if name not in sources:
            raise scripted.ScriptError(f"Text '{name}' does not exist in this file", name)
        return scripted.load_script(name, sources[name])
    return load


def _say(report, level: str, msg: str):
    if report is not None:
        report({level}, msg)


def effects_from_object(ob, report=None):
    """The object's effects as effects.scene.EffectInstance list, or None when it has neither a node
    tree nor a Scripted entry (the caller then reads its effect list itself).

    report(type_set, message) (RenderEngine.report) hears about skipped scripted effects.  Invalid trees
    and broken scripts raise SceneReadError naming the object, tree, node and socket."""
    s = ob.motion_effects
    tree = getattr(s, "node_tree", None)
    if tree is not None:
        if tree.bl_idname != ui_nodes.TREE_ID:
            raise _error(f"object '{ob.name}': node tree '{tree.name}' is a {tree.bl_idname}; Motion Effects "
                         "needs a 'Motion Effect Nodes' tree (or clear the node tree to use the effect list)")
        trusted, reason = scripts_trusted()
        try:
            desc = graph_from_tree(tree, trusted)
            compiled = nodegraph.compile_graph(desc, _script_loader(desc.scripts, trusted, reason))
        except NodeGraphError as e:
            raise _error(f"object '{ob.name}', node tree '{tree.name}': {e}") from None
        for node, why in compiled.skipped:
            _say(report, "WARNING", f"object '{ob.name}', node '{node}': {why}")
        # Entries with linked fields are ProgramInstances; effects.builtin.run_object_effects runs
        # their compiled program (fields evaluated per fragment, then the declared effect).
        return compiled.instances()
    if not any(e.type == "SCRIPTED" and e.enabled for e in s.effects):
        return None
    return prepare_scripted(ob.name, read_effects(ob), report)


def prepare_scripted(obj_name: str, effects: list, report=None) -> list:
    """Effect-list entries with Scripted ones loaded (trusted file) or left out with a report."""
    trusted, reason = scripts_trusted()
    out = []
    for inst in effects:
        if inst.type_id != "SCRIPTED" or not inst.enabled:
            out.append(inst)
            continue
        name = inst.params.get("text", "")
        text = bpy.data.texts.get(name) if name else None
        if not trusted:
            scripted.unload_script(name)
            _say(report, "WARNING", f"object '{obj_name}', effect '{inst.name}': scripted effect '{name}' "
                                    f"skipped: {reason}")
            continue
        if text is None:
            raise _error(f"object '{obj_name}', effect '{inst.name}': Text '{name}' does not exist; pick the "
                         "Text holding the program")
        try:
            scripted.load_script(name, text.as_string())
        except scripted.ScriptError as e:
            raise _error(f"object '{obj_name}', effect '{inst.name}': {e}") from None
        out.append(inst)
    return out
