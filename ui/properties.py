"""Blender properties, generated from the effect declarations (one declaration per effect: docs/DESIGN.md §5).

One namespace PointerProperty per ID type (BlendLuxCore style):

    scene.motion_effects            MotionEffectsSceneSettings   (render settings)
    object.motion_effects           MotionEffectsObjectSettings  (.effects, .active_index)
    view_layer.motion_effects       MotionEffectsViewLayerSettings (.use_pass_<layer>)

Each effect entry (object.motion_effects.effects[i]) holds its type, enabled, window_past and
window_future, and one sub-group per declared effect type whose fields are that type's declared
params: entry.<type_id.lower()>.<param name>, e.g. entry.speed_lines.width.  The sub-group classes
are generated at register() time from effects.api.effect_types(), so a declaration is the only place a
parameter is written down.

CURVE params are edited with Blender's curve widget, which needs a CurveMapping owner: each curve
lives in a ShaderNodeFloatCurve node of one hidden helper node group (CURVE_GROUP, fake user so it is
saved).  The sub-group stores the node's name in '<param>_node'; an entry whose node does not exist
yet (added from Python) reads the declared default.  set_curve()/get_curve() are the Python API.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

from ..effects import builtin, scripted  # noqa: F401  (register the built-in and SCRIPTED types on import)
from ..effects.api import RELATIVE_TO, effect_types, get_effect
from ..effects.passes import list_passes

CURVE_GROUP = ".MotionEffects Curves"

# Stable enum numbers for the built-in types: saved files store the number, so these never change.
_BUILTIN_ORDER = ("INSTANT", "MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT", "SCRIPTED")


def group_attr(type_id: str) -> str:
    """Attribute name of a type's parameter sub-group on an effect entry ('SPEED_LINES' -> 'speed_lines')."""
    return re.sub(r"[^a-z0-9_]", "_", type_id.lower())


def pass_attr(layer: str) -> str:
    """View-layer toggle name of a pass ('Speed Lines' -> 'use_pass_speed_lines')."""
    s = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", layer)
    return "use_pass_" + re.sub(r"[^a-z0-9]+", "_", s.lower()).strip("_")


def type_items():
    items = []
    numbers = {tid: i for i, tid in enumerate(_BUILTIN_ORDER)}
    nxt = 100
    for decl in effect_types():
        n = numbers.get(decl.type_id)
        if n is None:
            n, nxt = nxt, nxt + 1
        items.append((decl.type_id, decl.label, decl.doc, n))
    return items


# -- generated parameter groups --------------------------------------------------------------------

_SUBTYPE = {"PIXELS": "PIXEL", "FACTOR": "FACTOR", "ANGLE": "ANGLE", "LENGTH": "DISTANCE"}
_UNIT = {"ANGLE": "ROTATION", "LENGTH": "LENGTH"}


def _bounds(p, kw, conv):
    if p.min is not None:
        kw["min"] = conv(p.min)
    if p.max is not None:
        kw["max"] = conv(p.max)


def param_property(p):
    """The bpy property for one declared Param (CURVE gives the node-name string; see module doc)."""
    label = p.label or p.name.replace("_", " ").title()
    kw = dict(name=label, description=p.doc)
    k = p.kind
    if k == "FLOAT":
        _bounds(p, kw, float)
        kw["subtype"] = _SUBTYPE.get(p.unit, "NONE")
        if p.unit in _UNIT:
            kw["unit"] = _UNIT[p.unit]
        return FloatProperty(default=float(p.default), **kw)
    if k == "INT":
        _bounds(p, kw, int)
        return IntProperty(default=int(p.default), **kw)
    if k == "BOOL":
        return BoolProperty(default=bool(p.default), **kw)
    if k == "ENUM":
        items = [(it[0], it[1] if len(it) > 1 else it[0], it[2] if len(it) > 2 else "", i)
                 for i, it in enumerate(p.items)]
        return EnumProperty(items=items, default=p.default, **kw)
    if k in ("COLOR", "VECTOR"):
        _bounds(p, kw, float)
        return FloatVectorProperty(size=3, default=tuple(float(x) for x in p.default),
                                   subtype="COLOR" if k == "COLOR" else "XYZ", **kw)
    if k == "INT_LIST":
        kw["description"] = p.doc + " (comma-separated integers)"
        return StringProperty(default=", ".join(str(int(x)) for x in (p.default or ())), **kw)
    if k == "STRING":
        return StringProperty(default=str(p.default or ""), **kw)
    if k == "IMAGE":
        return PointerProperty(type=bpy.types.Image, **kw)
    if k == "CURVE":
        return StringProperty(name=label + " Curve Node", description="Name of the helper node holding "
                              "this curve in the hidden '" + CURVE_GROUP + "' node group", default="",
                              options={"HIDDEN"})
    raise ValueError(f"effect parameter '{p.name}': unknown kind {k!r}")


