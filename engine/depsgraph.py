"""Read the Blender scene into a SceneSnapshot (DESIGN.md §1, §7).

One frame_set(frame, subframe) per sample time for ALL objects together, on the union of the times
their effects need; evaluated meshes (after modifiers, armatures, shape keys) are read with
foreach_get into preallocated arrays.  Rigid objects (no modifiers, no shape keys: the evaluated
local mesh cannot change) are read once and sampled by matrix only; objects without effects and
static objects are read once, at the current frame.  The frame and subframe are restored afterwards,
also on error and on cancel.  The camera is read in the same evaluations, at every sample time of an
object with a Camera-relative effect (SceneSnapshot.camera_motion; engine/README.md).

Per-object problems (vertex or face count changing over the window, no faces, NaN positions) are
collected as warnings naming the object; that object falls back to an instant render at the current
frame and the render goes on.

What is read comes from engine/meshes.py (evaluated geometry), engine/shading.py and images.py
(materials, images, the world) and engine/camera.py (the camera and lights); this module assembles
them: the objects and instances to render, their effects and windows, the evaluation over the sample
times (uniform or adaptive) and the ObjectSnapshots.
"""
from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from ..effects import limits
from ..effects.api import EffectParamError, get_effect, relative_to
from ..effects.seeds import REST_ATTRIBUTE
from ..effects.windows import required_windows
from ..effects.scene import ObjectSnapshot, RenderSettings, SceneSnapshot
from ..tao.camera import Camera
from ..tao.motion import (MotionData, MotionDataError, camera_relative_matrices, camera_relative_positions,
                          normals_to_world)
from . import nodes, sampling
from .camera import camera_key, read_camera, read_camera_motion, read_camera_sample, read_light
from .effect_list import read_effects
from .errors import SceneReadError
from .meshes import (CONVERTED_TYPES, GEOMETRY_TYPES, Sample, is_rigid_candidate, no_surface_warning,
                     read_geometry, read_seed_group, to_world, warn_particle_paths, world_matrix)
from .sampling import ReadCancelled, SampleCache, restored_frame
from .shading import corner_keys, object_material, read_world, read_world_color


# -- effects ----------------------------------------------------------------------------------------

def _effects_of(ob, warnings) -> list:
    """The object's effects: from its node tree or scripted entries (engine/nodes.py, the node
    editor's reader) when it has them, else from its effect list."""
    effects = nodes.effects_from_object(ob, lambda _types, msg: warnings.append(msg))
    return read_effects(ob) if effects is None else effects


def effect_windows(effects, frame: float, dt: float, obj_name: str = ""):
    """Absolute (lo, hi) time ranges the enabled effects need (Time Shift widens the ranges of the
    effects after it by its max_shift; INSTANT needs its instant padded by dt)."""
    try:
        return [tuple(map(float, w)) for w in required_windows(effects, frame, dt=dt)]
    except (KeyError, ValueError, EffectParamError) as e:
        raise SceneReadError(f"object '{obj_name}': {e}") from None


# -- the reader -------------------------------------------------------------------------------------

def _references(effects, obj_name):
    """The frames of reference ('CAMERA', 'WORLD') of the enabled effects that are not time modifiers
    (a Time Shift follows the effects after it: effects.render._by_reference)."""
    refs = set()
    for e in effects:
        if not getattr(e, "enabled", True):
            continue
        try:
            if not get_effect(e.type_id).modifies_time:
                refs.add(relative_to(e))
        except (KeyError, EffectParamError) as err:
            raise SceneReadError(f"object '{obj_name}': {err}") from None
    return refs


class _Obj:
    """Per-object bookkeeping while reading."""

    def __init__(self, ob, effects):
        self.ob = ob                 # original object (stable across frame_set)
        self.name = ob.name
        self.effects = effects
        self.references = _references(effects, ob.name)
        self.camera = "CAMERA" in self.references   # needs the camera at its sample times
        self.windows = []            # absolute (lo, hi) ranges the enabled effects need
        self.times = None            # sample times (None: instant at the current frame)
        self.rigid = is_rigid_candidate(ob)
        self.topology = None
        self.warning = None


def _instances(depsgraph, frame, emission_only, warnings):
    """Original objects to render (geometry objects of the depsgraph, and lights), and the instances
    (collection instances, particles, geometry-node instances) as instant ObjectSnapshots.  Instance
    data is only valid while the iterator is on it, so instances are read inside the loop.

    A curve, surface, text or metaball object is listed twice: as itself and as an 'instance' of its
    own evaluated mesh (parent = the object); it is read once, as the object (its to_mesh is that
    mesh), so it can have effects.  Returns (geo, lights, instance snapshots, names of the objects
    with such a mesh of their own)."""
    geo, lights, instance_snaps = [], [], []
    seen, own_mesh = set(), set()
    meshes, warned = {}, set()
    for k, inst in enumerate(depsgraph.object_instances):
        if inst.is_instance:
            parent = inst.parent.original if inst.parent is not None else None
            if parent is not None and parent == inst.object.original:
                own_mesh.add(parent.name)
                if parent.type in CONVERTED_TYPES:
                    continue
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
            warn_particle_paths(ob, warnings)
    return geo, lights, instance_snaps, own_mesh


