"""The paper's built-in effect programs (Schmid et al. 2010, §5.1), declared once.

Importing this package registers, in this order: INSTANT, MOTION_BLUR, SPEED_LINES, STROBOSCOPIC,
TIME_SHIFT.  Each declaration (effects.api.EffectDecl) is the single source for the Blender
properties, panels and node sockets (ui/ generates them) and for parameter validation.

Every program is `program(frags, ctx) -> Emitted` (TIME_SHIFT: `-> Fragments`), vectorised over
fragments, and emits only fragments whose time lies inside ctx.window.  Windows (window_past,
window_future, in frames) live on effects.scene.EffectInstance, not in the parameters.

Per-fragment parameters: every FLOAT / COLOR parameter declared per_fragment (the default) may come
in ctx.params as one value per input fragment ((n,) or (n, 3), what a linked node socket delivers);
each program indexes it by the fragments it selects, so an array equal to a constant gives exactly
the constant's result.  Declared per_fragment=False: INSTANT time_offset (it is the instant, and sets
the window), STROBOSCOPIC spacing (the copy times), TIME_SHIFT magnitude and max_shift (they set the
real-time range the renderer samples, effects.windows.time_shift_extent).
"""
from . import instant, motion_blur, speed_lines, stroboscopic, time_shift  # noqa: F401  (register, in this order)
from .common import fragments_at, shade_reads
from .instant import INSTANT, INSTANT_PARAMS, instant_program
from .motion_blur import MOTION_BLUR, MOTION_BLUR_PARAMS, motion_blur_program, weight_points
from .speed_lines import SPEED_LINES, SPEED_LINES_PARAMS, speed_lines_program
from .stack import effect_context, make_context, rng_seed, run_object_effects
from .stroboscopic import STROBOSCOPIC, STROBOSCOPIC_PARAMS, strobe_numbers, stroboscopic_program
from .time_shift import TIME_SHIFT, TIME_SHIFT_PARAMS, time_shift_program

BUILTIN_TYPE_IDS = ("INSTANT", "MOTION_BLUR", "SPEED_LINES", "STROBOSCOPIC", "TIME_SHIFT")

__all__ = ["BUILTIN_TYPE_IDS", "INSTANT", "INSTANT_PARAMS", "MOTION_BLUR", "MOTION_BLUR_PARAMS", "SPEED_LINES",
           "SPEED_LINES_PARAMS", "STROBOSCOPIC", "STROBOSCOPIC_PARAMS", "TIME_SHIFT", "TIME_SHIFT_PARAMS",
           "effect_context", "fragments_at", "instant_program", "make_context", "motion_blur_program", "rng_seed",
           "run_object_effects", "shade_reads", "speed_lines_program", "strobe_numbers", "stroboscopic_program",
           "time_shift_program", "weight_points"]
