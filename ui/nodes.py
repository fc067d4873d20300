"""The node editor: the 'Motion Effect Nodes' tree type and its nodes, generated from the pure
declarations in effects/nodegraph/library.py (Malt style: a node type is written down once, in the core).

- MotionEffectNodeTree (bl_idname 'MotionEffectNodeTree'), one generated Node class per NodeType
  (bl_idname 'MotionEffectNode' + CamelCase(type id), e.g. MotionEffectNodeEffectMotionBlur), the
  Effect socket, and an Add menu with one submenu per category.
- object.motion_effects.node_tree: when set, the tree replaces the object's effect list.
- Curve settings (Float Curve, an effect's CURVE param) and Color Ramps need a CurveMapping / ColorRamp
  owner for Blender's widgets: each lives in a helper node of the hidden node group
  ui.properties.CURVE_GROUP (saved with the file); the node stores the helper's name in
  '<setting>_node'.  engine/nodes.py reads them.
- A panel under the effect list selects the tree and says when a scripted effect will not run.

May import bpy and effects (declarations); never engine/.
"""
from __future__ import annotations

import sys

import bpy
from bpy.props import PointerProperty, StringProperty

from ..effects import nodegraph
from ..effects.nodegraph import EFFECT
from ..effects.scripted import known_trust, scripts_allowed
from . import properties as props

TREE_ID = "MotionEffectNodeTree"
EFFECT_SOCKET_ID = "MotionEffectSocketEffect"

CATEGORIES = (("INPUT", "Input"), ("MATH", "Math"), ("CURVES", "Curves"), ("TEXTURE", "Texture"),
              ("SHADER", "Shader"), ("EFFECT", "Effect"), ("OUTPUT", "Output"))

_FLOAT_SOCKET = {"FACTOR": "NodeSocketFloatFactor", "FRAMES": "NodeSocketFloat",
                 "LENGTH": "NodeSocketFloatDistance", "ANGLE": "NodeSocketFloatAngle"}
_SOCKET = {"VECTOR": "NodeSocketVector", "COLOR": "NodeSocketColor", EFFECT: EFFECT_SOCKET_ID}


def socket_idname(s) -> str:
    if s.kind == "FLOAT":
        return _FLOAT_SOCKET.get(s.unit, "NodeSocketFloat")
    return _SOCKET[s.kind]


def node_idname(type_id: str) -> str:
    return "MotionEffectNode" + "".join(w.capitalize() for w in type_id.split("_"))


def prop_attr(ntype, p) -> str:
    """Attribute holding a setting on the Blender node (helper-node name for curves and ramps)."""
    if p.kind == "CURVE" or is_ramp(ntype, p):
        return p.name + "_node"
    return p.name


def is_ramp(ntype, p) -> bool:
    return ntype.type_id == "COLOR_RAMP" and p.name == "elements"


def is_text(ntype, p) -> bool:
    return ntype.effect == "SCRIPTED" and p.name == "text"


# -- trust (shared with engine/nodes.py) -----------------------------------------------------------

def script_trust(runs_drivers=None) -> tuple:
    """(allowed, reason) for the open file.  runs_drivers: does Blender run this file's Python drivers
    (engine.trust asks Blender); None: the last answer (effects.scripted.known_trust), which is what a
    panel can use (drawing cannot ask)."""
    prefs = bpy.context.preferences
    pref = bool(prefs.filepaths.use_scripts_auto_execute)
    if runs_drivers is None:
        runs_drivers = known_trust(pref)
    return scripts_allowed(
        runs_drivers=runs_drivers, use_auto_execute=pref,
        excluded=[(e.path, bool(e.use_glob)) for e in prefs.autoexec_paths],
        blend_path=bpy.data.filepath, windows=sys.platform.startswith("win"))


# -- helper nodes for curve and ramp widgets -----------------------------------------------------------

def _helper_group(create: bool):
    ng = bpy.data.node_groups.get(props.CURVE_GROUP)
    if ng is None and create:
        ng = bpy.data.node_groups.new(props.CURVE_GROUP, "ShaderNodeTree")
        ng.use_fake_user = True
    return ng


def helper(node, attr: str):
    """The helper node named by node.<attr>, or None."""
    ng = _helper_group(False)
    name = getattr(node, attr, "")
    return ng.nodes.get(name) if (ng is not None and name) else None


def _new_helper(node, ntype, p, source=None):
    ng = _helper_group(True)
    if is_ramp(ntype, p):
        h = ng.nodes.new("ShaderNodeValToRGB")
        if source is not None:
            _copy_ramp(source.color_ramp, h.color_ramp)
    else:
        h = ng.nodes.new("ShaderNodeFloatCurve")
        if source is not None:
            props._write_points(h.mapping, _polyline(source.mapping))
            for a, b in zip(source.mapping.curves[0].points, h.mapping.curves[0].points):
                b.handle_type = a.handle_type
            h.mapping.update()
        else:
            props._write_points(h.mapping, p.default)
    setattr(node, prop_attr(ntype, p), h.name)
    return h


