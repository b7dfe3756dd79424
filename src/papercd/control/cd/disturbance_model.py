"""A CD disturbance estimator: one Kalman filter per spatial mode of a static-plus-drift disturbance model.

The disturbance model is ``d_k = s + w_k``: a static profile ``s`` with a
diffuse prior (nothing known beforehand) and a stationary first-order drift
``w_{k+1} = phi w_k + e_k`` with innovation covariance ``Q`` (M x M), seen
through white noise of variance ``r`` per bin. ``Q`` and ``r I`` share
eigenvectors ``v_i``, so the optimal (Kalman) filter of the whole profile is
one two-state filter per eigenvector, on ``z = s + w`` (what the profile
shows) and ``w`` (the drift, which reverts to 0 at rate ``phi``):

``z_{k+1} = z_k + (phi - 1) w_k + e_k``, ``w_{k+1} = phi w_k + e_k``,
observation ``z_k + v_k``.

The diffuse start is exact: after the first observation ``Var z = r``,
``Cov(z, w) = 0``, ``Var w = q_i / (1 - phi^2)``. A mode without drift
(``q_i = 0``) is averaged over every observation (gain ``1 / n``); a mode
that drifts much against the noise follows it (gain near 1). This is what one
exponential filter on the whole profile cannot do.

:func:`kalman_predict_cov` and :func:`kalman_update_cov` are the covariance
recursion, shared with the performance bound
(:func:`papercd.analysis.cd_performance.unpredictable_variance`), which is
this filter's prediction error.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ModalKalman", "kalman_predict_cov", "kalman_update_cov"]


def kalman_predict_cov(p: tuple[np.ndarray, np.ndarray, np.ndarray], q: np.ndarray,
                       phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One scan's time update of the per-mode covariances ``(P_zz, P_zw, P_ww)``.

    Parameters
    ----------
    p : tuple of numpy.ndarray
        ``(P_zz, P_zw, P_ww)``, one value per mode.
    q : numpy.ndarray
        The drift's innovation variance of each mode.
    phi : float
        The drift's AR(1) coefficient per scan.

    Returns
    -------
    tuple of numpy.ndarray
        The predicted ``(P_zz, P_zw, P_ww)``.
    """
    pzz, pzw, pww = p
    a = phi - 1.0
    return (pzz + 2.0 * a * pzw + a * a * pww + q, phi * pzw + a * phi * pww + q, phi * phi * pww + q)


def kalman_update_cov(p: tuple[np.ndarray, np.ndarray, np.ndarray], r: float
                      ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray, np.ndarray]:
    """The measurement update of ``(P_zz, P_zw, P_ww)`` by an observation of ``z`` with noise variance ``r``.

    Parameters
    ----------
    p : tuple of numpy.ndarray
        The predicted ``(P_zz, P_zw, P_ww)``, one value per mode.
    r : float
        The observation's noise variance.

    Returns
    -------
    covariances, gain_z, gain_w
        The updated covariances and the Kalman gains of ``z`` and ``w``
        (0 where the prediction is already exact and ``r = 0``).
    """
    mzz, mzw, mww = p
    s = mzz + r
    ok = s > 0
    inv = np.where(ok, 1.0 / np.where(ok, s, 1.0), 0.0)
    kz, kw = mzz * inv, mzw * inv
    # r / s rather than 1 - k: no cancellation when the prediction is far less certain than the noise
    return (np.where(ok, mzz * r * inv, 0.0), np.where(ok, mzw * r * inv, 0.0), mww - mzw * kw), kz, kw


