"""deformable_haptics_common: the few helpers both pure libraries share.

One job: argument validation (:mod:`.validation`), so the simulator core
(:mod:`deformable_sim`), the device side (:mod:`haptic_bridge`) and the ROS wing
(:mod:`deformable_haptics_ros`) check numbers, vectors and closed choices the same
way and word their errors the same way. It imports numpy only: importing it never
pulls in numba, a device library or ROS.

Two report helpers for the experiments and benchmarks live here too, imported by
module (not re-exported): :mod:`.progress` (a line per case with elapsed time and
ETA, to stderr; standard library only) and :mod:`.plot_style` (distinct markers and
line styles per series, constrained layout, wrapped titles; matplotlib imported
only when a figure is made).
"""
from .validation import NumberTypeError, check_choice, check_int, check_real, check_vector

__all__ = ['NumberTypeError', 'check_choice', 'check_int', 'check_real', 'check_vector']