def _polyline(mapping):
    return sorted((float(pt.location[0]), float(pt.location[1])) for pt in mapping.curves[0].points)


def _copy_ramp(src, dst):
    dst.interpolation = src.interpolation
    dst.color_mode = src.color_mode
    while len(dst.elements) > len(src.elements):
        dst.elements.remove(dst.elements[-1])
    while len(dst.elements) < len(src.elements):
        dst.elements.new(1.0)
    for a, b in zip(src.elements, dst.elements):
        b.position = a.position
        b.color = a.color


def set_curve(node, setting: str, points) -> None:
    """Set a node's curve setting (Float Curve 'curve', an effect's CURVE param) to the polyline through
    points [(x, y), ...] (x sorted, in [0, 1]); the Python counterpart of editing its widget."""
    t = node.me_type()
    p = t.prop(setting)
    pts = p.validate(t.label, points)
    h = helper(node, prop_attr(t, p)) or _new_helper(node, t, p)
    props._write_points(h.mapping, pts)


# -- sockets, tree, nodes ---------------------------------------------------------------------------

class MotionEffectSocketEffect(bpy.types.NodeSocket):
    """An effect program: links from effect nodes into the Effect Output."""
    bl_idname = EFFECT_SOCKET_ID
    bl_label = "Effect"

    def draw(self, context, layout, node, text):
        layout.label(text=text)

    def draw_color(self, context, node):
        return (0.93, 0.55, 0.18, 1.0)

    @classmethod
    def draw_color_simple(cls):
        return (0.93, 0.55, 0.18, 1.0)


class MotionEffectNodeTree(bpy.types.NodeTree):
    """Effect programs of an object, as nodes (paper §5): set it in Object > Motion Effects."""
    bl_idname = TREE_ID
    bl_label = "Motion Effect Nodes"
    bl_icon = "NODETREE"


class MotionEffectNodeBase:
    """Shared behaviour of the generated node classes; me_type_id names the declaration."""
    me_type_id = ""

    @classmethod
    def poll(cls, ntree):
        return ntree.bl_idname == TREE_ID

    @classmethod
    def me_type(cls):
        return nodegraph.get_node_type(cls.me_type_id)

    def init(self, context):
        t = self.me_type()
        for s in t.inputs:
            sock = self.inputs.new(socket_idname(s), s.name, identifier=s.identifier, use_multi_input=s.multi)
            if s.kind == "FLOAT":
                sock.default_value = float(s.default)
            elif s.kind == "COLOR":
                sock.default_value = tuple(float(x) for x in s.default) + (1.0,)
            elif s.kind == "VECTOR":
                sock.default_value = tuple(float(x) for x in s.default)
            if s.implicit:
                # Like Blender's texture coordinates: unlinked, the input is the per-fragment field.
                sock.hide_value = True
            if s.doc:
                sock.description = s.doc
        for s in t.outputs:
            sock = self.outputs.new(socket_idname(s), s.name, identifier=s.identifier)
            if s.doc:
                sock.description = s.doc
        for p in t.props:
            if p.kind == "CURVE" or is_ramp(t, p):
                _new_helper(self, t, p)

    def copy(self, node):
        t = self.me_type()
        for p in t.props:
            if p.kind == "CURVE" or is_ramp(t, p):
                src = helper(node, prop_attr(t, p))
                _new_helper(self, t, p, source=src)

    def free(self):
        t = self.me_type()
        ng = _helper_group(False)
        for p in t.props:
            if p.kind == "CURVE" or is_ramp(t, p):
                h = helper(self, prop_attr(t, p))
                if h is not None and ng is not None:
                    ng.nodes.remove(h)

    def draw_buttons(self, context, layout):
        t = self.me_type()
        for p in t.props:
            if t.type_id == "COLOR_RAMP" and p.name == "interpolation":
                continue   # the ramp widget has its own interpolation menu
            attr = prop_attr(t, p)
            if p.kind == "CURVE" or is_ramp(t, p):
                h = helper(self, attr)
                if h is None:
                    layout.label(text=f"{p.label or p.name}: default (re-add the node to edit)", icon="INFO")
                elif is_ramp(t, p):
                    layout.template_color_ramp(h, "color_ramp", expand=True)
                else:
                    layout.template_curve_mapping(h, "mapping")
            elif p.kind == "IMAGE":
                layout.template_ID(self, attr, new="image.new", open="image.open")
            else:
                layout.prop(self, attr)

    def draw_label(self):
        t = self.me_type()
        if t.effect == "SCRIPTED" and getattr(self, "text", None) is not None:
            return f"Scripted: {self.text.name}"
        return t.label


