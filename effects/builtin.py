"""The paper's built-in effect programs (Schmid et al. 2010, §5.1), declared once.

Importing this module registers, in this order: INSTANT, MOTION_BLUR, SPEED_LINES, STROBOSCOPIC,
TIME_SHIFT.  Each declaration (effects.api.EffectDecl) is the single source for the Blender
properties, panels and node sockets (ui/ generates them) and for parameter validation.

Every program is `program(frags, ctx) -> Emitted` (TIME_SHIFT: `-> Fragments`), vectorised over
fragments, and emits only fragments whose time lies inside ctx.window.  Windows (window_past,
window_future, in frames) live on effects.scene.EffectInstance, not in the parameters.
"""
from __future__ import annotations

import numpy as np

from .api import EffectDecl, Param, register_effect

# ---------------------------------------------------------------------------------------------
# Shared parameter pieces.  Enum identifiers are stable: they are stored in .blend files.

_COLOR_MODE_ITEMS = (
    ("SHADE", "Shade", "Color from the object's material and lights (SHADE)"),
    ("COLOR", "Color", "A flat color"),
)


def _opacity(doc="Overall opacity multiplied into every emitted fragment's coverage"):
    return Param("opacity", "FLOAT", 1.0, doc, min=0.0, max=1.0, unit="FACTOR")


def _color_params():
    return (
        Param("color_mode", "ENUM", "SHADE", "Where the emitted color comes from", items=_COLOR_MODE_ITEMS,
              label="Color Mode"),
        Param("color", "COLOR", (1.0, 1.0, 1.0), "Flat scene-linear color used when Color Mode is Color",
              min=0.0, max=1.0e6),
    )


INSTANT_PARAMS = (
    Param("time_offset", "FLOAT", 0.0,
          "Show the object as it is this many frames after the current frame (negative: before)",
          min=-1.0e5, max=1.0e5, unit="FRAMES", label="Time Offset"),
    _opacity(),
)

MOTION_BLUR_PARAMS = (
    Param("weight", "ENUM", "BOX", "Shape of the weight curve w(t) over the window",
          items=(("BOX", "Box", "Constant weight: a camera shutter open over the whole window"),
                 ("RAMP", "Ramp", "Weight rising linearly from 0 at the past end to 2 at the future end"),
                 ("SPIKE", "Spike", "A spike at the current time on a flat floor (crisp copy in a faint blur)"),
                 ("CUSTOM", "Custom", "The control points of Curve")),
          label="Weight"),
    Param("curve", "CURVE", ((0.0, 1.0), (1.0, 1.0)),
          "Custom weight: control points (x, w), x from 0 at the window's past end to 1 at its future end",
          min=0.0, max=1.0e3,
          label="Curve"),
    Param("spike_weight", "FLOAT", 1.0, "Coverage the spike gives the surface seen at the current time",
          min=0.0, max=1.0, unit="FACTOR", label="Spike Weight"),
    Param("spike_floor", "FLOAT", 0.0, "Flat weight beside the spike (0: the spike alone, an instant render)",
          min=0.0, max=1.0e3, label="Spike Floor"),
    Param("normalize", "BOOL", False, "Scale the weight so it integrates to 1 over the window",
          label="Normalize"),
    Param("reference", "ENUM", "CURRENT", "Time the weight curve is measured from",
          items=(("CURRENT", "Current Frame", "The window around the current frame (ordinary motion blur)"),
                 ("TRACE_END", "Trace End",
                  "Per trace, from its latest time: the blur length grows with the trace's age (paper Fig. 7)"),
                 ("TRACE_START", "Trace Start",
                  "Per trace, from its earliest time: the blur length grows with the trace's age")),
          label="Reference"),
    Param("blur_length", "FLOAT", 1.0,
          "With a trace reference: length of the weight curve, in frames, for a trace of age 0",
          min=1.0e-6, max=1.0e5, unit="FRAMES", label="Blur Length"),
    Param("blur_growth", "FLOAT", 1.0,
          "With a trace reference: frames of blur length added per frame of the trace's age",
          min=0.0, max=1.0e3, unit="FACTOR", label="Blur Growth"),
    _opacity(),
)