def param_attr(p) -> str:
    return p.name + "_node" if p.kind == "CURVE" else p.name


def make_param_group(decl):
    annotations = {param_attr(p): param_property(p) for p in decl.params}
    cls = type("MOTIONEFFECTS_PG_params_" + group_attr(decl.type_id), (bpy.types.PropertyGroup,),
               {"__annotations__": annotations, "type_id": decl.type_id})
    return cls


# -- CURVE params: helper nodes ---------------------------------------------------------------------

def _curve_group(create: bool):
    ng = bpy.data.node_groups.get(CURVE_GROUP)
    if ng is None and create:
        ng = bpy.data.node_groups.new(CURVE_GROUP, "ShaderNodeTree")
        ng.use_fake_user = True
    return ng


def curve_node(entry, type_id: str, name: str, create: bool = False):
    """The ShaderNodeFloatCurve holding an entry's CURVE param, or None when it has none yet.
    create=True makes it (initialised to the declared default); not allowed while drawing UI."""
    group = getattr(entry, group_attr(type_id))
    ng = _curve_group(create)
    node_name = getattr(group, name + "_node")
    node = ng.nodes.get(node_name) if (ng is not None and node_name) else None
    if node is None and create:
        node = ng.nodes.new("ShaderNodeFloatCurve")
        setattr(group, name + "_node", node.name)
        _write_points(node.mapping, get_effect(type_id).param(name).default)
    return node


def _write_points(mapping, points):
    pts = [(float(x), float(y)) for x, y in points]
    curve = mapping.curves[0]
    # A CurveMap keeps at least two points: move the first ones, then add or remove the rest.
    while len(curve.points) > max(2, len(pts)):
        curve.points.remove(curve.points[-1])
    if len(pts) == 1:
        pts = [pts[0], (pts[0][0] + 1.0, pts[0][1])]
    xs = [x for x, _ in pts]
    ys = [y for _, y in pts]
    mapping.use_clip = False
    # the widget shows at least the declared domain x in [0, 1] (effects/curves.py)
    mapping.clip_min_x, mapping.clip_max_x = min(0.0, min(xs)), max(1.0, max(xs))
    mapping.clip_min_y, mapping.clip_max_y = min(0.0, min(ys)), max(1.0, max(ys))
    for i, (x, y) in enumerate(pts):
        if i < len(curve.points):
            curve.points[i].location = (x, y)
        else:
            curve.points.new(x, y)
    for pt in curve.points:
        # VECTOR handles: the curve is the piecewise-linear polyline through the control points,
        # exactly what a CURVE param's list of points means.
        pt.handle_type = "VECTOR"
    mapping.update()


def set_curve(entry, type_id: str, name: str, points) -> None:
    """Set an entry's CURVE param to the polyline through points [(x, y), ...] (x sorted)."""
    p = get_effect(type_id).param(name)
    pts = p.validate(type_id, points)
    _write_points(curve_node(entry, type_id, name, create=True).mapping, pts)


def remove_entry_curves(entry) -> None:
    """Delete the helper nodes of an entry's CURVE params (when the entry is removed)."""
    ng = _curve_group(False)
    if ng is None:
        return
    for decl in effect_types():
        group = getattr(entry, group_attr(decl.type_id))
        for p in decl.params:
            if p.kind == "CURVE":
                node = ng.nodes.get(getattr(group, p.name + "_node"))
                if node is not None:
                    ng.nodes.remove(node)
                setattr(group, p.name + "_node", "")


