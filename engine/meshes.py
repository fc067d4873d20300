"""Evaluated geometry (DESIGN.md §7): an object's mesh after modifiers, armatures and shape keys,
read with foreach_get into float64 arrays (Sample: per time; Topology: once, at the current frame),
the speed-line seed vertex group, whether an object is rigid, and the warning for an object with no
surface to render."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META", "CURVES", "POINTCLOUD"}
# Object types Blender evaluates to a mesh that the depsgraph also lists as an instance of the object
# itself (a MESH 'instance' whose parent is the object): read once, from the object's to_mesh.
CONVERTED_TYPES = {"CURVE", "SURFACE", "FONT", "META"}
# A vertex group of this name gives the object's own speed-line seeds (ObjectSnapshot.seed_vertices):
# used by Speed Lines with Seeds = Vertices and an empty Seed Vertices list.
SEED_GROUP = "Speed Line Seeds"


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
    material_index: Optional[np.ndarray] = None   # (F,) material slot of each triangle
    # per-corner data the materials' shader nodes read (read_corners): ('UV', name) -> (F, 3, 2),
    # ('COLOR', name) -> (F, 3, 4) linear RGBA; a name Blender does not have is absent
    corners: dict = field(default_factory=dict)


# -- mesh reading ---------------------------------------------------------------------------------

def world_matrix(ob) -> np.ndarray:
    return np.array(ob.matrix_world, dtype=np.float64).reshape(4, 4)


def read_geometry(ob_eval, topology: bool, normals: bool, corners=frozenset()):
    """Evaluated local mesh of ob_eval: (Sample fields, Topology or None), the Topology with the
    corner data named in `corners` (read_corners).  foreach_get fills float32
    buffers of Blender's own type (a mismatched dtype falls back to a per-item copy); positions are
    widened to float64 before any transform.  (None, None) when the object has no mesh (hair curves,
    point clouds: to_mesh raises 'Object does not have geometry data')."""
    try:
        mesh = ob_eval.to_mesh()
    except RuntimeError:
        return None, None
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
            mat_index = np.zeros(nf, dtype=np.int32)
            if nf and len(mesh.materials) > 1:     # triangles keep their polygon's material index
                mesh.loop_triangles.foreach_get("material_index", mat_index)
            topo = Topology(tri.reshape(nf, 3), uvs, smooth, nv, _read_rest(ob_eval, mesh, nv),
                            material_index=mat_index,
                            corners=read_corners(mesh, nf, corners, world_matrix(ob_eval)))
        return Sample(world_matrix(ob_eval), local, nrm, nv, nf), topo
    finally:
        ob_eval.to_mesh_clear()


# generic attribute types the Attribute node reads: (foreach_get property, components, buffer dtype)
_ATTR_LAYOUT = {"FLOAT": ("value", 1, np.float32), "INT": ("value", 1, np.int32), "INT8": ("value", 1, np.int32),
                "BOOLEAN": ("value", 1, bool), "FLOAT2": ("vector", 2, np.float32),
                "FLOAT_VECTOR": ("vector", 3, np.float32), "FLOAT_COLOR": ("color", 4, np.float32),
                "BYTE_COLOR": ("color", 4, np.float32)}


def _attribute_outputs(v: np.ndarray) -> np.ndarray:
    """(k, 5) Color/Vector, Fac, Alpha of Cycles' Attribute node (svm_node_attr_store) from (k, c)."""
    k, c = v.shape
    out = np.zeros((k, 5))
    out[:, 4] = 1.0
    if c == 1:
        out[:, :4] = v[:, :1]
    elif c == 2:
        out[:, :2] = v
        out[:, 3] = v[:, 0]
    else:
        out[:, :3] = v[:, :3]
        out[:, 3] = v[:, :3].mean(axis=1)
        if c == 4:
            out[:, 4] = v[:, 3]
    return out


