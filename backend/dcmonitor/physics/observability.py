"""Local observability of the linearised model (model.md §5; paper §10.3).

With ``C = [1, 0, 0(, 0)]`` (only the armature current is measured), the
observability matrix of the Jacobian ``A`` at an operating point is::

    O = [C; C A; C A^2; ...]      (n x n, rows as in python-control's ``obsv``)

It has full rank 3 whenever the armature current is non-zero; at ``ia = 0``
speed and temperature decouple from the current and the rank drops to 2, so the
filter runs open loop on its model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.physics.model import jacobian
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]


def observability_matrix(a: FloatArray, c: FloatArray) -> FloatArray:
    """Stack ``C, C A, ..., C A^(n-1)`` for an ``(n, n)`` ``A`` and ``(1, n)`` ``C``."""
    n = a.shape[0]
    rows = [c]
    for _ in range(n - 1):
        rows.append(rows[-1] @ a)
    return np.vstack(rows)


@dataclass(frozen=True)
class Observability:
    """Observability of the state at one operating point.

    ``smallest_singular_value`` is of the observability matrix with its columns
    scaled by ``state_scale`` (A, rad/s, K, N*m), so that it compares the
    directions in physical units rather than in raw SI magnitudes.
    """

    matrix: FloatArray
    rank: int
    smallest_singular_value: float

    @property
    def full_rank(self) -> bool:
        return self.rank == int(self.matrix.shape[0])


DEFAULT_STATE_SCALE = np.array([1.0, 100.0, 100.0, 10.0])


def observability(
    x: FloatArray,
    p: MotorParameters,
    state_scale: FloatArray | None = None,
    rtol: float | None = None,
) -> Observability:
    """Observability matrix, numerical rank and smallest singular value at state ``x``.

    Parameters
    ----------
    x : (3,) or (4,) array, ``[ia (A), omega (rad/s), theta (K)(, TL (N*m))]``.
    p : MotorParameters
    state_scale : (n,) array, typical magnitude of each state (defaults: 1 A,
        100 rad/s, 100 K, 10 N*m); the columns of O are multiplied by it.
    rtol : float, singular values below ``rtol`` times the largest count as zero
        (default ``n * eps``, numpy's ``matrix_rank`` rule).

    Examples
    --------
    >>> import numpy as np
    >>> observability(np.array([7.75, 86.0, 50.0]), MotorParameters()).rank
    3
    >>> observability(np.array([0.0, 86.0, 50.0]), MotorParameters()).rank
    2
    """
    n = x.shape[0]
    scale = (DEFAULT_STATE_SCALE if state_scale is None else state_scale)[:n]
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    o = observability_matrix(jacobian(x, p), c)
    sv = np.linalg.svd(o * scale[np.newaxis, :], compute_uv=False)
    tol = (n * np.finfo(np.float64).eps if rtol is None else rtol) * sv[0]
    rank = int(np.sum(sv > tol))
    return Observability(matrix=o, rank=rank, smallest_singular_value=float(sv[-1]))