# Curves with smooth (auto/bezier) handles are exported as this many samples: the piecewise-linear
# interpolant of a C1 cubic with n samples is within O(1/n^2) of it, < 1e-4 of the y-range here.
CURVE_EXPORT_SAMPLES = 129


def get_curve(entry, type_id: str, name: str) -> tuple:
    """The CURVE param as control points ((x, y), ...): the polyline when every handle is VECTOR,
    otherwise the widget's curve sampled at CURVE_EXPORT_SAMPLES points; the default if no node."""
    node = curve_node(entry, type_id, name)
    if node is None:
        return tuple(tuple(map(float, xy)) for xy in get_effect(type_id).param(name).default)
    mapping = node.mapping
    curve = mapping.curves[0]
    pts = sorted((float(pt.location[0]), float(pt.location[1])) for pt in curve.points)
    if all(pt.handle_type == "VECTOR" for pt in curve.points):
        return tuple(pts)
    mapping.initialize()
    x0, x1 = pts[0][0], pts[-1][0]
    xs = [x0 + (x1 - x0) * i / (CURVE_EXPORT_SAMPLES - 1) for i in range(CURVE_EXPORT_SAMPLES)]
    return tuple((x, float(mapping.evaluate(curve, x))) for x in xs)


def entry_params(entry) -> dict:
    """The entry's declared params of its type as plain Python values (not yet validated)."""
    decl = get_effect(entry.type)
    group = getattr(entry, group_attr(decl.type_id))
    out = {}
    for p in decl.params:
        if p.kind == "CURVE":
            out[p.name] = get_curve(entry, decl.type_id, p.name)
        elif p.kind in ("COLOR", "VECTOR"):
            out[p.name] = tuple(getattr(group, p.name))
        elif p.kind == "INT_LIST":
            out[p.name] = parse_int_list(getattr(group, p.name), decl.type_id, p.name)
        elif p.kind == "IMAGE":
            img = getattr(group, p.name)
            out[p.name] = image_file(img) if img is not None else ""
        else:
            out[p.name] = getattr(group, p.name)
    return out


def image_file(img) -> str:
    """A file OpenImageIO can read for a Blender image (IMAGE params, image textures): its own file,
    or for a packed image its packed bytes written once to Blender's temp directory (same bytes,
    same extension)."""
    if img.packed_file is not None:
        ext = os.path.splitext(img.filepath)[1] or "." + img.file_format.lower().replace("open_exr", "exr")
        data = bytes(img.packed_file.data)
        path = os.path.join(bpy.app.tempdir or tempfile.gettempdir(),
                            f"motion_effects_{hashlib.sha1(data).hexdigest()[:16]}{ext}")
        if not os.path.exists(path):
            with open(path, "wb") as f:
                f.write(data)
        return path
    if img.source not in ("FILE", "SEQUENCE", "TILED"):
        raise ValueError(f"image '{img.name}' is {img.source.lower()} and has no file; save or pack it "
                         "(Image > Save / Pack) so Motion Effects can read it")
    return bpy.path.abspath(img.filepath, library=img.library)


def parse_int_list(text: str, type_id: str, name: str) -> tuple:
    parts = [s for s in re.split(r"[,\s]+", text.strip()) if s]
    try:
        return tuple(int(s) for s in parts)
    except ValueError:
        raise ValueError(f"effect '{type_id}', parameter '{name}': '{text}' is not a comma-separated "
                         "list of integers (e.g. '0, 4, 17')") from None


# -- namespaces ---------------------------------------------------------------------------------------

