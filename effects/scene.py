"""The scene snapshot: pure data the renderer consumes (DESIGN.md §1).

engine/ builds it from Blender's depsgraph; tests and benchmarks build it directly.  Nothing here
refers to Blender.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..tao.camera import Camera
from ..tao.motion import MotionData


@dataclass
class Material:
    """The object's surface for SHADE (DESIGN.md §5).

    base_color          linear RGB
    base_color_texture  optional image file path, looked up by UV (filtered, mip-mapped)
    emission, emission_strength  emitted radiance = emission * strength
    roughness, specular  the simple specular term
    emission_only       ignore lights: output exactly emission * emission_strength, as an Emission
                        shader in Cycles does (for comparisons with Cycles)
    """

    base_color: tuple = (0.8, 0.8, 0.8)
    base_color_texture: Optional[str] = None
    emission: tuple = (0.0, 0.0, 0.0)
    emission_strength: float = 1.0
    roughness: float = 0.5
    specular: float = 0.5
    emission_only: bool = False


@dataclass
class Light:
    """type 'POINT', 'SUN', 'SPOT' or 'AREA'; energy in Blender's units (W for point/spot/area,
    W/m^2 irradiance for sun); direction is where the light points (world)."""

    type: str
    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, -1.0)
    color: tuple = (1.0, 1.0, 1.0)
    energy: float = 10.0
    radius: float = 0.1
    spot_size: float = np.pi / 4
    spot_blend: float = 0.15
    size: float = 1.0


@dataclass
class EffectInstance:
    """One effect on one object: a declared type, its window relative to the current frame (frames),
    and its parameter values (missing ones take the declared defaults).

    relative_to  the frame of reference of the motion the effect sees (effects.api.RELATIVE_TO):
                 'CAMERA' (each sample where the camera saw it at that time; needs
                 SceneSnapshot.camera_motion), 'WORLD' (where it was in the world, seen from the
                 current camera), or 'AUTO': the type's EffectDecl.motion_relative_to (Camera for
                 Motion Blur, World for the others)."""

    type_id: str
    window_past: float = 0.0
    window_future: float = 0.0
    params: dict = field(default_factory=dict)
    enabled: bool = True
    name: str = ""
    relative_to: str = "AUTO"


@dataclass
class ObjectSnapshot:
    """One object: its motion (TAO input), its material, its effects (empty = instant render at the
    current time through closest-hit rays), and optional seed points for speed lines."""

    name: str
    motion: MotionData
    material: Material = field(default_factory=Material)
    effects: list = field(default_factory=list)
    seed_vertices: Optional[np.ndarray] = None


@dataclass
class RenderSettings:
    """Scene-wide render settings.

    frame         the current time (frames; subframes allowed)
    dt            trace sampling distance (frames) of the fragment time grid
    filter        'BOX' or 'BLACKMAN_HARRIS'; filter_width in pixels (Blender's filter size)
    world_color   background / ambient light colour (linear RGB)
    transparent   film transparent: background alpha 0
    layer_holdout effect layers are held out by everything in front of them (else each layer is
                  its effect's fragments composited alone)
    memory_budget bytes the renderer's own arrays may use for one frame (None: unbounded)
    """

    frame: float = 0.0
    dt: float = 0.1
    filter: str = "BOX"
    filter_width: float = 1.5
    world_color: tuple = (0.05, 0.05, 0.05)
    transparent: bool = False
    layer_holdout: bool = False
    memory_budget: Optional[int] = None


@dataclass
class CameraMotion:
    """The camera's world matrices at sample times (frames): times (m,) increasing, matrices (m, 4, 4).
    Effects with relative_to 'CAMERA' need the camera at every sample time of their object; the image
    is still traced with SceneSnapshot.camera (the current frame's camera, projection included)."""

    times: np.ndarray
    matrices: np.ndarray
    # C(f): the camera's world matrix at the current frame, which Camera-relative motion is placed
    # for; None: SceneSnapshot.camera's (the same camera; the viewport traces another one)
    reference: Optional[np.ndarray] = None


@dataclass
class SceneSnapshot:
    """camera_motion: the camera over the objects' sample times (None: the camera does not move, and
    Camera and World frames of reference are the same)."""

    camera: Camera
    objects: list
    lights: list = field(default_factory=list)
    settings: RenderSettings = field(default_factory=RenderSettings)
    camera_motion: Optional[CameraMotion] = None