def _read_instance(inst, k, meshes, warned, frame, emission_only, warnings):
    """An instance renders instantly at the current frame: its effects are not sampled over time."""
    ob = inst.object.original
    parent = inst.parent.name if inst.parent else ""
    key = (ob.name, inst.object.data.name if inst.object.data else "")
    if key not in meshes:
        s, topo = read_geometry(inst.object, topology=True, normals=True, corners=corner_keys(ob))
        meshes[key] = (s, topo) if (s is not None and topo is not None and topo.faces.shape[0]) else None
        if s is None and inst.object.type in ("CURVES", "POINTCLOUD") and key not in warned:
            warned.add(key)
            what = "hair curves" if inst.object.type == "CURVES" else "a point cloud"
            warnings.append(f"object '{ob.name}' (instanced by '{parent}'): {what}, which Motion Effects does not "
                            "render (surfaces only); turn it into a mesh (Curve to Mesh, Instance on Points)")
    if meshes[key] is None:
        return None
    if any(e.enabled for e in ob.motion_effects.effects) and ob.name not in warned:
        warned.add(ob.name)
        warnings.append(f"object '{ob.name}' is instanced by '{parent}': instances render without effects; "
                        "make it a real object to give it effects")
    s, topo = meshes[key]
    matrix = np.array(inst.matrix_world, dtype=np.float64).reshape(4, 4)
    pos = to_world(s.local, matrix)
    if not np.all(np.isfinite(pos)):
        if ("nan", ob.name) not in warned:
            warned.add(("nan", ob.name))
            warnings.append(f"object '{ob.name}' (instanced by '{parent}'): an instance has NaN or inf vertex "
                            f"positions at frame {frame:g}; it is not rendered (check the instancer's transforms)")
        return None
    normals = normals_to_world(s.normals, matrix)[None] if (topo.smooth and s.normals is not None) else None
    md = MotionData(f"{parent}/{ob.name}.{k}", topo.faces, np.array([frame]), pos[None], uvs=topo.uvs,
                    normals=normals)
    if ("material", ob.name) not in meshes:    # read (and warned about) once per instanced object
        meshes[("material", ob.name)] = object_material(ob, emission_only, warnings, topo.material_index,
                                                          corners=topo.corners, frame=frame)
    return ObjectSnapshot(md.name, md, meshes[("material", ob.name)], [], None)


