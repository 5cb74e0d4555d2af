"""Prefix batching for training and evaluation (Eq. 14 and Section IV-B).

The networks are trained on partial and full sequences: every prefix ``p_{1..i}`` of a sequence j (i = 1…L_j)
is an input whose target is the sequence's d_j, weighted in Eq. 14 by ``γ_i / L_j`` with a logistic γ_i that
discounts early frames. Everything here is array code (no Python loops over samples): padded arrays plus masks.

* A *causal* model (LSTM, causally masked transformer) produces all prefix outputs in one pass over the full
  padded sequence: use :class:`TrainingSet` (inputs (n, T, 12), frame weights (n, T)) directly.
* A model that must see each prefix on its own gets them from :func:`prefixes` — (B, T, T, 12) for a batch of
  B sequences; build it per batch inside the jitted step (memory grows as B·T²).
* Evaluation by share of observed motion (the paper's Fig. 3; the real-data task): prefix lengths
  ``max(1, ceil(f · L))`` for f = 20/40/60/80/100 % (:func:`share_lengths`, exact integer arithmetic).
"""

from __future__ import annotations

import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho._checks import check_field_types, is_concrete, is_number
from jaxho.data.sensor import hold_last_valid

#: Shares of observed motion (percent) used for evaluation.
SHARES = (20, 40, 60, 80, 100)

__all__ = [
    "SHARES", "FrameWeightConfig", "logistic_gamma", "frame_weights", "length_mask", "TrainingSet",
    "training_set", "from_dataset", "Prefixes", "prefixes", "flatten_prefixes", "share_lengths", "share_mask",
    "share_split", "epoch_batches",
]


@dataclasses.dataclass(frozen=True)
class FrameWeightConfig:
    """Logistic frame weights of Eq. 14: γ_i = 1 / (1 + exp(−steepness · (i / L − midpoint))), i = 1…L.

    normalize: divide by L (the 1/L_j of Eq. 14), for a loss that sums the weighted errors. Off by default:
    :func:`jaxho.train.weighted_loss` applies the 1/L_j itself, and with both every sequence counted 1/L_j²
    (short motions over-weighted).
    """

    midpoint: float = 0.5
    steepness: float = 10.0
    normalize: bool = False

    def __post_init__(self):
        check_field_types(self)
        if not math.isfinite(self.midpoint):
            raise ValueError(f"midpoint must be finite, got {self.midpoint!r}")
        if not (math.isfinite(self.steepness) and self.steepness >= 0):
            raise ValueError(f"steepness must be a non-negative finite number, got {self.steepness!r}")


def _lengths(lengths, max_len: int | None = None) -> jax.Array:
    lengths = jnp.asarray(lengths)
    if lengths.ndim != 1 or not jnp.issubdtype(lengths.dtype, jnp.integer):
        raise ValueError(f"lengths must be a 1-D integer array (n,), got {lengths.dtype} {lengths.shape}")
    if is_concrete(lengths):
        if lengths.size and int(lengths.min()) < 1:
            raise ValueError("lengths must be >= 1")
        if max_len is not None and lengths.size and int(lengths.max()) > max_len:
            raise ValueError(f"lengths must be <= {max_len} (the padded length), got {int(lengths.max())}")
    return lengths


def length_mask(lengths: jax.Array, max_len: int) -> jax.Array:
    """(n, max_len) bool: frame k of sequence j is inside its length."""
    lengths = _lengths(lengths, max_len)
    return jnp.arange(max_len)[None, :] < lengths[:, None]


def logistic_gamma(cfg: FrameWeightConfig, i: jax.Array, lengths: jax.Array) -> jax.Array:
    """γ_i for prefix length i (…) of sequences of length ``lengths`` (broadcast): logistic in i / L."""
    return jax.nn.sigmoid(cfg.steepness * (i / lengths - cfg.midpoint))


def frame_weights(lengths: jax.Array, max_len: int, cfg: FrameWeightConfig = FrameWeightConfig(),
                  dtype=None) -> jax.Array:
    """Eq. 14 weights of the prefix ending at frame k (length k + 1): (n, max_len), 0 beyond each length.

    γ_{k+1} / L_j with ``cfg.normalize`` (Eq. 14's 1/L_j Σ_i γ_i), else γ_{k+1}.
    """
    lengths = _lengths(lengths, max_len)
    dtype = dtype or jnp.result_type(float)
    L = lengths[:, None].astype(dtype)
    i = jnp.arange(1, max_len + 1, dtype=dtype)[None, :]
    w = logistic_gamma(cfg, i, L)
    if cfg.normalize:
        w = w / L
    return jnp.where(length_mask(lengths, max_len), w, 0.0)


