"""Subspace (N4SID) identification of state-space models (NDT paper section IV-A, ref. [20]).

The NDT paper identifies the rope-motor transfer functions ``G_i(s)`` (eq. 2) with N4SID.  We use the
``nfoursid`` package (PO-MOESP flavour of N4SID, Verhaegen & Verdult) for the subspace step and the
least-squares estimate of (A, B, C, D); this module only shapes the data, exposes the singular values
used to choose the order, and converts the discrete model to a continuous transfer function by the
inverse of the zero-order hold (matrix logarithm of the augmented ``[[A, B], [0, I]]``, the exact
inverse of ``control.c2d(..., 'zoh')``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import control
import numpy as np
import scipy.linalg

from backend.domain.design.transfer_functions import TF, from_control
from backend.domain.runner.loop_guard import off_loop

__all__ = ["DiscreteStateSpace", "N4sidResult", "n4sid", "inverse_zoh"]


@dataclass(frozen=True)
class DiscreteStateSpace:
    """``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` at ``sample_time_s`` (SISO)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_time_s: float

    def to_control(self) -> control.StateSpace:
        return control.ss(self.A, self.B, self.C, self.D, self.sample_time_s)

    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def frequency_response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        z = np.exp(1j * np.asarray(omega_rad_s) * self.sample_time_s)
        n = self.A.shape[0]
        out = np.empty(z.size, dtype=complex)
        for i, zi in enumerate(np.atleast_1d(z)):
            out[i] = (self.C @ np.linalg.solve(zi * np.eye(n) - self.A, self.B) + self.D)[0, 0]
        return out

    def to_dict(self) -> dict[str, object]:
        return {
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
            "sample_time_s": self.sample_time_s,
        }


@dataclass(frozen=True)
class N4sidResult:
    model: DiscreteStateSpace
    singular_values: np.ndarray  # of the R32 block: a gap after the n-th value suggests order n
    continuous: TF | None

    def to_dict(self) -> dict[str, object]:
        return {
            "model": self.model.to_dict(),
            "singular_values": self.singular_values.tolist(),
            "continuous": None if self.continuous is None else self.continuous.to_dict(),
        }


def inverse_zoh(model: DiscreteStateSpace) -> control.StateSpace:
    """Continuous system whose ZOH discretisation is ``model`` (raises ValueError if none is real)."""
    n = model.A.shape[0]
    m = model.B.shape[1]
    eig = model.eigenvalues()
    if np.any(np.abs(eig) < 1e-12) or np.any((np.abs(np.imag(eig)) < 1e-12) & (np.real(eig) < 0)):
        raise ValueError("a discrete pole at z=0 or on the negative real axis has no continuous ZOH equivalent")
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = model.A
    aug[:n, n:] = model.B
    aug[n:, n:] = np.eye(m)
    log = scipy.linalg.logm(aug) / model.sample_time_s
    log = np.real_if_close(log, tol=1e6)
    if np.iscomplexobj(log):
        raise ValueError("the matrix logarithm is not real: no continuous ZOH equivalent")
    return control.ss(log[:n, :n], log[:n, n:], model.C, model.D)


def _thin_nfoursid() -> type:
    """nfoursid's ``NFourSID`` with the observability matrix decomposed by a *thin* SVD.

    nfoursid decomposes the ``(num_block_rows x N)`` observability estimate with ``np.linalg.svd``'s default
    ``full_matrices=True``, which builds an ``N x N`` right factor (2000 samples: 32 MB, ~90 % of the call)
    only for the first ``order`` rows of it to be kept.  The thin SVD gives the same leading singular triplets,
    so the identified model is the same; everything else is the library's.
    """
    from nfoursid.nfoursid import NFourSID
    from nfoursid.utils import Decomposition, Utils

    class ThinNFourSID(NFourSID):
        def _get_observability_matrix_decomposition(self) -> Decomposition:
            u_hankel = Utils.block_hankel_matrix(self.u_array, self.num_block_rows)
            y_hankel = Utils.block_hankel_matrix(self.y_array, self.num_block_rows)
            u_and_y = np.concatenate([u_hankel, y_hankel])
            observability = self.R32 @ np.linalg.pinv(self.R22) @ u_and_y
            left, sv, right = np.linalg.svd(observability, full_matrices=False)
            r = self.x_dim
            return Decomposition(left[:, :r], np.diag(sv[:r]), right[:r, :])

    return ThinNFourSID


_ThinNFourSID: type = _thin_nfoursid()


@off_loop
def n4sid(
    u: Sequence[float],
    y: Sequence[float],
    order: int,
    *,
    num_block_rows: int = 10,
    sample_time_s: float = 1.0,
    remove_mean: bool = True,
    continuous: bool = True,
) -> N4sidResult:
    """Identify an ``order``-state SISO model from input ``u`` and output ``y`` (N4SID via nfoursid).

    ``num_block_rows`` (the Hankel depth) must exceed ``order``.  With ``continuous`` the inverse-ZOH
    transfer function is returned as well (the NDT paper states its models in s).
    """
    import pandas as pd  # nfoursid's data interface

    uu = np.asarray(u, dtype=float).ravel()
    yy = np.asarray(y, dtype=float).ravel()
    if uu.size != yy.size:
        raise ValueError("u and y must have the same length")
    if not (np.all(np.isfinite(uu)) and np.all(np.isfinite(yy))):
        raise ValueError("u and y must be finite")
    if order < 1 or num_block_rows <= order:
        raise ValueError("need 1 <= order < num_block_rows")
    if uu.size < 4 * num_block_rows + 10:
        raise ValueError("too few samples for the chosen number of block rows")
    if remove_mean:
        uu = uu - uu.mean()
        yy = yy - yy.mean()
    frame = pd.DataFrame({"u": uu, "y": yy})
    ident = _ThinNFourSID(frame, output_columns=["y"], input_columns=["u"], num_block_rows=num_block_rows)
    ident.subspace_identification()
    sv = np.diag(np.asarray(ident.R32_decomposition.eigenvalues, dtype=float)).copy()
    ss, _cov = ident.system_identification(rank=order)
    model = DiscreteStateSpace(
        np.asarray(ss.a, dtype=float),
        np.asarray(ss.b, dtype=float),
        np.asarray(ss.c, dtype=float),
        np.asarray(ss.d, dtype=float),
        float(sample_time_s),
    )
    tf: TF | None = None
    if continuous:
        tf = from_control(control.tf(inverse_zoh(model)))
    return N4sidResult(model, sv, tf)
