"""The camera and the lights (DESIGN.md §7): the scene camera as a tao.camera.Camera at the current
frame, the camera over the sample times of Camera-relative effects (CameraMotion), and the lights."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..effects.scene import CameraMotion, Light
from ..tao.camera import Camera, ortho_frame, perspective_frame
from .errors import SceneReadError
from .meshes import world_matrix

def read_light(ob) -> Optional[Light]:
    la = ob.data
    m = world_matrix(ob)
    direction = -m[:3, 2]
    n = np.linalg.norm(direction)
    direction = direction / n if n > 0 else np.array([0.0, 0.0, -1.0])
    common = dict(position=tuple(m[:3, 3]), direction=tuple(direction), color=tuple(la.color),
                  energy=float(la.energy))
    soft = bool(getattr(la, "use_soft_falloff", True))
    if la.type == "POINT":
        return Light("POINT", radius=float(la.shadow_soft_size), soft_falloff=soft, **common)
    if la.type == "SUN":
        return Light("SUN", angle=float(la.angle), **common)
    if la.type == "SPOT":
        return Light("SPOT", radius=float(la.shadow_soft_size), spot_size=float(la.spot_size),
                     spot_blend=float(la.spot_blend), soft_falloff=soft, **common)
    if la.type == "AREA":
        return Light("AREA", size=float(la.size), size_y=float(la.size_y), shape=str(la.shape),
                     axis_x=tuple(m[:3, 0]), axis_y=tuple(m[:3, 1]), **common)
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
    return Camera(matrix_world=world_matrix(cam_ob), width=w, height=h, frame=frame, projection=projection,
                  clip_start=float(cam.clip_start), clip_end=float(cam.clip_end), samples=samples, seed=seed)


# -- the camera over the sample times (effects with Motion Relative to Camera) ----------------------

@dataclass
class CameraSample:
    """The camera at one time: world matrix, and what sets its projection (compared with the
    current frame's, which is the one the image is traced with)."""
    matrix: np.ndarray
    projection: tuple


def camera_key(cam_ob) -> str:
    # not an object name Blender can give (they never hold a NUL), so it never meets an object's key
    return "\0camera\0" + cam_ob.name


def read_camera_sample(cam_eval) -> CameraSample:
    c = cam_eval.data
    projection = (c.type, float(c.lens), float(c.ortho_scale), float(c.shift_x), float(c.shift_y),
                  float(c.sensor_width), float(c.sensor_height), c.sensor_fit)
    return CameraSample(world_matrix(cam_eval), projection)


def read_camera_motion(objs, scene_name, cam_ob, cache, frame, warnings):
    """CameraMotion at every sample time of the objects with a Camera-relative effect (None when
    there is none).  The image is traced with the current frame's projection: a lens, sensor, shift
    or orthographic scale that changes over those times gives a warning."""
    times = sorted({float(t) for o in objs if o.camera and o.times is not None for t in o.times} | {frame})
    if len(times) < 2:
        return None
    key = camera_key(cam_ob)
    # (every time was read with its objects; one missing is reported by the renderer, which then
    # uses the World frame for the object that needs it)
    got = [(t, cache.get(scene_name, key, t)) for t in times]
    times, samples = [t for t, s in got if s is not None], [s for _, s in got if s is not None]
    current = cache.get(scene_name, key, frame)
    changed = [t for t, s in zip(times, samples) if s.projection != current.projection]
    if changed:
        warnings.append(f"camera '{cam_ob.name}': its lens (focal length, sensor, shift or orthographic scale) "
                        f"changes over the effect windows (frames {min(changed):g} to {max(changed):g}); effects "
                        f"with Motion Relative to Camera follow its movement only, with the projection of frame "
                        f"{frame:g}")
    return CameraMotion(np.array(times), np.stack([s.matrix for s in samples]), reference=current.matrix)