@flax.struct.dataclass
class TrainingSet:
    """Padded training data with its standardisation statistics.

    inputs: (n, T, 12) landmarks (robot frame for synthetic data), dropouts filled with the last valid frame,
      0 after ``lengths``. lengths: (n,) int. targets: (n, m) **standardised** targets.
    target_mean, target_std: (m,) to undo the standardisation; loss_weights: (m,) Eq. 14 α weights.
    input_mean, input_std: (12,) over valid frames (for models that normalise their inputs).
    frame_weights: (n, T) Eq. 14 weights of each prefix (γ_i / L_j), 0 on padding.
    """

    inputs: jax.Array
    lengths: jax.Array
    targets: jax.Array
    target_mean: jax.Array
    target_std: jax.Array
    loss_weights: jax.Array
    input_mean: jax.Array
    input_std: jax.Array
    frame_weights: jax.Array

    @property
    def mask(self) -> jax.Array:
        """(n, T) bool valid frames."""
        return jnp.arange(self.inputs.shape[1])[None, :] < self.lengths[:, None]

    @property
    def n(self) -> int:
        return self.lengths.shape[0]

    def rows(self, idx: jax.Array) -> "TrainingSet":
        """The sequences ``idx`` (B,) (per-sequence arrays indexed, statistics kept): a batch."""
        return self.replace(inputs=self.inputs[idx], lengths=self.lengths[idx], targets=self.targets[idx],
                            frame_weights=self.frame_weights[idx])

    def normalized_inputs(self) -> jax.Array:
        """(n, T, 12) inputs standardised with the stored statistics (0 on padding)."""
        x = (self.inputs - self.input_mean) / self.input_std
        return jnp.where(self.mask[..., None], x, 0.0)


def training_set(inputs: jax.Array, lengths: jax.Array, targets, fw: FrameWeightConfig = FrameWeightConfig(),
                 mask: jax.Array | None = None) -> TrainingSet:
    """Assemble a :class:`TrainingSet` from padded inputs (n, T, 12), lengths (n,) and a
    :class:`~jaxho.data.targets.Targets`. NaN frames are filled with the last valid one
    (:func:`~jaxho.data.sensor.hold_last_valid`). Input statistics over rows where ``mask`` (n,) is true.
    """
    inputs = jnp.asarray(inputs)
    if inputs.ndim != 3 or inputs.shape[-1] % 3:
        raise ValueError(f"inputs must have shape (n, T, 3k), got {inputs.shape}")
    n, T, _ = inputs.shape
    lengths = _lengths(lengths, T)
    if lengths.shape[0] != n:
        raise ValueError(f"lengths must have shape ({n},), got {lengths.shape}")
    if targets.values.shape[0] != n:
        raise ValueError(f"targets must have {n} rows, got {targets.values.shape[0]}")
    valid = length_mask(lengths, T)
    x = jax.vmap(hold_last_valid)(inputs, valid)
    x = jnp.where(valid[..., None], x, 0.0)
    rows = valid if mask is None else valid & jnp.asarray(mask)[:, None]
    w = rows[..., None].astype(x.dtype)
    count = jnp.maximum(w.sum((0, 1)), 1.0)
    finite = jnp.where(jnp.isfinite(x), x, 0.0)
    mean = (w * finite).sum((0, 1)) / count
    std = jnp.sqrt((w * (finite - mean) ** 2).sum((0, 1)) / count)
    std = jnp.where(std > 1e-6, std, 1.0)
    return TrainingSet(inputs=x, lengths=lengths, targets=targets.standardized(), target_mean=targets.mean,
                       target_std=targets.std, loss_weights=targets.weights, input_mean=mean, input_std=std,
                       frame_weights=frame_weights(lengths, T, fw, x.dtype))


def from_dataset(ds, targets, fw: FrameWeightConfig = FrameWeightConfig(), mask: jax.Array | None = None) -> TrainingSet:
    """:class:`TrainingSet` from a synthetic :class:`~jaxho.data.synthetic.HandoverDataset`: landmarks are
    brought to the robot frame (Eq. 1, c = Rᵀ l − Rᵀ t) first."""
    return training_set(ds.robot_landmarks(), ds.lengths, targets, fw, mask)


# ----------------------------------------------------------------------------------------------------------
# Explicit prefixes
# ----------------------------------------------------------------------------------------------------------
@flax.struct.dataclass
class Prefixes:
    """All prefixes of B sequences, padded: P = T prefixes per sequence, prefix i has length i + 1.

    inputs: (B, P, T, d) zero after the prefix; mask: (B, P, T) bool frames inside the prefix;
    length: (B, P) int prefix length; valid: (B, P) bool prefix exists (i < L_b);
    weights: (B, P) Eq. 14 weights (0 where not valid); seq: (B, P) int row of the sequence.
    """

    inputs: jax.Array
    mask: jax.Array
    length: jax.Array
    valid: jax.Array
    weights: jax.Array
    seq: jax.Array