def read_scene(depsgraph, frame_set: Callable, *, camera_override=None, cache: Optional[SampleCache] = None,
               should_cancel: Optional[Callable] = None, progress: Optional[Callable] = None,
               view_camera: Optional[Camera] = None):
    """Read the scene of depsgraph (evaluated at its current frame) into a SceneSnapshot.

    frame_set(frame:int, subframe:float) moves the depsgraph to another time (RenderEngine.frame_set
    in a render, Scene.frame_set otherwise).  Returns (snapshot, warnings, stats); stats has
    'frame_sets', 'times' (sorted union of evaluated times), 'cache_hits'.

    view_camera (the viewport, engine/view_render.py): the image is traced with this camera instead
    of the scene camera's; the scene camera, when there is one, still gives Motion Relative to Camera
    its motion (CameraMotion.reference); without one such effects see the motion as it is (World).
    """
    scene = depsgraph.scene
    st = scene.motion_effects
    cache = cache if cache is not None else SampleCache()
    frame = float(scene.frame_current) + float(scene.frame_subframe)
    warnings = []
    stats = {"frame_sets": 0, "times": [], "cache_hits": 0, "objects": {}}

    # Everything at the current frame first, while the depsgraph is still there.
    cam_ob = camera_override or scene.camera
    if view_camera is not None:
        camera = view_camera
        if cam_ob is not None and cam_ob.type != "CAMERA":
            cam_ob = None
    else:
        camera = read_camera(cam_ob.evaluated_get(depsgraph) if cam_ob else None, scene,
                             st.pixel_samples, st.seed)
    if cam_ob is not None:
        cache.put(scene.name, camera_key(cam_ob), frame, read_camera_sample(cam_ob.evaluated_get(depsgraph)))
    geo, light_obs, instance_snaps, own_mesh = _instances(depsgraph, frame, st.emission_only, warnings)
    lights = [lt for lt in (read_light(o.evaluated_get(depsgraph)) for o in light_obs) if lt is not None]
    objs = []
    budget = int(st.memory_budget) << 20
    for ob in geo:
        if should_cancel is not None and should_cancel():   # one object's mesh between polls
            raise ReadCancelled()
        o = _Obj(ob, _effects_of(ob, warnings))
        o.camera = o.camera and cam_ob is not None
        ob_eval = ob.evaluated_get(depsgraph)
        s, topo = read_geometry(ob_eval, topology=True, normals=True, corners=corner_keys(ob))
        if s is None or topo is None or topo.faces.shape[0] == 0:
            warn = no_surface_warning(ob, ob_eval, frame, own_mesh)
            if warn:
                warnings.append(warn)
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

    ev = _Evaluator(depsgraph, scene, frame_set, cache, should_cancel, cam_ob)
    with restored_frame(scene, frame_set) as guard:
        ev.guard = guard
        # Uniform objects: the union of their sample times, one frame_set per time for all of them.
        # (an object whose effects need one time, e.g. an offset Instant, is read at that time too)
        uniform = [o for o in objs if o.times is not None]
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
        snap, warn, kind = _assemble(o, scene.name, cache, frame, st.emission_only, warnings)
        stats["objects"][o.name] = kind
        if warn:
            warnings.append(warn)
        if snap is not None:
            snap_objects.append(snap)
    camera_motion = read_camera_motion(objs, scene.name, cam_ob, cache, frame, warnings)
    cache.evict_before(scene.name, t_min)
    snap_objects.extend(instance_snaps)

    r = scene.render
    env = read_world(scene, warnings)     # an environment image: its mean is the background colour
    settings = RenderSettings(frame=frame, dt=float(st.trace_spacing), filter=st.filter_type,
                              filter_width=float(st.filter_width),
                              world_color=env.color if env is not None else read_world_color(scene), world=env,
                              transparent=bool(r.film_transparent), layer_holdout=bool(st.layer_holdout),
                              memory_budget=budget, shadows=bool(st.shadows),
                              shadow_samples=int(st.shadow_samples))
    return (SceneSnapshot(camera=camera, objects=snap_objects, lights=lights, settings=settings,
                          camera_motion=camera_motion), warnings, stats)


class _Evaluator:
    """Moves the depsgraph with frame_set and reads every object that needs the time, once per time."""

    def __init__(self, depsgraph, scene, frame_set, cache, should_cancel, cam_ob):
        self.depsgraph, self.scene, self.frame_set = depsgraph, scene, frame_set
        self.cam_ob, self.cam_key = cam_ob, (camera_key(cam_ob) if cam_ob is not None else None)
        self.cache, self.should_cancel = cache, should_cancel
        self.frame = float(scene.frame_current) + float(scene.frame_subframe)   # before any frame_set
        self.frame_sets = 0
        self.hits = 0
        self.evaluated = set()
        self.guard = None

    def ensure_times(self, times, objs, progress=None):
        """Make (o, t) cached for every t in times and every o in objs whose windows contain t, and
        the camera at t when one of those objects has a Camera-relative effect (the camera is one
        more object read at the same frame_set)."""
        name = self.scene.name
        todo = {}
        for t in sorted({sampling.time_key(t) for t in times}):
            missing = [o for o in objs if _covers(o, t) and not self.cache.has(name, o.name, t)]
            self.hits += sum(1 for o in objs if _covers(o, t)) - len(missing)
            camera = (any(o.camera and _covers(o, t) for o in objs)
                      and not self.cache.has(name, self.cam_key, t))
            if missing or camera:
                todo[t] = (missing, camera)
        for i, (t, (missing, camera)) in enumerate(todo.items()):
            if self.should_cancel is not None and self.should_cancel():
                raise ReadCancelled()
            f, sub = sampling.split_frame(t)
            self.frame_set(f, sub)
            self.guard["moved"] = True
            self.frame_sets += 1
            self.evaluated.add(t)
            for o in missing:
                self.cache.put(name, o.name, t, self._read(o))
            if camera:
                self.cache.put(name, self.cam_key, t, read_camera_sample(self.cam_ob.evaluated_get(self.depsgraph)))
            if progress is not None:
                progress((i + 1) / len(todo))

    def _read(self, o):
        ob_eval = o.ob.evaluated_get(self.depsgraph)
        if o.rigid:
            return Sample(world_matrix(ob_eval), None, None, o.topology.n_vertices, o.topology.faces.shape[0])
        s, _ = read_geometry(ob_eval, topology=False, normals=o.topology.smooth)
        return s if s is not None else Sample(world_matrix(ob_eval), None, None, 0, 0)

    def world_positions(self, o, times):
        """(m, V, 3) world positions of o at times (cached samples; counts must match the topology)."""
        name = self.scene.name
        out = []
        cur = self.cache.get(name, o.name, self.frame)
        for t in times:
            s = self.cache.get(name, o.name, t)
            if s.n_vertices != o.topology.n_vertices:
                raise _TopologyChanged(o, t, s)
            out.append(to_world(s.local if s.local is not None else cur.local, s.matrix))
        return np.stack(out)

    def camera_positions(self, positions, times):
        """(m, V, 3) world positions at times as the current camera sees them relative to the
        moving camera (tao.motion.camera_relative_positions); camera samples are cached."""
        name = self.scene.name
        c_t = np.stack([self.cache.get(name, self.cam_key, t).matrix for t in times])
        try:
            rel = camera_relative_matrices(self.cache.get(name, self.cam_key, self.frame).matrix, c_t)
        except np.linalg.LinAlgError:
            return positions    # effects.render reports the singular camera
        return camera_relative_positions(rel, positions)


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
            pos = ev.world_positions(o, ts)
            if not o.camera:
                return pos
            # the motion a Camera-relative effect sees (with the world one beside it when the object
            # also has World effects: the times must suit both)
            rel = ev.camera_positions(pos, ts)
            return rel if o.references == {"CAMERA"} else np.concatenate([pos, rel], axis=1)

        try:
            o.times = adaptive_times(o.windows, positions_at, n_candidates=n_cand,
                                     coarsen_deg=math.degrees(st.tao_coarsen_angle),
                                     refine_deg=math.degrees(st.tao_refine_angle),
                                     max_samples=int(st.tao_max_samples))
        except _TopologyChanged:
            # _assemble finds the same mismatch and reports it; keep the candidate times it read
            o.times = np.array(sorted(t for t in ev.evaluated if _covers(o, t)))
        o.times = np.unique(np.array([sampling.time_key(t) for t in o.times]))


