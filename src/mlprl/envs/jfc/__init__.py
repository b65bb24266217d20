"""Jet flow control (JFC): a jet-steered box in air, two-way coupled with the LBM, on resolution ladders.

Modules: ``params`` (typed physical/reward/observation parameters), ``reward`` (eq. 12),
``ladders`` (named grids and per-level lattice units), ``tasks`` (goal sets), ``geometry`` (box
and nozzle rasterisation over a bounding region), ``coupling`` (the fluid-box stepper),
``render`` (frames and GIFs), ``env`` (the Gymnasium environment ``mlprl/JetFlowControl-v0``).
"""