class ModalKalman:
    """The Kalman filter of a static-plus-drift CD disturbance (module docstring), time-varying from a diffuse start.

    Parameters
    ----------
    innovation_covariance : array_like (M, M) or None
        ``Q``, the drift's innovation per scan (None: no drift, a static disturbance).
    phi : float
        The drift's AR(1) coefficient per scan, in ``[0, 1]``.
    noise_std : float
        White measurement noise per bin (``>= 0``).
    n_bins : int
        ``M`` (needed without drift).
    modes : tuple of numpy.ndarray, optional
        ``(eigenvalues, eigenvectors)`` of ``Q`` when already known (skips the decomposition).
    """

    def __init__(self, innovation_covariance: Any, phi: float, noise_std: float, n_bins: int, *,
                 modes: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        if not (math.isfinite(phi) and 0.0 <= phi <= 1.0):
            raise ValueError(f"phi must be in [0, 1], got {phi!r}")
        if not (math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
        m = int(n_bins)
        if innovation_covariance is None:
            self.q, self.vectors = np.zeros(m), None
        elif modes is not None:
            self.q, self.vectors = np.maximum(np.asarray(modes[0], dtype=float), 0.0), np.asarray(modes[1])
        else:
            qm = np.asarray(innovation_covariance, dtype=float)
            if qm.shape != (m, m) or not np.all(np.isfinite(qm)):
                raise ValueError(f"innovation_covariance must be a finite ({m}, {m}) matrix, got shape {qm.shape}")
            q, v = np.linalg.eigh(0.5 * (qm + qm.T))
            self.q, self.vectors = np.maximum(q, 0.0), v
        self.phi, self.r, self.n_bins = float(phi), float(noise_std) ** 2, m
        self.stationary = self.q / (1.0 - self.phi ** 2) if self.phi < 1.0 else np.zeros(m)
        self.reset()

    def reset(self) -> None:
        """Forget every observation (the diffuse start)."""
        self._z: np.ndarray | None = None
        self._w = np.zeros(self.n_bins)
        self._p = (np.zeros(self.n_bins), np.zeros(self.n_bins), self.stationary.copy())

    def _modes(self, x: np.ndarray) -> np.ndarray:
        return x if self.vectors is None else self.vectors.T @ x

    def _bins(self, x: np.ndarray) -> np.ndarray:
        return x if self.vectors is None else self.vectors @ x

    def update(self, observation: Any) -> None:
        """Advance one scan and take in the scan's observation of the disturbance (M,)."""
        xi = self._modes(np.asarray(observation, dtype=float))
        if self._z is None:
            self._z, self._w = xi.copy(), np.zeros(self.n_bins)
            self._p = (np.full(self.n_bins, self.r), np.zeros(self.n_bins), self.stationary.copy())
            return
        zm, wm = self._z + (self.phi - 1.0) * self._w, self.phi * self._w
        self._p, kz, kw = kalman_update_cov(kalman_predict_cov(self._p, self.q, self.phi), self.r)
        nu = xi - zm
        self._z, self._w = zm + kz * nu, wm + kw * nu

    def hold(self) -> None:
        """Advance one scan without an observation (a held, non-finite scan)."""
        if self._z is None:
            return
        self._z, self._w = self._z + (self.phi - 1.0) * self._w, self.phi * self._w
        self._p = kalman_predict_cov(self._p, self.q, self.phi)

    def predict(self, ahead: Any) -> np.ndarray:
        """The disturbance estimated ``ahead`` scans after the last observation, one row per entry (len, M)."""
        p = np.atleast_1d(np.asarray(ahead, dtype=float))
        if self._z is None:
            return np.zeros((p.size, self.n_bins))
        # z_{k+p} = s + w_{k+p}: E = z_hat + (phi^p - 1) w_hat
        modes = self._z[None, :] + (self.phi ** p[:, None] - 1.0) * self._w[None, :]
        return modes if self.vectors is None else modes @ self.vectors.T

    @property
    def started(self) -> bool:
        """Whether an observation has been taken in."""
        return self._z is not None

    def state(self) -> dict[str, Any]:
        """The filter's state (estimates and covariances) as arrays."""
        return {"z": None if self._z is None else self._z.copy(), "w": self._w.copy(),
                "p": [a.copy() for a in self._p]}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`."""
        self._z = None if state["z"] is None else np.array(state["z"], dtype=float)
        self._w = np.array(state["w"], dtype=float)
        self._p = tuple(np.array(a, dtype=float) for a in state["p"])
