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
from .world import World


@dataclass
class Material:
    """The object's surface for SHADE (DESIGN.md §5; effects/shade.py, effects/bsdf.py): Blender's
    Principled BSDF for direct light.

    shader              'PRINCIPLED', 'DIFFUSE' (Diffuse BSDF: Lambert, base_color) or 'EMISSION'
                        (only emission)
    base_color          linear RGB
    base_color_texture  optional image file path, looked up by UV (filtered, mip-mapped)
    emission, emission_strength  emitted radiance = emission * strength
    roughness           Principled Roughness (alpha = roughness^2)
    specular            Specular IOR Level (0.5: F0 from the IOR; 0: no specular layer)
    metallic, ior, specular_tint, transmission  Principled inputs of the same names
                        (transmission: only the weight it takes from the layers below; the
                        refracted light is not rendered)
    multiscatter        distribution 'Multiscatter GGX' (True, Blender's default) or 'GGX'
    emission_only       ignore lights: output exactly emission * emission_strength, as an Emission
                        shader in Cycles does (for comparisons with Cycles)
    name                the Blender material's name (for messages), "" when built directly
    alpha               Principled Alpha: the surface's coverage (effects.shade.coverage_alpha), 1 opaque
    inputs              per-fragment inputs: 'base_color' and / or 'emission' -> an
                        effects.shadernodes node of kind COLOR (what a node tree links into Base
                        Color / Emission Color), used instead of base_color (and its texture) /
                        emission; 'alpha' -> a FLOAT node, used instead of alpha; 'normal' -> a
                        VECTOR node (a Normal Map), the shading normal instead of the fragment's;
                        'roughness', 'metallic', 'specular', 'ior', 'emission_strength' -> FLOAT
                        nodes and 'specular_tint' -> a COLOR node (a texture or node chain linked
                        into those Principled inputs), evaluated per fragment instead of the value
    bump_model, bump_correction  how lights meet a normal the nodes replaced (Normal Map, Bump), as
                        Cycles' bump_shadowing_term of that Blender version ('4.5': 4.5 and later,
                        '4.2': before) with the material's Bump Map Correction (effects.shade)
    """

    base_color: tuple = (0.8, 0.8, 0.8)
    base_color_texture: Optional[str] = None
    emission: tuple = (0.0, 0.0, 0.0)
    emission_strength: float = 1.0
    roughness: float = 0.5
    specular: float = 0.5
    emission_only: bool = False
    shader: str = "PRINCIPLED"
    metallic: float = 0.0
    ior: float = 1.5
    specular_tint: tuple = (1.0, 1.0, 1.0)
    transmission: float = 0.0
    multiscatter: bool = True
    name: str = ""
    alpha: float = 1.0
    inputs: dict = field(default_factory=dict)
    bump_model: str = "4.5"
    bump_correction: bool = True


class MixMaterial:
    """A Mix Shader of two surfaces: (1 - factor) a + factor b, per fragment (each a Material or a
    MixMaterial)."""

    def __init__(self, factor: float, a, b, name: str = ""):
        self.factor, self.a, self.b, self.name = float(factor), a, b, name

    @property
    def emission_only(self) -> bool:
        return self.a.emission_only and self.b.emission_only

    @property
    def base_color_texture(self):
        return self.a.base_color_texture or self.b.base_color_texture

    def __repr__(self):
        return f"MixMaterial({self.factor!r}, {self.a!r}, {self.b!r})"


class MaterialSlots:
    """Several materials on one object: materials[k] is slot k (each a Material or MixMaterial), and
    face_slot[f] the slot of triangle f of the object's MotionData (Blender's per-face material
    index, kept by triangulation); an index out of range takes the last slot, as Blender does."""

    def __init__(self, materials: list, face_slot):
        if not materials:
            raise ValueError("MaterialSlots needs at least one material")
        self.materials = list(materials)
        self.face_slot = np.clip(np.asarray(face_slot, dtype=np.int64), 0, len(self.materials) - 1)

    def slots_of(self, face: np.ndarray) -> np.ndarray:
        if self.face_slot.size == 0:
            return np.zeros(face.shape[0], np.int64)
        return self.face_slot[np.clip(face, 0, self.face_slot.size - 1)]

    @property
    def emission_only(self) -> bool:
        return all(m.emission_only for m in self.materials)

    @property
    def base_color_texture(self):
        return next((m.base_color_texture for m in self.materials if m.base_color_texture), None)

    def __repr__(self):
        return f"MaterialSlots({self.materials!r}, {self.face_slot.size} faces)"


@dataclass
class Light:
    """type 'POINT', 'SUN', 'SPOT' or 'AREA'; energy in Blender's units (W for point/spot/area,
    W/m^2 irradiance for sun); direction is where the light points (world).

    Sizes (soft shadows, effects/shadows.py): radius of a point or spot light's sphere; angle, the
    sun disc's full angle (radians); an area light's shape ('SQUARE', 'RECTANGLE', 'DISK',
    'ELLIPSE'), size (x) and size_y, along axis_x and axis_y (world vectors of the light object's
    local x and y axes, its scale included).  soft_falloff: Blender's Soft Falloff of a point or
    spot light with a radius (Cycles then samples a disk of that radius facing the point, not the
    sphere: the near field falls off more softly); False here (a sphere, the point's irradiance),
    engine/camera.py reads Blender's (default on)."""

    type: str
    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, -1.0)
    color: tuple = (1.0, 1.0, 1.0)
    energy: float = 10.0
    radius: float = 0.1
    spot_size: float = np.pi / 4
    spot_blend: float = 0.15
    size: float = 1.0
    angle: float = 0.0
    size_y: float = 1.0
    shape: str = "SQUARE"
    axis_x: tuple = (1.0, 0.0, 0.0)
    axis_y: tuple = (0.0, 1.0, 0.0)
    soft_falloff: bool = False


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
    world         the world's light for SHADE when it is more than world_color (an environment
                  image: effects.world.World); None: the uniform world_color
    transparent   film transparent: background alpha 0
    layer_holdout effect layers are held out by everything in front of them (else each layer is
                  its effect's fragments composited alone)
    memory_budget bytes the renderer's own arrays may use for one frame (None: unbounded)
    shadows       lights are occluded by the scene (effects/shadows.py); False: unshadowed lights
    shadow_samples rays per pixel sample and light for a light with a size (soft shadows; the
                  fragments one pixel sample blends share them, effects/shadows.py)
    """

    frame: float = 0.0
    dt: float = 0.1
    filter: str = "BOX"
    filter_width: float = 1.5
    world_color: tuple = (0.05, 0.05, 0.05)
    world: Optional[World] = None
    transparent: bool = False
    layer_holdout: bool = False
    memory_budget: Optional[int] = None
    shadows: bool = True
    shadow_samples: int = 16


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