def _assemble(o: _Obj, scene_name, cache, frame, emission_only, warnings):
    """ObjectSnapshot from cached samples; a per-object problem gives a warning and the instant
    fallback (current frame, no effects), or leaves the object out when even the current frame has
    no finite positions.  An object whose effects need one time only (an Instant effect with a time
    offset, a zero-length window) is that one sample, at that time."""
    topo = o.topology
    material = object_material(o.ob, emission_only, warnings, topo.material_index, corners=topo.corners,
                               frame=frame)
    current = cache.get(scene_name, o.name, frame)
    current_world = to_world(current.local, current.matrix)

    def instant(reason=None):
        normals = None
        if topo.smooth and current.normals is not None:
            normals = normals_to_world(current.normals, current.matrix)[None]
        try:
            md = MotionData(o.name, topo.faces, np.array([frame]), current_world[None],
                            uvs=topo.uvs, normals=normals, attributes=_attributes(topo))
        except MotionDataError as e:     # e.g. NaN normals or UVs: nothing safe to render
            return None, (f"object '{o.name}': {str(e).split(': ', 1)[-1]}; it is not rendered"
                          + (f" (and {reason})" if reason else "")), "SKIPPED"
        warn = None
        if reason:
            warn = f"object '{o.name}': {reason}; rendering it without effects at frame {frame:g}"
        return ObjectSnapshot(o.name, md, material, [], None), warn, "INSTANT_FALLBACK" if reason else "STATIC"

    if not np.all(np.isfinite(current_world)):
        return _nan_object(o, frame)
    if o.times is None:
        return instant()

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
            locals_ = [s.local if s.local is not None else current.local for s in samples]
            positions = np.stack([to_world(loc, s.matrix) for loc, s in zip(locals_, samples)])
            normals = None
            if topo.smooth and all(s.normals is not None for s in samples):
                normals = np.stack([normals_to_world(s.normals, s.matrix) for s in samples])
            locals_equal = all(np.array_equal(loc, locals_[0]) for loc in locals_[1:])
            kind = "RIGID" if locals_equal else "DEFORMING"
            md = MotionData(o.name, topo.faces, o.times.copy(), positions, uvs=topo.uvs, normals=normals,
                            matrices=mats if locals_equal else None, attributes=_attributes(topo))
    except MotionDataError as e:
        return instant(str(e).split(": ", 1)[-1])
    if o.times.size == 1:
        kind = "STATIC"
    return ObjectSnapshot(o.name, md, material, o.effects, read_seed_group(o.ob, topo.n_vertices)), None, kind


def _attributes(topo) -> dict:
    return {REST_ATTRIBUTE: topo.rest} if topo.rest is not None and np.all(np.isfinite(topo.rest)) else {}


def _nan_object(o, frame):
    # No instant fallback exists without finite positions at the current frame: skip the object.
    return None, (f"object '{o.name}': vertex positions are NaN or inf at frame {frame:g}; it is not "
                  "rendered (check its location, rotation, scale, parents, modifiers and drivers)"), "SKIPPED"