def prefixes(x: jax.Array, lengths: jax.Array, fw: FrameWeightConfig = FrameWeightConfig(),
             seq: jax.Array | None = None) -> Prefixes:
    """Every prefix of every sequence: x (B, T, d), lengths (B,) → :class:`Prefixes` (B·T² memory).

    x must be finite inside the lengths: fill tracker dropouts first (:func:`jaxho.data.sensor.hold_last_valid`,
    as :func:`training_set` does); concrete inputs with NaN there raise. ``seq`` (B,) optionally names the
    dataset rows of the batch (default 0…B−1).
    """
    x = jnp.asarray(x)
    if x.ndim != 3:
        raise ValueError(f"x must have shape (B, T, d), got {x.shape}")
    B, T, _ = x.shape
    lengths = _lengths(lengths, T)
    if lengths.shape[0] != B:
        raise ValueError(f"lengths must have shape ({B},), got {lengths.shape}")
    if is_concrete(x) and is_concrete(lengths):
        inside_len = np.arange(T)[None, :] < np.asarray(lengths)[:, None]
        if not np.all(np.isfinite(np.asarray(x))[inside_len]):
            raise ValueError("x contains NaN or inf inside the lengths: fill dropouts first "
                             "(jaxho.data.sensor.hold_last_valid)")
    k = jnp.arange(T)
    inside = (k[None, :] <= k[:, None])[None]  # (1, P, T): frame k in prefix i
    valid = length_mask(lengths, T)  # (B, P)
    mask = inside & valid[:, :, None]
    inputs = jnp.where(mask[..., None], x[:, None, :, :], 0.0)
    rows = jnp.arange(B) if seq is None else jnp.asarray(seq)
    return Prefixes(inputs=inputs, mask=mask, length=jnp.broadcast_to(k + 1, (B, T)).astype(jnp.int32),
                    valid=valid, weights=frame_weights(lengths, T, fw, x.dtype),
                    seq=jnp.broadcast_to(rows[:, None], (B, T)))


def flatten_prefixes(p: Prefixes) -> Prefixes:
    """Merge the (B, P) axes of :class:`Prefixes` into one (B·P) axis."""
    return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), p)


# ----------------------------------------------------------------------------------------------------------
# Splits by share of observed motion
# ----------------------------------------------------------------------------------------------------------
def share_lengths(lengths: jax.Array, shares: tuple[int, ...] = SHARES) -> jax.Array:
    """Prefix lengths max(1, ceil(share/100 · L)) for each share (integer percent): (n,) → (n, S).

    Integer arithmetic, so it equals the real-data task's ``max(1, ceil(f · n))`` exactly.
    """
    lengths = _lengths(lengths)
    if not isinstance(shares, (tuple, list, np.ndarray)) or np.ndim(shares) != 1:
        raise ValueError(f"shares must be integer percentages in (0, 100], as a sequence, got {shares!r}")
    for s in shares:
        if not is_number(s) or not np.isfinite(s) or int(s) != s or not 0 < s <= 100:
            raise ValueError(f"shares must be integer percentages in (0, 100], got {shares!r}")
    lengths = lengths.astype(jnp.promote_types(lengths.dtype, jnp.int32))  # int8 · 100 would overflow
    p = jnp.asarray(shares, lengths.dtype)
    return jnp.maximum(1, (lengths[:, None] * p[None, :] + 99) // 100)


def share_mask(lengths: jax.Array, max_len: int, shares: tuple[int, ...] = SHARES) -> jax.Array:
    """(S, n, max_len) bool: frames observed at each share."""
    sl = share_lengths(_lengths(lengths, max_len), shares)  # (n, S)
    return jnp.arange(max_len)[None, None, :] < sl.T[:, :, None]


def share_split(x: jax.Array, lengths: jax.Array, share: int) -> tuple[jax.Array, jax.Array]:
    """The first ``share`` % of each sequence: x (n, T, d) zeroed after it, and its lengths (n,)."""
    x = jnp.asarray(x)
    if x.ndim != 3:
        raise ValueError(f"x must have shape (n, T, d), got {x.shape}")
    sl = share_lengths(_lengths(lengths, x.shape[1]), (share,))[:, 0]
    keep = jnp.arange(x.shape[1])[None, :] < sl[:, None]
    return jnp.where(keep[..., None], x, 0.0), sl


# ----------------------------------------------------------------------------------------------------------
# Batches
# ----------------------------------------------------------------------------------------------------------
def epoch_batches(key: jax.Array, n: int, batch_size: int) -> jax.Array:
    """A random permutation of 0…n−1 cut into full batches: (n // batch_size, batch_size) int32.

    The last n mod batch_size rows of the permutation are dropped (they change every epoch).
    """
    if not is_number(n, integer=True) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    if not is_number(batch_size, integer=True) or not 1 <= batch_size <= n:
        raise ValueError(f"batch_size must be an int in [1, n={n}], got {batch_size!r}")
    nb = n // batch_size
    return jax.random.permutation(key, n)[: nb * batch_size].reshape(nb, batch_size).astype(jnp.int32)
