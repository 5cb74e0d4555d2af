"""Human-to-robot pose mapping (the second seed paper): a kinematic human tracked by a simulated HTC Vive,
LfD / LfDr / hybrid demonstration pairs for a Baxter arm, the hierarchical RNN-LSTM architectures A and B
and their single-RNN / single-ANN baselines, hierarchical training and the paper's metrics.

Modules: :mod:`human` (kinematic human), :mod:`tracking` (Vive devices → 28-value inputs), :mod:`networks`
(components and architectures).
"""

from jaxho.mimic import human, networks, tracking

__all__ = ["human", "networks", "tracking"]