SPEED_LINES_PARAMS = (
    Param("seed_mode", "ENUM", "AUTO", "Where the lines start on the surface",
          items=(("AUTO", "Automatic", "Seed Count well-spread surface points (deterministic)"),
                 ("VERTICES", "Vertices", "The vertices listed in Seed Vertices")),
          label="Seeds"),
    Param("seed_count", "INT", 12, "Number of automatically distributed seed points", min=1, max=4096,
          label="Seed Count"),
    Param("seed_vertices", "INT_LIST", (), "Vertex indices used as seeds when Seeds is Vertices", min=0,
          label="Seed Vertices"),
    Param("seed_random", "INT", 0, "Random seed of the automatic distribution", min=0, max=2**31 - 1,
          label="Seed Random"),
    Param("width", "FLOAT", 0.02,
          "Line radius at its head: a fragment within this world distance of the seed lies on the line",
          min=0.0, max=1.0e6, unit="LENGTH", label="Width"),
    Param("width_tail", "FLOAT", 1.0, "Width at the tail as a factor of Width (linear along the line)",
          min=0.0, max=100.0, unit="FACTOR", label="Tail Width"),
    Param("length", "FLOAT", 10.0, "How far back in time the line reaches from its head",
          min=0.0, max=1.0e5, unit="FRAMES", label="Length"),
    Param("gap", "FLOAT", 0.0, "Time between the current frame and the line's head",
          min=0.0, max=1.0e5, unit="FRAMES", label="Gap"),
    Param("fade_head", "FLOAT", 0.1, "Fraction of the length over which the line fades in at its head",
          min=0.0, max=1.0, unit="FACTOR", label="Fade Head"),
    Param("fade_tail", "FLOAT", 0.5, "Fraction of the length over which the line fades out at its tail",
          min=0.0, max=1.0, unit="FACTOR", label="Fade Tail"),
    Param("edge_softness", "FLOAT", 0.0, "Fraction of the width over which coverage falls to 0 at the sides",
          min=0.0, max=1.0, unit="FACTOR", label="Edge Softness"),
    Param("tubular", "BOOL", False, "Bend the shading normal across the line for a tubular look (Fig. 6)",
          label="Tubular"),
    Param("tube_strength", "FLOAT", 1.0, "How far the tubular normal bends at the line's sides",
          min=0.0, max=1.0, unit="FACTOR", label="Tube Strength"),
    Param("noise_amount", "FLOAT", 0.0,
          "Attenuation by noise sampled at each seed's UV and time (the paper's UFO); 0: off",
          min=0.0, max=1.0, unit="FACTOR", label="Noise"),
    Param("noise_scale", "FLOAT", 4.0, "Spatial frequency of the noise in UV space", min=1.0e-6, max=1.0e6,
          label="Noise Scale"),
    Param("noise_speed", "FLOAT", 0.2, "Noise variation along the line, per frame", min=0.0, max=1.0e6,
          label="Noise Speed"),
    Param("use_hidden", "BOOL", False,
          "Also draw the line where another surface of the object is nearer in that time bin",
          label="Use Hidden"),
    _opacity(),
) + _color_params()

STROBOSCOPIC_PARAMS = (
    Param("spacing", "FLOAT", 2.0, "Time between copies; copies sit at the current frame plus multiples of it",
          min=1.0e-3, max=1.0e5, unit="FRAMES", label="Spacing"),
    Param("include_current", "BOOL", True, "Also draw the copy at the current frame", label="Include Current"),
    Param("max_copies", "INT", 0, "At most this many copies besides the current one, nearest first (0: all)",
          min=0, max=100000, label="Max Copies"),
    Param("time_falloff", "FLOAT", 0.8, "Opacity the oldest copy loses (linear in age over the window)",
          min=0.0, max=1.0, unit="FACTOR", label="Time Falloff"),
    Param("angle_falloff", "FLOAT", 0.0,
          "Fade by the angle between motion and normal: surfaces facing away from the motion fade out",
          min=0.0, max=1.0, unit="FACTOR", label="Angle Falloff"),
    Param("angle_invert", "BOOL", False, "Fade the surfaces facing the motion instead", label="Invert Angle"),
    Param("texture", "IMAGE", "", "Optional image whose luminance (by UV) attenuates the copies",
          label="Texture"),
    Param("texture_falloff", "FLOAT", 1.0, "How strongly the texture attenuates", min=0.0, max=1.0,
          unit="FACTOR", label="Texture Falloff"),
    _opacity(),
) + _color_params()

TIME_SHIFT_PARAMS = (
    Param("magnitude", "FLOAT", -1.0,
          "Frames of shift per unit of speed (world units per frame); negative: fast parts lag behind",
          min=-1.0e4, max=1.0e4, label="Magnitude"),
    Param("max_shift", "FLOAT", 10.0,
          "Largest shift in frames: clamps the shift and widens the time range that is sampled",
          min=0.0, max=1.0e5, unit="FRAMES", label="Max Shift"),
)


def _not_yet(frags, ctx):
    raise NotImplementedError("built-in effect programs land in the next commit")


INSTANT = register_effect(EffectDecl(
    "INSTANT", "Instant", "The object as it is at the current frame plus an offset", INSTANT_PARAMS,
    _not_yet, "Instant"))
MOTION_BLUR = register_effect(EffectDecl(
    "MOTION_BLUR", "Motion Blur", "Weighted motion blur: coverage = w(t) x time inside / window",
    MOTION_BLUR_PARAMS, _not_yet, "MotionBlur"))
SPEED_LINES = register_effect(EffectDecl(
    "SPEED_LINES", "Speed Lines", "Lines traced by surface seed points back in time", SPEED_LINES_PARAMS,
    _not_yet, "SpeedLines"))
STROBOSCOPIC = register_effect(EffectDecl(
    "STROBOSCOPIC", "Stroboscopic", "Copies of the object at regular times, fading with age",
    STROBOSCOPIC_PARAMS, _not_yet, "Stroboscopic"))
# Time Shift emits nothing itself (its shifted fragments go to the effects after it), so it has no layer.
TIME_SHIFT = register_effect(EffectDecl(
    "TIME_SHIFT", "Time Shift", "Shift fragment times by speed x magnitude for the effects after it",
    TIME_SHIFT_PARAMS, _not_yet, "", modifies_time=True))

BUILTIN_TYPE_IDS = ("INSTANT", "MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT")