def read_corners(mesh, nf: int, keys, matrix=None) -> dict:
    """Per-corner data of the loop triangles for each key: ('UV', name) a UV map as (F, 3, 2), name ''
    the active render map; ('COLOR', name) a colour attribute as (F, 3, 4) scene-linear RGBA (point
    or corner domain; Blender gives byte colours decoded), name '' the render colour attribute;
    ('TANGENT', name) the MikkTSpace tangents of that UV map (Mesh.calc_tangents, as Cycles uses
    them) as (F, 3, 4): the tangent in world space by `matrix` (the object's world matrix, the
    current frame), and the bitangent sign; ('ATTR', name) a generic attribute (point, corner or
    face domain) as (F, 3, 5): what Cycles' Attribute node outputs from it, Color / Vector (3),
    Fac (a float itself, a 2D vector's x, else the mean of x, y, z) and Alpha (a colour's, else 1).
    A key whose data the mesh does not have is left out (the shader reader warns)."""
    out = {}
    if not keys or not nf:
        return out
    loops = np.empty(nf * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    tri = None
    for kind, name in sorted(keys):
        if kind == "UV":
            layer = (mesh.uv_layers.get(name) if name else
                     next((u for u in mesh.uv_layers if u.active_render), None) or mesh.uv_layers.active)
            if layer is None:
                continue
            uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
            layer.uv.foreach_get("vector", uv)
            out[(kind, name)] = uv.reshape(-1, 2)[loops].reshape(nf, 3, 2).astype(np.float64)
        elif kind == "TANGENT":
            layer = (mesh.uv_layers.get(name) if name else
                     next((u for u in mesh.uv_layers if u.active_render), None) or mesh.uv_layers.active)
            if layer is None:
                continue
            try:
                mesh.calc_tangents(uvmap=layer.name)
            except RuntimeError:        # e.g. faces of more than four corners
                continue
            tan = np.empty(len(mesh.loops) * 3, dtype=np.float32)
            sign = np.empty(len(mesh.loops), dtype=np.float32)
            mesh.loops.foreach_get("tangent", tan)
            mesh.loops.foreach_get("bitangent_sign", sign)
            t = tan.reshape(-1, 3).astype(np.float64)
            if matrix is not None:
                t = t @ np.asarray(matrix, dtype=np.float64)[:3, :3].T
            data = np.concatenate([t, sign[:, None].astype(np.float64)], axis=1)
            out[(kind, name)] = data[loops].reshape(nf, 3, 4)
        elif kind == "ATTR":
            attr = mesh.attributes.get(name) if name else None
            spec = _ATTR_LAYOUT.get(attr.data_type) if attr is not None else None
            if spec is None or attr.domain not in ("POINT", "CORNER", "FACE"):
                continue
            prop, width, dtype = spec
            buf = np.empty(len(attr.data) * width, dtype=dtype)
            attr.data.foreach_get(prop, buf)
            v = buf.reshape(-1, width).astype(np.float64)
            if attr.domain == "POINT":
                if tri is None:
                    tri = np.empty(nf * 3, dtype=np.int32)
                    mesh.loop_triangles.foreach_get("vertices", tri)
                v = v[tri]
            elif attr.domain == "CORNER":
                v = v[loops]
            else:
                poly = np.empty(nf, dtype=np.int32)
                mesh.loop_triangles.foreach_get("polygon_index", poly)
                v = np.repeat(v[poly], 3, axis=0)
            out[(kind, name)] = _attribute_outputs(v).reshape(nf, 3, 5)
        elif kind == "COLOR":
            attrs = mesh.color_attributes
            if name:
                attr = attrs.get(name)
            else:
                k = attrs.render_color_index
                attr = attrs[k] if 0 <= k < len(attrs) else None
            if attr is None or attr.domain not in ("POINT", "CORNER"):
                continue
            buf = np.empty(len(attr.data) * 4, dtype=np.float32)
            attr.data.foreach_get("color", buf)
            buf = buf.reshape(-1, 4)
            if attr.domain == "POINT":
                if tri is None:
                    tri = np.empty(nf * 3, dtype=np.int32)
                    mesh.loop_triangles.foreach_get("vertices", tri)
                idx = tri
            else:
                idx = loops
            out[(kind, name)] = buf[idx].reshape(nf, 3, 4).astype(np.float64)
    return out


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
    orig = ob_eval.original.data if ob_eval.original.type == "MESH" else None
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


def is_rigid_candidate(ob) -> bool:
    """True when the evaluated local mesh cannot change over time: a mesh without modifiers or
    shape keys (armature deformation is a modifier).  Everything else is read per sample."""
    if ob.type != "MESH":
        return False
    if any(m.show_render for m in ob.modifiers):
        return False
    if ob.data.shape_keys is not None:
        return False
    return True


def to_world(local, matrix):
    return local @ matrix[:3, :3].T + matrix[:3, 3]


def warn_particle_paths(ob, warnings):
    """Particle systems Blender renders as strands (Render As: Path) have no surface to read."""
    for mod in ob.modifiers:
        if mod.type != "PARTICLE_SYSTEM" or not mod.show_render:
            continue
        ps = mod.particle_system.settings
        if ps.render_type == "PATH":
            warnings.append(f"object '{ob.name}', particle system '{mod.particle_system.name}': renders as "
                            "paths (strands), which Motion Effects does not render; set its Render As to "
                            "Object or Collection to render instances")


def _metaball_basis(ob) -> Optional[str]:
    """For a metaball that is not its family's basis (a name ending in a digit, Blender's rule), the
    basis object's name (the name without its '.NNN' suffix): Blender evaluates one mesh for the
    whole family, on the basis object, and none on the others."""
    if ob.type != "META" or not ob.name[-1:].isdigit():
        return None
    base, dot, num = ob.name.rpartition(".")
    return base if dot and num.isdigit() else ob.name.rstrip("0123456789")


def no_surface_warning(ob, ob_eval, frame, own_mesh) -> Optional[str]:
    """The warning for an object with no faces to render (None: nothing to say, e.g. a metaball of a
    family whose mesh is on its basis object, without effects)."""
    n = ob.name
    basis = _metaball_basis(ob)
    if basis is not None:
        if not any(e.enabled for e in ob.motion_effects.effects):
            return None
        return (f"metaball '{n}' is part of the surface of metaball '{basis}' (Blender makes one mesh per "
                f"family, on the object whose name has no number): its effects are not used; give them to "
                f"'{basis}'")
    if ob.type in ("CURVES", "POINTCLOUD"):
        if n in own_mesh:
            return None     # its geometry nodes made a mesh: rendered as an instance, without effects
        hair = ob.type == "CURVES"
        count = len(ob_eval.data.curves) if hair else len(ob_eval.data.points)
        unit = "curves" if hair else "points"
        if count == 0:
            return f"object '{n}': its {'hair curves' if hair else 'point cloud'} has 0 {unit} at frame {frame:g}; " \
                   "nothing is rendered"
        fix = ("give it a Curve to Mesh geometry node (or convert it to a mesh)" if hair else
               "give it an Instance on Points or Points to Volume geometry node")
        return (f"object '{n}': {'hair curves' if hair else 'a point cloud'} ({count} {unit}) "
                f"{'are' if hair else 'is'} not rendered: "
                f"Motion Effects renders surfaces only; {fix} to render it")
    return f"object '{n}': has no faces at frame {frame:g}; it is not rendered"
