"""Human-to-robot pose mapping (the second seed paper) on Baxter's right arm.

A kinematic human (:mod:`human`) performs table-tennis strokes and free motions (:mod:`motions`) tracked by a
simulated HTC Vive (:mod:`tracking`: headset, two controllers, a wrist tracker → 28-value inputs); the hand
pose is retargeted to Baxter with a human-like elbow (:mod:`retarget`); demonstration pairs are collected by
LfD, LfDr and hybrid, each with its simulated errors (:mod:`demos`); the hierarchical RNN-LSTM architectures
A and B and the single RNN / ANN baselines (:mod:`networks`) are trained hierarchically, vmapped over networks
(:mod:`train`), and scored with the paper's Eqs. 12-14 and task metrics (:mod:`metrics`). :mod:`demo` (the
``jaxho mimic-demo`` command, not imported here) streams a new person's rally through the shipped mapping.
"""

from jaxho.mimic import demos, human, metrics, motions, networks, retarget, tracking, train

__all__ = ["demos", "human", "metrics", "motions", "networks", "retarget", "tracking", "train"]