class MotionEffectsSceneSettings(bpy.types.PropertyGroup):
    pixel_samples: IntProperty(
        name="Pixel Samples", default=4, min=1, max=1024,
        description="Pixel samples per pixel, stratified jitter inside the pixel: 1 = the pixel centre only "
                    "(fastest, stair-stepped edges), 4 = anti-aliased edges (the default). Time and memory grow "
                    "with it: the demo at 960x540 took 3.2 times as long and 2.6 times the peak memory with 4 "
                    "(Blackman-Harris) as with 1 (Box) (bench/bench_defaults.py). The viewport shows 1 "
                    "sample first and this many last")
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of the pixel-sample jitter")
    trace_spacing: FloatProperty(
        name="Trace Spacing", default=0.1, min=1e-4, max=10.0, precision=3,
        description="Trace sampling distance dt (frames): time step of the fragment grid (paper §4.3)")
    tao_sampling: EnumProperty(
        name="TAO Sampling", default="UNIFORM",
        items=[("UNIFORM", "Uniform", "Evenly spaced sample times over each object's effect windows", 0),
               ("ADAPTIVE", "Adaptive", "Drop samples where the motion is nearly linear and refine where "
                "it bends (paper §4.1)", 1)],
        description="How the object's sample times (the TAO's time samples) are placed")
    tao_samples_per_frame: IntProperty(
        name="Samples per Frame", default=4, min=1, max=256,
        description="Uniform sampling: TAO samples per frame (also the candidate density for adaptive); "
                    "times lie on a grid aligned to whole frames so consecutive frames share samples")
    tao_coarsen_angle: FloatProperty(
        name="Coarsen Angle", default=0.0174533, min=0.0, max=3.14159, subtype="ANGLE",
        description="Adaptive: drop a sample whose motion direction turns by less than this")
    tao_refine_angle: FloatProperty(
        name="Refine Angle", default=0.174533, min=0.0, max=3.14159, subtype="ANGLE",
        description="Adaptive: insert midpoints where the motion direction turns by more than this")
    tao_max_samples: IntProperty(
        name="Max Samples", default=512, min=2, max=100000,
        description="Adaptive: upper bound on the TAO samples of one object")
    filter_type: EnumProperty(
        name="Pixel Filter", default="BLACKMAN_HARRIS",
        items=[("BOX", "Box", "Each pixel averages its own samples: the sharpest image, but an edge shows "
                "one step per sample (with 1 pixel sample, plain stair steps)", 0),
               ("BLACKMAN_HARRIS", "Blackman-Harris", "Each sample counts for the pixels within half the "
                "Filter Width, weighted (Cycles' default): smoother edges than Box at the same samples, a "
                "little softer; one extra pass over the samples (the demo: 122 s against 110 s with Box "
                "at 4 pixel samples, within the machine's noise)", 1)],
        description="How pixel samples become pixels")
    filter_width: FloatProperty(name="Filter Width", default=1.5, min=0.01, max=10.0, subtype="PIXEL",
                                description="Blackman-Harris: the filter's full width in pixels (1.5 = "
                                            "Cycles' default; wider is softer, narrower sharper but more "
                                            "aliased). Box ignores it")
    emission_only: BoolProperty(
        name="Emission Only", default=False,
        description="Ignore lights: every surface shows only its emission (colour times strength), "
                    "exactly as an Emission shader in Cycles (for comparisons with Cycles)")
    memory_budget: IntProperty(
        name="Memory Budget", default=768, min=64, max=1 << 20, subtype="NONE",
        description="MiB the renderer's own arrays may use for one frame (segments, fragments, "
                    "compositing, the output layers); default 768. The image is rendered in bands of "
                    "pixel rows that fit, from the trace to the pixel filter, and is the same whatever "
                    "the budget. Peak memory of the process is this plus Blender's own")
    shadows: BoolProperty(
        name="Shadows", default=True,
        description="Lights are shadowed by the scene as it was at each shaded point's time (occlusion "
                    "rays; soft for lights with a size). Costs rays per shaded fragment and light: one "
                    "for a light of size 0, up to Shadow Samples for one with a size; off renders "
                    "every light unshadowed")
    shadow_samples: IntProperty(
        name="Shadow Samples", default=16, min=1, max=256,
        description="Occlusion rays per pixel sample for each light with a size (sun angle, point or "
                    "spot radius, area size); the moments of a blur or trail in one pixel sample share "
                    "them. More gives smoother soft shadows at proportional cost. The viewport's preview "
                    "steps (all but its last) and F12's first preview use 1 (hard shadows), the first "
                    "viewport step none")
    layer_holdout: BoolProperty(
        name="Hold Out Effect Layers", default=False,
        description="Effect layers are hidden by whatever is in front of them in the combined image; "
                    "off: each effect layer shows its effect alone")

    @classmethod
    def register(cls):
        bpy.types.Scene.motion_effects = PointerProperty(type=cls, name="Motion Effects")

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.motion_effects


