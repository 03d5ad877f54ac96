"""The paper's experiments.

``python -m deformable_sim.experiments {gravity,force,refinement} --out DIR``.
"""
