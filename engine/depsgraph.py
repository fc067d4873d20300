"""Read the Blender scene into a SceneSnapshot (DESIGN.md §1, §7).

One frame_set(frame, subframe) per sample time for ALL objects together, on the union of the times
their effects need; evaluated meshes (after modifiers, armatures, shape keys) are read with
foreach_get into preallocated arrays.  Rigid objects (no modifiers, no shape keys: the evaluated
local mesh cannot change) are read once and sampled by matrix only; objects without effects and
static objects are read once, at the current frame.  The frame and subframe are restored afterwards,
also on error and on cancel.

Per-object problems (vertex or face count changing over the window, no faces, NaN positions) are
collected as warnings naming the object; that object falls back to an instant render at the current
frame and the render goes on.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import bpy
import importlib
import importlib.util
import math

import numpy as np

from ..effects import limits
from ..effects.api import EffectParamError, get_effect
from ..effects.seeds import REST_ATTRIBUTE
from ..effects.windows import required_windows
from ..effects.scene import (EffectInstance, Light, Material, ObjectSnapshot, RenderSettings,
                             SceneSnapshot)
from ..tao.camera import Camera, ortho_frame, perspective_frame
from ..tao.motion import MotionData, MotionDataError, normals_to_world
from ..ui import properties as props
from . import sampling
from .sampling import ReadCancelled, SampleCache, restored_frame

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META", "CURVES"}
# A vertex group of this name gives the object's own speed-line seeds (ObjectSnapshot.seed_vertices):
# used by Speed Lines with Seeds = Vertices and an empty Seed Vertices list.
SEED_GROUP = "Speed Line Seeds"


class SceneReadError(ValueError):
    """The scene cannot be rendered (no camera, unsupported camera type, a bad effect parameter);
    the message says what to change."""


@dataclass
class Sample:
    """One object evaluated at one time: world matrix, and (for deforming objects) local vertex
    positions and normals; counts for the topology check."""
    matrix: np.ndarray
    local: Optional[np.ndarray]
    normals: Optional[np.ndarray]
    n_vertices: int
    n_faces: int


@dataclass
class Topology:
    """Read once at the current frame: triangles, per-corner UVs, and whether normals are smooth."""
    faces: np.ndarray
    uvs: Optional[np.ndarray]
    smooth: bool
    n_vertices: int
    rest: Optional[np.ndarray] = None   # (V, 3) undeformed local positions (seed reference)


# -- mesh reading ---------------------------------------------------------------------------------

def _matrix(ob) -> np.ndarray:
    return np.array(ob.matrix_world, dtype=np.float64).reshape(4, 4)


def _read_geometry(ob_eval, topology: bool, normals: bool):
    """Evaluated local mesh of ob_eval: (Sample fields, Topology or None).  foreach_get fills float32
    buffers of Blender's own type (a mismatched dtype falls back to a per-item copy); positions are
    widened to float64 before any transform."""
    mesh = ob_eval.to_mesh()
    try:
        if mesh is None:
            return None, None
        nv = len(mesh.vertices)
        co = np.empty(nv * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        local = co.reshape(nv, 3).astype(np.float64)
        mesh.calc_loop_triangles()
        nf = len(mesh.loop_triangles)
        nrm = None
        topo = None
        smooth = False
        if normals or topology:
            sm = np.zeros(len(mesh.polygons), dtype=bool)
            mesh.polygons.foreach_get("use_smooth", sm)
            smooth = bool(sm.any())
        if normals and smooth:
            vn = np.empty(nv * 3, dtype=np.float32)
            mesh.vertex_normals.foreach_get("vector", vn)
            nrm = vn.reshape(nv, 3).astype(np.float64)
        if topology:
            tri = np.empty(nf * 3, dtype=np.int32)
            mesh.loop_triangles.foreach_get("vertices", tri)
            uvs = None
            layer = next((u for u in mesh.uv_layers if u.active_render), None) or mesh.uv_layers.active
            if layer is not None and nf:
                loops = np.empty(nf * 3, dtype=np.int32)
                mesh.loop_triangles.foreach_get("loops", loops)
                uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
                layer.uv.foreach_get("vector", uv)
                uvs = uv.reshape(-1, 2)[loops].reshape(nf, 3, 2).astype(np.float64)
            topo = Topology(tri.reshape(nf, 3), uvs, smooth, nv, _read_rest(ob_eval, mesh, nv))
        return Sample(_matrix(ob_eval), local, nrm, nv, nf), topo
    finally:
        ob_eval.to_mesh_clear()


def _read_rest(ob_eval, mesh, nv):
    """The undeformed positions speed-line seeds are placed on (effects.seeds.REST_ATTRIBUTE), so the
    seeds stay on the same surface points from frame to frame: Blender's own 'rest_position'
    attribute (Object > Add Rest Position) when the evaluated mesh has it, else the original mesh's
    vertices when the modifiers kept the vertex count; None otherwise (seeds use the first sample)."""
    attr = mesh.attributes.get("rest_position")
    if attr is not None and attr.domain == "POINT" and attr.data_type == "FLOAT_VECTOR":
        buf = np.empty(nv * 3, dtype=np.float32)
        attr.data.foreach_get("vector", buf)
        return buf.reshape(nv, 3).astype(np.float64)
    orig = ob_eval.original.data if ob_eval.type == "MESH" else None
    if orig is not None and len(orig.vertices) == nv:
        buf = np.empty(nv * 3, dtype=np.float32)
        orig.vertices.foreach_get("co", buf)
        return buf.reshape(nv, 3).astype(np.float64)
    return None


def read_seed_group(ob, n_vertices: int):
    """(k,) int64 indices of the vertices in the SEED_GROUP vertex group (weight > 0), or None.
    Indices are the original mesh's, valid only while the modifiers keep the vertex count."""
    vg = ob.vertex_groups.get(SEED_GROUP) if ob.type == "MESH" else None
    if vg is None or len(ob.data.vertices) != n_vertices:
        return None
    gi = vg.index
    idx = [v.index for v in ob.data.vertices if any(g.group == gi and g.weight > 0.0 for g in v.groups)]
    return np.array(idx, dtype=np.int64) if idx else None