def _node_annotations(t) -> dict:
    ann = {}
    for p in t.props:
        if t.type_id == "COLOR_RAMP" and p.name == "interpolation":
            continue
        attr = prop_attr(t, p)
        if is_ramp(t, p):
            ann[attr] = StringProperty(name="Ramp Node", default="", options={"HIDDEN"},
                                       description=f"Helper node holding this ramp in '{props.CURVE_GROUP}'")
        elif is_text(t, p):
            ann[attr] = PointerProperty(type=bpy.types.Text, name="Program", description=p.doc)
        else:
            ann[attr] = props.param_property(p)
    return ann


def make_node_class(t):
    return type(node_idname(t.type_id), (MotionEffectNodeBase, bpy.types.Node),
                {"bl_idname": node_idname(t.type_id), "bl_label": t.label, "bl_description": t.doc,
                 "bl_icon": "NONE", "me_type_id": t.type_id, "__annotations__": _node_annotations(t)})


# -- Add menu -------------------------------------------------------------------------------------

def _menu_class(cat, label, types):
    def draw(self, context):
        for t in types():
            op = self.layout.operator("node.add_node", text=t.label)
            op.type = node_idname(t.type_id)
            op.use_transform = True
    return type(f"NODE_MT_motion_effects_{cat.lower()}", (bpy.types.Menu,),
                {"bl_idname": f"NODE_MT_motion_effects_{cat.lower()}", "bl_label": label, "draw": draw})


def _types_of(cat):
    return lambda: [t for t in nodegraph.node_types().values() if t.category == cat and t.type_id in _classes_by_type]


def _draw_add_menu(self, context):
    space = context.space_data
    if getattr(space, "tree_type", "") != TREE_ID:
        return
    for cat, label in CATEGORIES:
        self.layout.menu(f"NODE_MT_motion_effects_{cat.lower()}", text=label)


# -- object property, operator, panel ----------------------------------------------------------------

def _poll_tree(self, tree):
    return tree.bl_idname == TREE_ID


class MOTIONEFFECTS_OT_node_tree_new(bpy.types.Operator):
    """Create a Motion Effect node tree with an Effect Output and use it for this object"""
    bl_idname = "motion_effects.node_tree_new"
    bl_label = "New Effect Node Tree"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.object is not None

    def execute(self, context):
        tree = bpy.data.node_groups.new("Motion Effects", TREE_ID)
        out = tree.nodes.new(node_idname("OUTPUT"))
        out.location = (300.0, 0.0)
        context.object.motion_effects.node_tree = tree
        return {"FINISHED"}


def scripted_nodes(tree):
    return [n for n in tree.nodes if getattr(n, "me_type_id", "") == "EFFECT_SCRIPTED" and not n.mute]


class MOTIONEFFECTS_PT_object_nodes(bpy.types.Panel):
    bl_label = "Effect Nodes"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"
    bl_parent_id = "MOTIONEFFECTS_PT_object"
    COMPAT_ENGINES = {"MOTION_EFFECTS"}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES and context.object is not None

    def draw(self, context):
        layout = self.layout
        s = context.object.motion_effects
        layout.template_ID(s, "node_tree", new="motion_effects.node_tree_new")
        tree = s.node_tree
        texts = []
        if tree is not None:
            texts += [n.text.name if n.text is not None else "" for n in scripted_nodes(tree)]
        else:
            texts += [e.scripted.text for e in s.effects if e.type == "SCRIPTED" and e.enabled
                      and hasattr(e, "scripted")]
        if texts:
            ok, reason = script_trust()
            if not ok:
                col = layout.column(align=True)
                for name in texts:
                    col.label(text=f"Scripted effect '{name}' will not run", icon="ERROR")
                col.label(text=reason)


_classes_by_type: dict = {}
_registered: list = []


def register():
    for cls in (MotionEffectSocketEffect, MotionEffectNodeTree):
        bpy.utils.register_class(cls)
        _registered.append(cls)
    for t in nodegraph.node_types().values():
        cls = make_node_class(t)
        bpy.utils.register_class(cls)
        _registered.append(cls)
        _classes_by_type[t.type_id] = cls
    for cat, label in CATEGORIES:
        cls = _menu_class(cat, label, _types_of(cat))
        bpy.utils.register_class(cls)
        _registered.append(cls)
    for cls in (MOTIONEFFECTS_OT_node_tree_new, MOTIONEFFECTS_PT_object_nodes):
        bpy.utils.register_class(cls)
        _registered.append(cls)
    bpy.types.NODE_MT_add.append(_draw_add_menu)
    # The object namespace is ui/properties.py's; the node tree joins it here, after it is registered.
    props.MotionEffectsObjectSettings.node_tree = PointerProperty(
        type=bpy.types.NodeTree, poll=_poll_tree, name="Effect Nodes",
        description="A Motion Effect node tree; when set it replaces the effect list")


def unregister():
    del props.MotionEffectsObjectSettings.node_tree
    bpy.types.NODE_MT_add.remove(_draw_add_menu)
    while _registered:
        bpy.utils.unregister_class(_registered.pop())
    _classes_by_type.clear()
