"""Time aggregate objects and the trace kernel (DESIGN.md §2-4).  Pure: numpy and numba only, no bpy."""