def _is_rigid_candidate(ob) -> bool:
    """True when the evaluated local mesh cannot change over time: a mesh without modifiers or
    shape keys (armature deformation is a modifier).  Everything else is read per sample."""
    if ob.type != "MESH":
        return False
    if any(m.show_render for m in ob.modifiers):
        return False
    if ob.data.shape_keys is not None:
        return False
    return True


def _to_world(local, matrix):
    return local @ matrix[:3, :3].T + matrix[:3, 3]


# -- materials, lights, camera, world -------------------------------------------------------------

def _socket_value(node, name, default):
    s = node.inputs.get(name)
    if s is None:
        return default
    v = s.default_value
    try:
        return tuple(float(x) for x in v)
    except TypeError:
        return float(v)


def _linked_image_path(socket):
    if socket is None or not socket.is_linked:
        return None
    node = socket.links[0].from_node
    if node.bl_idname == "ShaderNodeTexImage" and node.image is not None:
        return image_path(node.image)
    return None


def image_path(img):
    """A file OpenImageIO can read for a Blender image (ui.properties.image_file: packed images are
    written to the temp directory)."""
    try:
        return props.image_file(img) or None
    except ValueError as e:
        raise SceneReadError(str(e)) from None


def read_material(ob, emission_only: bool) -> Material:
    """Principled BSDF base color / emission as values, or a linked Image Texture's file path."""
    mat = ob.active_material
    if mat is None and len(ob.material_slots):
        mat = ob.material_slots[0].material
    if mat is None:
        return Material(emission_only=emission_only)
    if mat.node_tree is None:   # (Material.use_nodes is deprecated in 5.0: node trees are always used)
        return Material(base_color=tuple(mat.diffuse_color[:3]), roughness=float(mat.roughness),
                        specular=float(mat.specular_intensity), emission_only=emission_only)
    nodes = mat.node_tree.nodes
    out = next((n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output), None)
    out = out or next((n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial"), None)
    surf = out.inputs["Surface"] if out is not None else None
    shader = surf.links[0].from_node if (surf is not None and surf.is_linked) else None
    if shader is not None and shader.bl_idname == "ShaderNodeBsdfPrincipled":
        base = _socket_value(shader, "Base Color", (0.8, 0.8, 0.8, 1.0))[:3]
        return Material(
            base_color=base,
            base_color_texture=_linked_image_path(shader.inputs.get("Base Color")),
            emission=_socket_value(shader, "Emission Color", (0.0, 0.0, 0.0, 1.0))[:3],
            emission_strength=_socket_value(shader, "Emission Strength", 0.0),
            roughness=_socket_value(shader, "Roughness", 0.5),
            specular=_socket_value(shader, "Specular IOR Level", 0.5),
            emission_only=emission_only)
    if shader is not None and shader.bl_idname == "ShaderNodeEmission":
        color = _socket_value(shader, "Color", (1.0, 1.0, 1.0, 1.0))[:3]
        return Material(base_color=(0.0, 0.0, 0.0), emission=color,
                        emission_strength=_socket_value(shader, "Strength", 1.0), emission_only=emission_only)
    if shader is not None and shader.bl_idname == "ShaderNodeBsdfDiffuse":
        return Material(base_color=_socket_value(shader, "Color", (0.8, 0.8, 0.8, 1.0))[:3],
                        base_color_texture=_linked_image_path(shader.inputs.get("Color")),
                        emission_only=emission_only)
    return Material(base_color=tuple(mat.diffuse_color[:3]), emission_only=emission_only)


def read_light(ob) -> Optional[Light]:
    la = ob.data
    m = _matrix(ob)
    direction = -m[:3, 2]
    n = np.linalg.norm(direction)
    direction = direction / n if n > 0 else np.array([0.0, 0.0, -1.0])
    common = dict(position=tuple(m[:3, 3]), direction=tuple(direction), color=tuple(la.color),
                  energy=float(la.energy))
    if la.type == "POINT":
        return Light("POINT", radius=float(la.shadow_soft_size), **common)
    if la.type == "SUN":
        return Light("SUN", **common)
    if la.type == "SPOT":
        return Light("SPOT", radius=float(la.shadow_soft_size), spot_size=float(la.spot_size),
                     spot_blend=float(la.spot_blend), **common)
    if la.type == "AREA":
        return Light("AREA", size=float(la.size), **common)
    return None


def render_resolution(scene):
    r = scene.render
    # Blender's own rule (integer percent scaling, rounded down)
    return (r.resolution_x * r.resolution_percentage) // 100, (r.resolution_y * r.resolution_percentage) // 100


def read_camera(cam_ob, scene, samples: int, seed: int) -> Camera:
    if cam_ob is None:
        raise SceneReadError(f"scene '{scene.name}' has no active camera; set Scene > Camera")
    cam = cam_ob.data
    w, h = render_resolution(scene)
    # pixel aspect enters Blender's view plane through the aspect-scaled size, not the pixel count
    aw, ah = w * scene.render.pixel_aspect_x, h * scene.render.pixel_aspect_y
    if cam.type == "PERSP":
        sensor = cam.sensor_height if cam.sensor_fit == "VERTICAL" else cam.sensor_width
        frame = perspective_frame(aw, ah, lens_mm=float(cam.lens), sensor_mm=float(sensor), fit=cam.sensor_fit,
                                   shift=(float(cam.shift_x), float(cam.shift_y)))
        projection = "PERSP"
    elif cam.type == "ORTHO":
        frame = ortho_frame(aw, ah, float(cam.ortho_scale), fit=cam.sensor_fit,
                            shift=(float(cam.shift_x), float(cam.shift_y)))
        projection = "ORTHO"
    else:
        raise SceneReadError(f"camera '{cam_ob.name}' is {cam.type}; Motion Effects renders perspective "
                             "and orthographic cameras: set Camera > Lens > Type to one of them")
    return Camera(matrix_world=_matrix(cam_ob), width=w, height=h, frame=frame, projection=projection,
                  clip_start=float(cam.clip_start), clip_end=float(cam.clip_end), samples=samples, seed=seed)


def read_world_color(scene):
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        bg = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground"), None)
        if bg is not None:
            c = bg.inputs["Color"].default_value
            s = float(bg.inputs["Strength"].default_value)
            return (c[0] * s, c[1] * s, c[2] * s)
    return tuple(float(x) for x in world.color)


# -- effects ----------------------------------------------------------------------------------------

def read_effects(ob) -> list:
    """The object's effect entries as EffectInstances with validated params (errors name the object)."""
    out = []
    for i, entry in enumerate(ob.motion_effects.effects):
        try:
            decl = get_effect(entry.type)
            params = decl.resolve(props.entry_params(entry))
        except (KeyError, ValueError, EffectParamError) as e:
            raise SceneReadError(f"object '{ob.name}', effect {i + 1} ('{entry.name or entry.type}'): {e}") from None
        out.append(EffectInstance(type_id=entry.type, window_past=float(entry.window_past),
                                  window_future=float(entry.window_future), params=params,
                                  enabled=bool(entry.enabled), name=entry.name or decl.label))
    return out


def _effects_of(ob, warnings) -> list:
    """The object's effects: from its node tree or scripted entries (engine/nodes.py, the node
    editor's reader) when it has them, else from its effect list."""
    if _nodes_reader() is not None:
        effects = _nodes_reader().effects_from_object(ob, lambda _types, msg: warnings.append(msg))
        if effects is not None:
            return effects
    return read_effects(ob)


_NODES = []


def _nodes_reader():
    """engine/nodes.py when it exists (it belongs to the node editor and may land after this file)."""
    if not _NODES:
        spec = importlib.util.find_spec(f"{__package__}.nodes")
        _NODES.append(importlib.import_module(".nodes", __package__) if spec is not None else None)
    return _NODES[0]


def effect_windows(effects, frame: float, dt: float, obj_name: str = ""):
    """Absolute (lo, hi) time ranges the enabled effects need (Time Shift widens the ranges of the
    effects after it by its max_shift; INSTANT needs its instant padded by dt)."""
    try:
        return [tuple(map(float, w)) for w in required_windows(effects, frame, dt=dt)]
    except (KeyError, ValueError, EffectParamError) as e:
        raise SceneReadError(f"object '{obj_name}': {e}") from None


# -- the reader -------------------------------------------------------------------------------------

class _Obj:
    """Per-object bookkeeping while reading."""

    def __init__(self, ob, effects):
        self.ob = ob                 # original object (stable across frame_set)
        self.name = ob.name
        self.effects = effects
        self.windows = []            # absolute (lo, hi) ranges the enabled effects need
        self.times = None            # sample times (None: instant at the current frame)
        self.rigid = _is_rigid_candidate(ob)
        self.topology = None
        self.warning = None


def _instances(depsgraph, frame, emission_only, warnings):
    """Original objects to render (geometry objects of the depsgraph, and lights), and the instances
    (collection instances, particles, geometry-node instances) as instant ObjectSnapshots.  Instance
    data is only valid while the iterator is on it, so instances are read inside the loop."""
    geo, lights, instance_snaps = [], [], []
    seen = set()
    meshes, warned = {}, set()
    for k, inst in enumerate(depsgraph.object_instances):
        if inst.is_instance:
            if inst.object.type in GEOMETRY_TYPES:
                snap = _read_instance(inst, k, meshes, warned, frame, emission_only, warnings)
                if snap is not None:
                    instance_snaps.append(snap)
            continue
        ob = inst.object.original
        if ob.name in seen:
            continue
        seen.add(ob.name)
        if ob.type == "LIGHT":
            lights.append(ob)
        elif ob.type in GEOMETRY_TYPES and getattr(ob, "visible_camera", True):
            geo.append(ob)
    return geo, lights, instance_snaps


def _read_instance(inst, k, meshes, warned, frame, emission_only, warnings):
    """An instance renders instantly at the current frame: its effects are not sampled over time."""
    ob = inst.object.original
    parent = inst.parent.name if inst.parent else ""
    key = (ob.name, inst.object.data.name if inst.object.data else "")
    if key not in meshes:
        s, topo = _read_geometry(inst.object, topology=True, normals=True)
        meshes[key] = (s, topo) if (s is not None and topo is not None and topo.faces.shape[0]) else None
    if meshes[key] is None:
        return None
    if any(e.enabled for e in ob.motion_effects.effects) and ob.name not in warned:
        warned.add(ob.name)
        warnings.append(f"object '{ob.name}' is instanced by '{parent}': instances render without effects; "
                        "make it a real object to give it effects")
    s, topo = meshes[key]
    matrix = np.array(inst.matrix_world, dtype=np.float64).reshape(4, 4)
    pos = _to_world(s.local, matrix)
    if not np.all(np.isfinite(pos)):
        return None
    normals = normals_to_world(s.normals, matrix)[None] if (topo.smooth and s.normals is not None) else None
    md = MotionData(f"{parent}/{ob.name}.{k}", topo.faces, np.array([frame]), pos[None], uvs=topo.uvs,
                    normals=normals)
    return ObjectSnapshot(md.name, md, read_material(ob, emission_only), [], None)


def read_scene(depsgraph, frame_set: Callable, *, camera_override=None, cache: Optional[SampleCache] = None,
               should_cancel: Optional[Callable] = None, progress: Optional[Callable] = None):
    """Read the scene of depsgraph (evaluated at its current frame) into a SceneSnapshot.

    frame_set(frame:int, subframe:float) moves the depsgraph to another time (RenderEngine.frame_set
    in a render, Scene.frame_set otherwise).  Returns (snapshot, warnings, stats); stats has
    'frame_sets', 'times' (sorted union of evaluated times), 'cache_hits'.
    """
    scene = depsgraph.scene
    st = scene.motion_effects
    cache = cache if cache is not None else SampleCache()
    frame = float(scene.frame_current) + float(scene.frame_subframe)
    warnings = []
    stats = {"frame_sets": 0, "times": [], "cache_hits": 0, "objects": {}}

    # Everything at the current frame first, while the depsgraph is still there.
    cam_ob = camera_override or scene.camera
    camera = read_camera(cam_ob.evaluated_get(depsgraph) if cam_ob else None, scene,
                         st.pixel_samples, st.seed)
    geo, light_obs, instance_snaps = _instances(depsgraph, frame, st.emission_only, warnings)
    lights = [lt for lt in (read_light(o.evaluated_get(depsgraph)) for o in light_obs) if lt is not None]
    objs = []
    budget = int(st.memory_budget) << 20
    for ob in geo:
        if should_cancel is not None and should_cancel():   # one object's mesh between polls
            raise ReadCancelled()
        o = _Obj(ob, _effects_of(ob, warnings))
        s, topo = _read_geometry(ob.evaluated_get(depsgraph), topology=True, normals=True)
        if s is None or topo is None or topo.faces.shape[0] == 0:
            warnings.append(f"object '{ob.name}': has no faces at frame {frame:g}; it is not rendered")
            continue
        try:
            # windows and TAO cost bounded before any time is made or evaluated (effects/limits.py)
            limits.check_windows(ob.name, o.effects)
            o.windows = effect_windows(o.effects, frame, float(st.trace_spacing), ob.name)
            adaptive = st.tao_sampling == "ADAPTIVE"
            limits.check_tao_samples(ob.name, o.effects, o.windows, topo.n_vertices, budget,
                                     per_frame=st.tao_samples_per_frame,
                                     max_samples=int(st.tao_max_samples) if adaptive else None)
        except limits.LimitError as e:
            warnings.append(f"{e}; rendering it without effects at frame {frame:g}")
            o.effects, o.windows = [], []
        if o.windows and st.tao_sampling == "UNIFORM":
            o.times = sampling.grid_times(o.windows, st.tao_samples_per_frame)
        o.topology = topo
        cache.put(scene.name, o.name, frame, s)
        objs.append(o)

    ev = _Evaluator(depsgraph, scene, frame_set, cache, should_cancel)
    with restored_frame(scene, frame_set) as guard:
        ev.guard = guard
        # Uniform objects: the union of their sample times, one frame_set per time for all of them.
        uniform = [o for o in objs if o.times is not None and o.times.size > 1]
        ev.ensure_times({t for o in uniform for t in o.times}, uniform, progress)
        if st.tao_sampling == "ADAPTIVE":
            _adaptive(ev, [o for o in objs if o.windows], st)
    stats["frame_sets"] = ev.frame_sets + guard.get("calls", 0)
    stats["cache_hits"] = ev.hits
    cache.frame_sets += stats["frame_sets"]
    stats["times"] = sorted(ev.evaluated)

    snap_objects = []
    t_min = frame
    for o in objs:
        if o.times is not None:
            t_min = min(t_min, float(o.times[0]))
        snap, warn, kind = _assemble(o, scene.name, cache, frame, st.emission_only)
        stats["objects"][o.name] = kind
        if warn:
            warnings.append(warn)
        if snap is not None:
            snap_objects.append(snap)
    cache.evict_before(scene.name, t_min)
    snap_objects.extend(instance_snaps)

    r = scene.render
    settings = RenderSettings(frame=frame, dt=float(st.trace_spacing), filter=st.filter_type,
                              filter_width=float(st.filter_width), world_color=read_world_color(scene),
                              transparent=bool(r.film_transparent), layer_holdout=bool(st.layer_holdout),
                              memory_budget=budget)
    return SceneSnapshot(camera=camera, objects=snap_objects, lights=lights, settings=settings), warnings, stats


class _Evaluator:
    """Moves the depsgraph with frame_set and reads every object that needs the time, once per time."""

    def __init__(self, depsgraph, scene, frame_set, cache, should_cancel):
        self.depsgraph, self.scene, self.frame_set = depsgraph, scene, frame_set
        self.cache, self.should_cancel = cache, should_cancel
        self.frame = float(scene.frame_current) + float(scene.frame_subframe)   # before any frame_set
        self.frame_sets = 0
        self.hits = 0
        self.evaluated = set()
        self.guard = None

    def ensure_times(self, times, objs, progress=None):
        """Make (o, t) cached for every t in times and every o in objs whose windows contain t."""
        name = self.scene.name
        todo = {}
        for t in sorted({sampling.time_key(t) for t in times}):
            missing = [o for o in objs if _covers(o, t) and not self.cache.has(name, o.name, t)]
            self.hits += sum(1 for o in objs if _covers(o, t)) - len(missing)
            if missing:
                todo[t] = missing
        for i, (t, missing) in enumerate(todo.items()):
            if self.should_cancel is not None and self.should_cancel():
                raise ReadCancelled()
            f, sub = sampling.split_frame(t)
            self.frame_set(f, sub)
            self.guard["moved"] = True
            self.frame_sets += 1
            self.evaluated.add(t)
            for o in missing:
                self.cache.put(name, o.name, t, self._read(o))
            if progress is not None:
                progress((i + 1) / len(todo))

    def _read(self, o):
        ob_eval = o.ob.evaluated_get(self.depsgraph)
        if o.rigid:
            return Sample(_matrix(ob_eval), None, None, o.topology.n_vertices, o.topology.faces.shape[0])
        s, _ = _read_geometry(ob_eval, topology=False, normals=o.topology.smooth)
        return s if s is not None else Sample(_matrix(ob_eval), None, None, 0, 0)

    def world_positions(self, o, times):
        """(m, V, 3) world positions of o at times (cached samples; counts must match the topology)."""
        name = self.scene.name
        out = []
        cur = self.cache.get(name, o.name, self.frame)
        for t in times:
            s = self.cache.get(name, o.name, t)
            if s.n_vertices != o.topology.n_vertices:
                raise _TopologyChanged(o, t, s)
            out.append(_to_world(s.local if s.local is not None else cur.local, s.matrix))
        return np.stack(out)


class _TopologyChanged(Exception):
    def __init__(self, o, t, s):
        super().__init__(o.name)
        self.o, self.t, self.s = o, t, s


def _covers(o, t):
    return any(lo - 1e-9 <= t <= hi + 1e-9 for lo, hi in o.windows)


def _adaptive(ev, objs, st):
    """Adaptive TAO times (paper §4.1) per object, from tao.sampling.adaptive_times.  Every time it asks
    for is evaluated once for all adaptive objects whose windows contain it (one frame_set per time)."""
    from ..tao.sampling import adaptive_times

    if not st.tao_coarsen_angle < st.tao_refine_angle:
        raise SceneReadError("Render Properties > Motion Effects > Time Sampling: Coarsen Angle "
                             f"({math.degrees(st.tao_coarsen_angle):.3g} deg) must be smaller than Refine Angle "
                             f"({math.degrees(st.tao_refine_angle):.3g} deg)")
    for o in objs:
        lengths = sum(hi - lo for lo, hi in sampling.merge_windows(o.windows))
        n_cand = int(min(st.tao_max_samples, max(2, round(lengths * st.tao_samples_per_frame) + 1)))

        def positions_at(ts, o=o):
            ev.ensure_times(ts, objs)
            return ev.world_positions(o, ts)

        try:
            o.times = adaptive_times(o.windows, positions_at, n_candidates=n_cand,
                                     coarsen_deg=math.degrees(st.tao_coarsen_angle),
                                     refine_deg=math.degrees(st.tao_refine_angle),
                                     max_samples=int(st.tao_max_samples))
        except _TopologyChanged:
            # _assemble finds the same mismatch and reports it; keep the candidate times it read
            o.times = np.array(sorted(t for t in ev.evaluated if _covers(o, t)))
        o.times = np.unique(np.array([sampling.time_key(t) for t in o.times]))


def _assemble(o: _Obj, scene_name, cache, frame, emission_only):
    """ObjectSnapshot from cached samples; a per-object problem gives a warning and the instant
    fallback (current frame, no effects)."""
    topo = o.topology
    material = read_material(o.ob, emission_only)
    current = cache.get(scene_name, o.name, frame)

    def instant(reason=None):
        normals = None
        if topo.smooth and current.normals is not None:
            normals = normals_to_world(current.normals, current.matrix)[None]
        md = MotionData(o.name, topo.faces, np.array([frame]), _to_world(current.local, current.matrix)[None],
                        uvs=topo.uvs, normals=normals, attributes=_attributes(topo))
        warn = None
        if reason:
            warn = f"object '{o.name}': {reason}; rendering it without effects at frame {frame:g}"
        return ObjectSnapshot(o.name, md, material, [], None), warn, "INSTANT_FALLBACK" if reason else "STATIC"

    if not np.all(np.isfinite(current.local)):
        return _nan_object(o, frame)
    if o.times is None or o.times.size <= 1:
        snap, warn, kind = instant()
        if o.times is not None:
            snap.effects = o.effects
        return snap, warn, kind

    samples = [cache.get(scene_name, o.name, t) for t in o.times]
    for t, s in zip(o.times, samples):
        if s.n_vertices != topo.n_vertices or s.n_faces != topo.faces.shape[0]:
            return instant(f"vertex/face count changes over the effect window ({topo.n_vertices} vertices, "
                           f"{topo.faces.shape[0]} triangles at frame {frame:g}; {s.n_vertices} vertices, "
                           f"{s.n_faces} triangles at {t:g}); effects need constant topology")
    mats = np.stack([s.matrix for s in samples])
    try:
        if o.rigid:
            # stored by matrices only (DESIGN.md §2); positions and normals are computed on access with
            # the bits this branch used to store (tao.motion.rigid_positions, rigid_normals)
            local_normals = current.normals if topo.smooth else None
            md = MotionData.rigid(o.name, topo.faces, o.times.copy(), current.local, mats, uvs=topo.uvs,
                                  local_normals=local_normals, attributes=_attributes(topo))
            kind = "RIGID"
        else:
            positions = np.stack([_to_world(s.local, s.matrix) for s in samples])
            normals = None
            if topo.smooth and all(s.normals is not None for s in samples):
                normals = np.stack([normals_to_world(s.normals, s.matrix) for s in samples])
            locals_equal = all(np.array_equal(s.local, samples[0].local) for s in samples[1:])
            kind = "RIGID" if locals_equal else "DEFORMING"
            md = MotionData(o.name, topo.faces, o.times.copy(), positions, uvs=topo.uvs, normals=normals,
                            matrices=mats if locals_equal else None, attributes=_attributes(topo))
    except MotionDataError as e:
        return instant(str(e).split(": ", 1)[-1])
    return ObjectSnapshot(o.name, md, material, o.effects, read_seed_group(o.ob, topo.n_vertices)), None, kind


def _attributes(topo) -> dict:
    return {REST_ATTRIBUTE: topo.rest} if topo.rest is not None and np.all(np.isfinite(topo.rest)) else {}


def _nan_object(o, frame):
    # No instant fallback exists without finite positions at the current frame: skip the object.
    return None, (f"object '{o.name}': vertex positions are NaN or inf at frame {frame:g}; it is not "
                  "rendered (check its modifiers and drivers)"), "SKIPPED"