class MotionEffectsEntry(bpy.types.PropertyGroup):
    """One effect on an object; the generated per-type sub-groups are added in register()."""
    type: EnumProperty(name="Effect", items=type_items(), description="The effect program")
    enabled: BoolProperty(name="Enabled", default=True, description="Use this effect when rendering")
    window_past: FloatProperty(name="Past", default=0.0, min=0.0, soft_max=240.0,
                               description="Frames before the current frame this effect sees (at least 0: "
                                           "a negative value typed or set from Python is stored as 0). "
                                           "Past and Future both 0 is the current instant")
    window_future: FloatProperty(name="Future", default=0.0, min=0.0, soft_max=240.0,
                                 description="Frames after the current frame this effect sees (at least 0: "
                                             "a negative value typed or set from Python is stored as 0). "
                                             "Past and Future both 0 is the current instant")
    relative_to: EnumProperty(
        name="Motion Relative to", items=[(i, n, d, k) for k, (i, n, d) in enumerate(RELATIVE_TO)],
        default="AUTO",
        description="The frame of reference of the motion this effect sees. Camera: as a camera's shutter "
                    "records it (a camera moving during the window blurs a still object and keeps an object it "
                    "carries sharp), so it is the default for Motion Blur. World: where the object was in the "
                    "world, seen from the current camera (the paper's trails, which should stay put when the "
                    "camera pans), so it is the default for the other effects")


class MotionEffectsObjectSettings(bpy.types.PropertyGroup):
    effects: CollectionProperty(type=MotionEffectsEntry, name="Effects")
    active_index: IntProperty(name="Active Effect", default=0, min=0)

    @classmethod
    def register(cls):
        bpy.types.Object.motion_effects = PointerProperty(type=cls, name="Motion Effects")

    @classmethod
    def unregister(cls):
        del bpy.types.Object.motion_effects


def _requery_passes(self, context):
    # the compositor's Render Layers node lists the engine's passes: ask the engine again
    vl = context.view_layer if context is not None else None
    if vl is not None:
        vl.update_render_passes()


def make_view_layer_settings():
    annotations = {}
    for spec in list_passes():
        if spec.name == "Combined":
            continue
        annotations[pass_attr(spec.name)] = BoolProperty(
            name=spec.name, default=spec.name != "Depth", update=_requery_passes,
            description=f"Write the '{spec.name}' render pass")

    def register(cls):
        bpy.types.ViewLayer.motion_effects = PointerProperty(type=cls, name="Motion Effects")

    def unregister(cls):
        del bpy.types.ViewLayer.motion_effects

    return type("MotionEffectsViewLayerSettings", (bpy.types.PropertyGroup,),
                {"__annotations__": annotations, "register": classmethod(register),
                 "unregister": classmethod(unregister)})


_registered = []


def register():
    param_groups = [make_param_group(d) for d in effect_types()]
    for cls in param_groups:
        bpy.utils.register_class(cls)
        _registered.append(cls)
    # The entry's annotations are completed here because the param groups are generated: the type
    # enum and one PointerProperty per effect type, named by group_attr().
    MotionEffectsEntry.__annotations__["type"] = EnumProperty(
        name="Effect", items=type_items(), description="The effect program")
    for cls in param_groups:
        MotionEffectsEntry.__annotations__[group_attr(cls.type_id)] = PointerProperty(type=cls)
    for cls in (MotionEffectsEntry, MotionEffectsObjectSettings, MotionEffectsSceneSettings,
                make_view_layer_settings()):
        bpy.utils.register_class(cls)
        _registered.append(cls)


def unregister():
    while _registered:
        cls = _registered.pop()
        bpy.utils.unregister_class(cls)
    for key in [k for k in MotionEffectsEntry.__annotations__
                if k not in ("type", "enabled", "window_past", "window_future", "relative_to")]:
        del MotionEffectsEntry.__annotations__[key]
