"""Continuous calibration of the whole array from the parity vector.

Model. Sensor i's measurement in acceleration units is ``m_i = f_i / Kh_i``; with the true
scale factor ``K_i = Kh_i (1 + e_i)`` and a bias ``b_i``::

    m_i = (1 + e_i) h_i.a + b_i + n_i        so   m = H a + diag(H a) e + b + n

and, since ``V H = 0``, the parity vector is free of the specific force::

    p = V m = V diag(H a) e + V b + V n                                       (1)

linear in the relative scale-factor errors e and the biases b. ``H a`` is replaced by
``u = H a_hat = (I - W) m``, the healthy set's own least-squares fit (the error made is of
second order in e, and the noise of u is independent of that of p because the two are
orthogonal projections of the same white noise). With unequal noise everything is done on the
whitened quantities ``m_i / sigma_i``, ``h_i / sigma_i``.

What is not observable. ``e = c (1, ..., 1)`` gives ``V diag(H a) 1 = V H a = 0``: a drift
common to every sensor never shows in the parity vector, whatever the flight. It is anchored
here by a stated choice: **the mean relative error over the anchor set (the sensors healthy
now) is zero**; every reported error and standard deviation is that of ``e_i - mean_A(e)``.
With poor excitation more directions are invisible (an axis that sees no specific force, or a
group of sensors that only ever sees one direction): the filter keeps its prior there, so the
reported standard deviation stays large and honest. ``b`` in the range of H is invisible too.

Estimator. A Kalman filter on ``x = [e, d, b]`` (d: drift rates of e, so that a linear drift is
carried across coasts, which a random walk on e would not do honestly) with random-walk process
noise on each. Per sample only the moments ``sum m`` and ``sum m m^T`` of the healthy
measurements are accumulated (O(n^2), no inversion); each block (1 s by default) then gives the
information of eq. (1) in closed form::

    u = P m, r = W m (P = I - W)             sum u u^T = P M2 P,   sum u r^T = P M2 W
    J_ee = W o (P M2 P)    J_eb = diag(P M1) W    J_bb = N W    y_e = diag(P M2 W)   y_b = W M1

(``o`` the element-wise product). Before a block is used it must pass two chi-square tests: the
data must fit model (1) at all (a noise burst, spikes or an unmodelled fault fail), and its
innovation must agree with the prediction (a scale-factor *step* fails: that is a fault for
the diagnosis, not a drift to track). Blocks wait ``delay_blocks`` before being applied, and
the pipeline closes the gate while a fault is being isolated, which throws the waiting blocks
away: the samples just before a detection never reach the calibration.

Proposals. When a sensor's anchored error is significant (``|e| >= z std``), well known
(``std <= max``) and large enough to matter, a new scale factor ``Kh_i (1 + e_i)`` is proposed,
at most once per ``propose_interval_s`` per sensor. Applying it is the caller's decision
(`rebase`).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray
from fdir.observability import ObservabilityConfig, ObservabilityReport, assess
from fdir.validation import positive_float

logger = logging.getLogger(__name__)

__all__ = [
    "ArrayCalConfig",
    "ArrayCalEstimate",
    "ArrayCalibrator",
    "BlockRejection",
    "ScaleFactorProposal",
]

BoolArray = npt.NDArray[np.bool_]

#: Internal units of the state: ppm for e, ppm/h for d, mm/s^2 for b.
_E_UNIT = 1e-6
_D_UNIT = 1e-6 / 3600.0
_B_UNIT = 1e-3
#: Relative eigenvalue floor when inverting a block's (Jacobi-scaled) information.
_RCOND = 1e-10


def _check(name: str, value: float, lo: float, hi: float, lo_open: bool = True) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ConfigurationError(f"{name}: {value!r} outside {bracket}{lo:g}, {hi:g}]")


def _chi2_z(value: float, dof: int) -> float:
    """Normal deviate of a chi-square value (Wilson-Hilferty: (X/k)^(1/3) is nearly normal)."""
    if dof < 1:
        return 0.0
    v = 2.0 / (9.0 * dof)
    cube = (max(value, 0.0) / dof) ** (1.0 / 3.0)
    return float((cube - (1.0 - v)) / math.sqrt(v))


@dataclass(frozen=True)
class ArrayCalConfig:
    """Options of the continuous array calibration.

    Parameters
    ----------
    rate_hz : float
        Sample rate.
    block_s : float
        Length of an information block, s.
    delay_blocks : int
        Blocks held back before use (thrown away when the gate closes).
    prior_scale_std : float
        Prior standard deviation of each relative scale-factor error.
    prior_drift_std : float
        Prior standard deviation of each drift rate, per hour.
    prior_bias_std : float
        Prior standard deviation of each bias, m/s^2.
    scale_noise : float
        Random walk of e, per sqrt(hour) (standard deviation after one hour).
    drift_noise : float
        Random walk of the drift rates, per hour per sqrt(hour).
    bias_noise : float
        Random walk of the biases, m/s^2 per sqrt(hour).
    fit_bias : bool
        Estimate the biases with the scale factors (recommended: a bias otherwise leaks into
        e as ``b / u`` during a burn).
    gate_z : float
        A block is rejected when either chi-square test is beyond this normal deviate
        (Wilson-Hilferty transform; 5.5 is a false rejection about once in 2e7 blocks).
    propose_z : float
        A proposal needs ``|e| >= propose_z * std``.
    propose_max_std : float
        A proposal needs ``std <= propose_max_std``.
    propose_min_change : float
        A proposal needs ``|e| >= propose_min_change``.
    propose_interval_s : float
        At most one proposal per sensor in this many seconds.
    excitation_tau_s : float
        Memory of the excitation monitor, s.
    """

    rate_hz: float = 200.0
    block_s: float = 1.0
    delay_blocks: int = 2
    prior_scale_std: float = 1e-4
    prior_drift_std: float = 100e-6
    prior_bias_std: float = 5e-3
    scale_noise: float = 1e-6
    drift_noise: float = 10e-6
    bias_noise: float = 1e-4
    fit_bias: bool = True
    gate_z: float = 5.5
    propose_z: float = 4.0
    propose_max_std: float = 20e-6
    propose_min_change: float = 30e-6
    propose_interval_s: float = 300.0
    excitation_tau_s: float = 600.0

    def __post_init__(self) -> None:
        _check("rate_hz", self.rate_hz, 0.0, 100_000.0)
        _check("block_s", self.block_s, 0.0, 600.0)
        if self.block_samples < 4:
            raise ConfigurationError(
                f"block_s: {self.block_s!r} s is {self.block_samples} samples, at least 4 needed"
            )
        if not (isinstance(self.delay_blocks, int) and 0 <= self.delay_blocks <= 100):
            raise ConfigurationError(f"delay_blocks: {self.delay_blocks!r} outside [0, 100]")
        _check("prior_scale_std", self.prior_scale_std, 0.0, 0.5)
        _check("prior_drift_std", self.prior_drift_std, 0.0, 0.5)
        _check("prior_bias_std", self.prior_bias_std, 0.0, 1e3)
        _check("scale_noise", self.scale_noise, 0.0, 0.5, lo_open=False)
        _check("drift_noise", self.drift_noise, 0.0, 0.5, lo_open=False)
        _check("bias_noise", self.bias_noise, 0.0, 1e3, lo_open=False)
        _check("gate_z", self.gate_z, 0.0, 1e6)
        _check("propose_z", self.propose_z, 0.0, 1e6, lo_open=False)
        _check("propose_max_std", self.propose_max_std, 0.0, 0.5)
        _check("propose_min_change", self.propose_min_change, 0.0, 0.5, lo_open=False)
        _check("propose_interval_s", self.propose_interval_s, 0.0, 1e9, lo_open=False)
        _check("excitation_tau_s", self.excitation_tau_s, 0.0, 1e9)

    @property
    def block_samples(self) -> int:
        """Samples per block."""
        return round(self.block_s * self.rate_hz)


@dataclass(frozen=True)
class ScaleFactorProposal:
    """A new scale factor proposed by the continuous calibration.

    Attributes
    ----------
    sensor : int
        Index of the sensor.
    t : float
        Time of the proposal, s.
    k_old, k_new : float
        Believed and proposed scale factors.
    rel_change : float
        ``k_new / k_old - 1`` (the anchored estimate of e).
    rel_std : float
        Its standard deviation (the confidence).
    """

    sensor: int
    t: float
    k_old: float
    k_new: float
    rel_change: float
    rel_std: float


@dataclass(frozen=True)
class BlockRejection:
    """A block of samples the calibration refused to use, and why."""

    t: float
    samples: int
    reason: str


@dataclass(frozen=True)
class ArrayCalEstimate:
    """The calibration's current belief (common mode removed over the anchor set).

    Attributes
    ----------
    t : float
        Time of the last block used (NaN before any).
    scale_error : ndarray, shape (n,)
        ``e_i - mean_A(e)``: relative error of each believed scale factor.
    scale_std : ndarray, shape (n,)
        Its standard deviation.
    drift : ndarray, shape (n,)
        Drift rate of ``e_i - mean_A(e)``, per hour.
    drift_std : ndarray, shape (n,)
        Its standard deviation, per hour.
    bias : ndarray, shape (n,)
        Estimated biases, m/s^2 (only their parity-space part is observable).
    scale_correlation : ndarray, shape (n, n)
        Correlation matrix of ``scale_error``.
    excitation_rms : ndarray, shape (n,)
        RMS of the specific force along each sensor axis about its mean, over the monitor's
        memory, m/s^2.
    anchor : tuple of int
        The anchor set A (mean error zero over it).
    blocks_used, blocks_rejected : int
        Counters.
    """

    t: float
    scale_error: FloatArray
    scale_std: FloatArray
    drift: FloatArray
    drift_std: FloatArray
    bias: FloatArray
    scale_correlation: FloatArray
    excitation_rms: FloatArray
    anchor: tuple[int, ...]
    blocks_used: int
    blocks_rejected: int


@dataclass
class _Block:
    """Moments of the whitened healthy measurements over one block (fixed healthy set)."""

    idx: npt.NDArray[np.intp]
    key: bytes
    n: int
    tsum: float
    m1: FloatArray
    m2: FloatArray
    info: tuple[FloatArray, FloatArray, float] | None = None


@dataclass(frozen=True)
class _Geometry:
    """Precomputed matrices of one healthy set (whitened)."""

    idx: npt.NDArray[np.intp]
    inv_sigma: FloatArray  # (g,)
    w: FloatArray  # (g, g)  W~ = I - H~ (H~^T H~)^-1 H~^T
    p: FloatArray  # (g, g)  I - W~
    pinv: FloatArray  # (3, g)  (H~^T H~)^-1 H~^T : a_hat = pinv m~
    dof: int  # g - 3


class ArrayCalibrator:
    """Kalman filter on the relative scale-factor errors of every sensor (see module doc).

    Parameters
    ----------
    array : SensorArray
        The layout.
    scale_factors : array_like, shape (n,)
        The believed scale factors ``Kh`` (kept up to date through `rebase`).
    noise_sigma : float or array_like of shape (n,)
        Noise sigma of each measurement ``m_i``, m/s^2.
    config : ArrayCalConfig, optional
        Options.
    """

    def __init__(
        self,
        array: SensorArray,
        scale_factors: npt.ArrayLike,
        noise_sigma: float | npt.ArrayLike,
        config: ArrayCalConfig | None = None,
    ) -> None:
        self.array = array
        n = array.n
        self.n = n
        self.config = cfg = config if config is not None else ArrayCalConfig()
        kh = np.array(scale_factors, dtype=np.float64).reshape(-1)
        if kh.shape != (n,):
            raise ConfigurationError(f"scale_factors: expected {n} values, got {kh.shape[0]}")
        if not np.all(np.isfinite(kh) & (kh > 0.0)):
            raise ConfigurationError(f"scale_factors: {kh.tolist()} must be finite and > 0")
        sig = np.array(np.broadcast_to(np.asarray(noise_sigma, dtype=np.float64), (n,)))
        if not np.all(np.isfinite(sig) & (sig > 0.0)):
            raise ConfigurationError(f"noise_sigma: {sig.tolist()} must be finite and > 0")
        self.scale_factors = kh
        self.sigma = sig
        self._fit_bias = cfg.fit_bias
        self._ns = 3 * n if cfg.fit_bias else 2 * n
        self._geometries: dict[bytes, _Geometry] = {}
        self._bs = cfg.block_samples
        self._buf = np.zeros((self._bs, n))
        self._open_n = 0
        self._open_tsum = 0.0
        self._open_key: bytes | None = None
        self._open_geo: _Geometry | None = None
        self._pending: deque[_Block] = deque()
        self.rejections: deque[BlockRejection] = deque(maxlen=32)
        self.blocks_used = 0
        self.blocks_rejected = 0
        #: Normal deviates of the last block's two tests (fit, innovation).
        self.last_z = (math.nan, math.nan)
        #: Called after every block the filter applies, with that block's proposals (which
        #: then are not returned by `update` / `update_many`): the same moments in both.
        self.on_block: Callable[[list[ScaleFactorProposal]], None] | None = None
        self._t_last_proposal = np.full(n, -math.inf)
        # Excitation monitor: discounted moments of a_hat (3,), (3, 3) and their weight.
        self._ex_n = 0.0
        self._ex_a1 = np.zeros(3)
        self._ex_a2 = np.zeros((3, 3))
        self._ex_t = math.nan
        self._obs_info = np.zeros((2 * n, 2 * n) if cfg.fit_bias else (n, n))
        self._obs_t = math.nan
        self._anchor = np.arange(n)
        self._init_state()

    # -- state ----------------------------------------------------------------------------

    def _init_state(self) -> None:
        cfg, n = self.config, self.n
        self._x = np.zeros(self._ns)
        var = np.empty(self._ns)
        var[:n] = (cfg.prior_scale_std / _E_UNIT) ** 2
        var[n : 2 * n] = (cfg.prior_drift_std / 3600.0 / _D_UNIT) ** 2
        if self._fit_bias:
            var[2 * n :] = (cfg.prior_bias_std / _B_UNIT) ** 2
        self._p = np.diag(var)
        self._t = math.nan

    def _prior_sensor(self, j: int, scale_std: float | None, weights: FloatArray | None) -> None:
        """Sensor j freshly calibrated against the others: its error is theirs plus noise.

        ``e_j = c . e + nu`` and ``d_j = c . d + nu_d``: a recalibration against the healthy
        set ties the sensor to the level of its reference, not to zero. ``c`` are the weights
        of the reference (sum 1, zero at j; uniform over the other sensors of the anchor set
        by default), ``nu ~ N(0, scale_std^2)``, ``nu_d`` from the drift prior; the bias is
        reset to its prior.
        """
        cfg, n = self.config, self.n
        if weights is None:
            others = [int(k) for k in self._anchor if int(k) != j] or [
                k for k in range(n) if k != j
            ]
            c = np.zeros(n)
            c[others] = 1.0 / len(others)
        else:
            c = weights
        t_mat = np.eye(self._ns)
        for row in (j, n + j):
            t_mat[row, :] = 0.0
            base = row - j
            t_mat[row, base : base + n] = c
        noise = np.zeros(self._ns)
        noise[j] = ((scale_std if scale_std is not None else cfg.prior_scale_std) / _E_UNIT) ** 2
        noise[n + j] = (cfg.prior_drift_std / _E_UNIT) ** 2
        if self._fit_bias:
            b = 2 * n + j
            t_mat[b, :] = 0.0
            noise[b] = (cfg.prior_bias_std / _B_UNIT) ** 2
        self._x = t_mat @ self._x
        self._p = t_mat @ self._p @ t_mat.T + np.diag(noise)
        self._obs_info[j, :] = 0.0
        self._obs_info[:, j] = 0.0

    def _geometry(self, key: bytes, mask: BoolArray) -> _Geometry:
        geo = self._geometries.get(key)
        if geo is None:
            idx = np.flatnonzero(mask)
            inv_sigma = 1.0 / self.sigma[idx]
            hw = self.array.H[idx] * inv_sigma[:, None]
            normal_inv = np.linalg.inv(hw.T @ hw)
            pinv = normal_inv @ hw.T
            p = hw @ pinv
            w = np.eye(idx.size) - p
            geo = _Geometry(idx, inv_sigma, w, p, pinv, idx.size - 3)
            self._geometries[key] = geo
        return geo

    # -- samples ----------------------------------------------------------------------------

    def update(
        self, t: float, m: FloatArray, healthy: BoolArray, gate: bool = True
    ) -> list[ScaleFactorProposal]:
        """One sample.

        Parameters
        ----------
        t : float
            Time, s (increasing).
        m : ndarray, shape (n,)
            Measurements ``f / Kh`` in m/s^2 (values outside ``healthy`` are ignored).
        healthy : ndarray of bool, shape (n,)
            Sensors healthy in this sample (the pipeline's healthy set G).
        gate : bool
            False while a fault is being isolated: the current and the waiting blocks are
            thrown away and nothing is learnt.

        Returns
        -------
        list of ScaleFactorProposal
            New proposals (normally empty; only at the end of a block).
        """
        if not gate:
            if self._open_n or self._pending:
                self._drop("gate closed")
            return []
        key = healthy.tobytes()
        out: list[ScaleFactorProposal] = []
        if key != self._open_key:
            out = self._open(key, healthy)
            if self._open_key is None:
                return out
        k = self._open_n
        # O(1): one row into the block's fixed buffer; the moments are taken at its end.
        self._buf[k] = m
        self._open_n = k + 1
        self._open_tsum += t
        if k + 1 >= self._bs:
            out += self._close_block()
        return out

    def update_many(
        self,
        t: npt.ArrayLike,
        m: npt.ArrayLike,
        healthy: npt.ArrayLike | None = None,
        gate: npt.ArrayLike | None = None,
    ) -> list[ScaleFactorProposal]:
        """Many samples at once: exactly `update` on each, with the copies done per block.

        Parameters
        ----------
        t : array_like, shape (N,)
        m : array_like, shape (N, n)
        healthy : array_like of bool, shape (N, n) or (n,), optional (all healthy)
        gate : array_like of bool, shape (N,), optional (always open)
        """
        ta = np.asarray(t, dtype=np.float64).reshape(-1)
        ma = np.asarray(m, dtype=np.float64)
        count = ta.size
        if ma.shape != (count, self.n):
            raise ConfigurationError(f"m: expected shape ({count}, {self.n}), got {ma.shape}")
        if healthy is None:
            ha = np.ones((count, self.n), dtype=bool)
        else:
            ha = np.broadcast_to(np.asarray(healthy, dtype=bool), (count, self.n))
        ga = np.ones(count, dtype=bool) if gate is None else np.asarray(gate, dtype=bool)
        if ga.shape != (count,):
            raise ConfigurationError(f"gate: expected shape ({count},), got {ga.shape}")
        out: list[ScaleFactorProposal] = []
        i = 0
        while i < count:
            if not ga[i] or self._open_key is None or ha[i].tobytes() != self._open_key:
                out += self.update(float(ta[i]), ma[i], np.ascontiguousarray(ha[i]), bool(ga[i]))
                i += 1
                continue
            # A run of samples with the same set and an open gate, up to the block's end.
            j = min(count, i + self._bs - self._open_n)
            seg_ok = ga[i:j] & np.all(ha[i:j] == ha[i], axis=1)
            if not np.all(seg_ok):
                j = i + int(np.argmin(seg_ok))
            k = self._open_n
            self._buf[k : k + j - i] = ma[i:j]
            self._open_n = k + j - i
            for tv in ta[i:j].tolist():  # the same order of additions as `update`
                self._open_tsum += tv
            if self._open_n >= self._bs:
                out += self._close_block()
            i = j
        return out

    def _open(self, key: bytes, healthy: BoolArray) -> list[ScaleFactorProposal]:
        """Close the open block (other healthy set) and open one for ``healthy``."""
        out = self._close_block() if self._open_key is not None else []
        self._open_key = None
        if healthy.shape != (self.n,) or int(np.count_nonzero(healthy)) < 4:
            return out
        self._open_geo = self._geometry(key, healthy)
        self._open_key = key
        return out

    def _drop(self, reason: str) -> None:
        """Throw away the open block and the waiting ones."""
        lost = sum(b.n for b in self._pending) + self._open_n
        if lost:
            logger.debug("calibration: %d samples dropped (%s)", lost, reason)
        self._open_n = 0
        self._open_tsum = 0.0
        self._pending.clear()

    def _close_block(self) -> list[ScaleFactorProposal]:
        count, tsum = self._open_n, self._open_tsum
        self._open_n, self._open_tsum = 0, 0.0
        geo = self._open_geo
        if geo is None or count < max(4, self._bs // 2):
            return []
        # Whitened moments of the healthy columns: M1 = sum m~, M2 = sum m~ m~^T.
        x = self._buf[:count, geo.idx] * geo.inv_sigma
        blk = _Block(geo.idx, self._open_key or b"", count, tsum, np.sum(x, axis=0), x.T @ x)
        if not (np.all(np.isfinite(blk.m2)) and math.isfinite(tsum)):
            reason = "non-finite measurements in the healthy set"
        else:
            self._monitor(blk, geo)
            blk.info = self._information(blk, geo)
            reason = self._test_block(blk, geo, blk.info)
        if reason:
            self.blocks_rejected += 1
            rej = BlockRejection(blk.tsum / blk.n, blk.n, reason)
            self.rejections.append(rej)
            logger.info("calibration block at t=%.3f rejected: %s", rej.t, reason)
            self._pending.clear()
            return []
        self._learn(blk, geo)
        self._pending.append(blk)
        out: list[ScaleFactorProposal] = []
        while len(self._pending) > self.config.delay_blocks:
            self._apply_block(self._pending.popleft())
            new = self._proposals()
            if self.on_block is not None:
                self.on_block(new)  # the listener takes them
            else:
                out += new
        return out

    # -- the block's information ------------------------------------------------------------

    def _information(self, blk: _Block, geo: _Geometry) -> tuple[FloatArray, FloatArray, float]:
        """Information matrix and vector of a block on the state rows it touches.

        Returns ``(M, y, sum |p|^2)`` in internal units, on the rows ``[e_G, b_G]`` (or
        ``e_G`` without biases).
        """
        w, p, m1, m2 = geo.w, geo.p, blk.m1, blk.m2
        pm2 = p @ m2
        u2 = pm2 @ p  # sum u u^T
        u1 = p @ m1  # sum u
        j_ee = w * u2
        y_e = np.sum(pm2 * w, axis=1)  # diag(P M2 W), W symmetric
        pp = float(np.sum(w * m2))  # sum |p~|^2 = tr(W M2)
        if not self._fit_bias:
            return j_ee * (_E_UNIT * _E_UNIT), y_e * _E_UNIT, pp
        s = geo.inv_sigma
        j_eb = (u1[:, None] * w) * s[None, :]
        j_bb = blk.n * w * np.outer(s, s)
        y_b = (w @ m1) * s
        g = w.shape[0]
        big = np.empty((2 * g, 2 * g))
        big[:g, :g] = j_ee * (_E_UNIT * _E_UNIT)
        big[:g, g:] = j_eb * (_E_UNIT * _B_UNIT)
        big[g:, :g] = big[:g, g:].T
        big[g:, g:] = j_bb * (_B_UNIT * _B_UNIT)
        y = np.concatenate([y_e * _E_UNIT, y_b * _B_UNIT])
        return big, y, pp

    def _rows(self, geo: _Geometry) -> npt.NDArray[np.intp]:
        if self._fit_bias:
            return np.concatenate([geo.idx, 2 * self.n + geo.idx])
        return geo.idx

    def _predict(self, t: float) -> tuple[FloatArray, FloatArray]:
        """State and covariance predicted to time t (not stored)."""
        n, cfg = self.n, self.config
        if not math.isfinite(self._t) or t <= self._t:
            return self._x, self._p
        dt = t - self._t
        c = dt / 3600.0  # e [ppm] += d [ppm/h] * dt / 3600
        x = self._x.copy()
        x[:n] += c * x[n : 2 * n]
        p = self._p.copy()
        # P <- F P F^T with F = [[I, cI], [0, I]] on (e, d), identity on b.
        p[:n, :] += c * p[n : 2 * n, :]
        p[:, :n] += c * p[:, n : 2 * n]
        hours = dt / 3600.0
        qe = (cfg.scale_noise / _E_UNIT) ** 2 * hours
        qd = (cfg.drift_noise / _E_UNIT) ** 2 * hours  # (ppm/h)^2
        # Integrated random walk of the drift rate: e gets qd h^2/3, the cross term qd h/2.
        idx = np.arange(n)
        p[idx, idx] += qe + qd * hours * hours / 3.0
        p[idx, n + idx] += qd * hours / 2.0
        p[n + idx, idx] += qd * hours / 2.0
        p[n + idx, n + idx] += qd
        if self._fit_bias:
            p[2 * n + idx, 2 * n + idx] += (cfg.bias_noise / _B_UNIT) ** 2 * hours
        return x, p

    def _test_block(
        self, blk: _Block, geo: _Geometry, info: tuple[FloatArray, FloatArray, float]
    ) -> str:
        """Empty when the block is consistent, else the reason (two chi-square tests)."""
        big, y, pp = info
        rows = self._rows(geo)
        x, p = self._predict(blk.tsum / blk.n)
        d = np.sqrt(np.maximum(np.diag(big), 0.0))
        scale = np.where(d > 0.0, 1.0 / np.where(d > 0.0, d, 1.0), 0.0)
        ms = big * np.outer(scale, scale)
        lam, vec = np.linalg.eigh(ms)
        keep = lam > _RCOND * max(float(lam[-1]), 1e-300)
        lam, vec = lam[keep], vec[:, keep]
        rank = int(lam.size)
        ys = vec.T @ (scale * y)
        # (a) Fit: the smallest sum |p - C x|^2 over x is sum |p|^2 - y^T M^+ y.
        fit = pp - float(np.sum(ys * ys / lam))
        dof_fit = blk.n * geo.dof - rank
        z_fit = _chi2_z(fit, dof_fit)
        self.last_z = (z_fit, math.nan)
        if z_fit > self.config.gate_z:
            return f"data do not fit the scale-factor/bias model (chi2 {fit:.0f} for {dof_fit} dof)"
        # (b) Innovation: d = y - M x ~ N(0, M + M P M).
        xr = x[rows]
        pr = p[np.ix_(rows, rows)]
        innov = vec.T @ (scale * (y - big @ xr))
        # In the kept eigenbasis of the scaled M: S = L + L V^T D^-1 (D P D) ... written out:
        # M = D^-1 V L V^T D^-1, so V^T D M P M D V = L V^T D^-1 P D^-1 V L.
        dinv = np.where(scale > 0.0, d, 0.0)
        pv = vec.T @ (dinv[:, None] * pr * dinv[None, :]) @ vec
        s_mat = np.diag(lam) + lam[:, None] * pv * lam[None, :]
        try:
            chi = float(innov @ np.linalg.solve(s_mat, innov))
        except np.linalg.LinAlgError:
            return "singular innovation covariance"
        z_inn = _chi2_z(chi, rank)
        self.last_z = (z_fit, z_inn)
        if z_inn > self.config.gate_z:
            return f"jump against the prediction (chi2 {chi:.1f} for {rank} dof): a fault?"
        return ""

    def _apply_block(self, blk: _Block) -> None:
        geo = self._geometries[blk.key]
        big, y, _pp = blk.info if blk.info is not None else self._information(blk, geo)
        rows = self._rows(geo)
        tb = blk.tsum / blk.n
        x, p = self._predict(tb)
        # Information update without inverting P: P+ = (I + P M)^-1 P, x+ = x + P+ (y - M x).
        mfull = np.zeros_like(p)
        mfull[np.ix_(rows, rows)] = big
        yfull = np.zeros(self._ns)
        yfull[rows] = y
        pn = np.linalg.solve(np.eye(self._ns) + p @ mfull, p)
        pn = 0.5 * (pn + pn.T)
        self._x = x + pn @ (yfull - mfull @ x)
        self._p = pn
        self._t = max(tb, self._t) if math.isfinite(self._t) else tb
        self._anchor = geo.idx
        self.blocks_used += 1

    def _learn(self, blk: _Block, geo: _Geometry) -> None:
        """Discounted data-only information on [e, b] for the observability monitor."""
        tb = blk.tsum / blk.n
        if math.isfinite(self._obs_t):
            self._obs_info *= math.exp(-max(tb - self._obs_t, 0.0) / self.config.excitation_tau_s)
        self._obs_t = tb
        big = blk.info[0] if blk.info is not None else self._information(blk, geo)[0]
        rows = np.concatenate([geo.idx, self.n + geo.idx]) if self._fit_bias else geo.idx
        self._obs_info[np.ix_(rows, rows)] += big

    def _monitor(self, blk: _Block, geo: _Geometry) -> None:
        """Discounted moments of a_hat for the excitation of every axis."""
        tb = blk.tsum / blk.n
        if math.isfinite(self._ex_t):
            lam = math.exp(-max(tb - self._ex_t, 0.0) / self.config.excitation_tau_s)
            self._ex_n *= lam
            self._ex_a1 *= lam
            self._ex_a2 *= lam
        self._ex_t = tb
        self._ex_n += blk.n
        self._ex_a1 += geo.pinv @ blk.m1
        self._ex_a2 += geo.pinv @ blk.m2 @ geo.pinv.T

    # -- results ----------------------------------------------------------------------------

    def _anchored(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        n = self.n
        a = self._anchor
        proj = np.eye(n)
        proj[:, a] -= 1.0 / a.size
        e = proj @ self._x[:n] * _E_UNIT
        pe = proj @ self._p[:n, :n] @ proj.T * (_E_UNIT * _E_UNIT)
        d = proj @ self._x[n : 2 * n] * 1e-6
        pd = proj @ self._p[n : 2 * n, n : 2 * n] @ proj.T * 1e-12
        return e, pe, d, pd, proj

    def estimate(self) -> ArrayCalEstimate:
        """The current belief with the common mode removed over the anchor set."""
        n = self.n
        e, pe, d, pd, _ = self._anchored()
        std = np.sqrt(np.maximum(np.diag(pe), 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = pe / np.outer(std, std)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        bias = self._x[2 * n :] * _B_UNIT if self._fit_bias else np.zeros(n)
        return ArrayCalEstimate(
            t=self._t,
            scale_error=e,
            scale_std=std,
            drift=d,
            drift_std=np.sqrt(np.maximum(np.diag(pd), 0.0)),
            bias=bias,
            scale_correlation=corr,
            excitation_rms=self.excitation_rms(),
            anchor=tuple(int(i) for i in self._anchor),
            blocks_used=self.blocks_used,
            blocks_rejected=self.blocks_rejected,
        )

    @property
    def t(self) -> float:
        """Time of the last block used, s (NaN before any)."""
        return self._t

    def information(self) -> FloatArray:
        """Information of the recent data (no prior) on ``[e, b]``, internal units.

        Discounted with the monitor's memory (``excitation_tau_s``); e in ppm, b in mm/s^2.

        Returns
        -------
        ndarray, shape (2n, 2n) (or (n, n) without biases)
        """
        out: FloatArray = self._obs_info.copy()
        return out

    def observability(
        self,
        in_set: npt.ArrayLike | None = None,
        status: Sequence[str] | None = None,
        config: ObservabilityConfig | None = None,
    ) -> ObservabilityReport:
        """Which sensors' scale factors the recent data determine (see `fdir.observability`).

        ``in_set`` defaults to the anchor set (the healthy set of the last block used).
        """
        if in_set is None:
            member = np.zeros(self.n, dtype=bool)
            member[self._anchor] = True
        else:
            member = np.asarray(in_set, dtype=bool)
        return assess(
            self.array.labels,
            self._obs_info,
            self.excitation_rms(),
            in_set=member,
            status=status,
            t=self._t,
            config=config,
            unit=_E_UNIT,
        )

    def excitation_rms(self) -> FloatArray:
        """RMS specific force along each sensor axis about its mean (monitor memory), m/s^2.

        Returns
        -------
        ndarray, shape (n,)
        """
        if self._ex_n <= 0.0:
            return np.zeros(self.n)
        mean = self._ex_a1 / self._ex_n
        cov = self._ex_a2 / self._ex_n - np.outer(mean, mean)
        h = self.array.H
        var = np.einsum("ij,jk,ik->i", h, cov, h)
        out: FloatArray = np.sqrt(np.maximum(var, 0.0))
        return out

    def _proposals(self) -> list[ScaleFactorProposal]:
        cfg = self.config
        e, pe, _d, _pd, _ = self._anchored()
        std = np.sqrt(np.maximum(np.diag(pe), 0.0))
        out: list[ScaleFactorProposal] = []
        for i in self._anchor.tolist():
            ei, si = float(e[i]), float(std[i])
            if (
                si <= cfg.propose_max_std
                and abs(ei) >= cfg.propose_z * si
                and abs(ei) >= cfg.propose_min_change
                and self._t - self._t_last_proposal[i] >= cfg.propose_interval_s
            ):
                self._t_last_proposal[i] = self._t
                k_old = float(self.scale_factors[i])
                out.append(ScaleFactorProposal(i, self._t, k_old, k_old * (1.0 + ei), ei, si))
                logger.info(
                    "calibration proposes sensor %s: %+.1f ppm (std %.1f ppm)",
                    self.array.labels[i],
                    ei * 1e6,
                    si * 1e6,
                )
        return out

    # -- changes of belief ------------------------------------------------------------------

    def rebase(self, sensor: int, k_new: float) -> None:
        """The believed scale factor of ``sensor`` is now ``k_new`` (e.g. a proposal applied).

        The state follows: ``1 + e' = (1 + e) Kh / k_new``; the drift and the covariance rows
        of the sensor scale by ``Kh / k_new``.
        """
        j = self._sensor(sensor)
        k_new = positive_float("k_new", k_new)
        n = self.n
        c = float(self.scale_factors[j]) / k_new
        self._x[j] = ((1.0 + self._x[j] * _E_UNIT) * c - 1.0) / _E_UNIT
        self._x[n + j] *= c
        for r in (j, n + j):
            self._p[r, :] *= c
            self._p[:, r] *= c
        self.scale_factors[j] = k_new
        # Blocks not yet applied were measured with the old belief: drop them.
        self._drop(f"sensor {j} rebased")

    def reset_sensor(
        self,
        sensor: int,
        k_new: float,
        scale_std: float | None = None,
        weights: npt.ArrayLike | None = None,
    ) -> None:
        """Sensor recalibrated from outside (eq. 6): new belief, its calibration state reset.

        Parameters
        ----------
        sensor : int
        k_new : float
            The new believed scale factor.
        scale_std : float, optional
            The new value's relative standard deviation (the prior otherwise).
        weights : array_like, shape (n,), optional
            How the reference the sensor was calibrated against weighs the other sensors'
            errors (normalised to sum 1; zero for the sensor itself). Default: uniform over
            the other sensors of the anchor set.
        """
        j = self._sensor(sensor)
        k_new = positive_float("k_new", k_new)
        if scale_std is not None:
            scale_std = positive_float("scale_std", scale_std)
        c = None
        if weights is not None:
            c = np.array(weights, dtype=np.float64).reshape(-1)
            if c.shape != (self.n,) or not np.all(np.isfinite(c)):
                raise ConfigurationError(f"weights: expected {self.n} finite values")
            c[j] = 0.0
            total = float(c.sum())
            if abs(total) < 1e-9:
                raise ConfigurationError(f"weights: {c.tolist()} sum to zero")
            c /= total
        self.scale_factors[j] = k_new
        self._prior_sensor(j, scale_std, c)
        self._t_last_proposal[j] = -math.inf
        self._drop(f"sensor {j} reset")

    def _sensor(self, sensor: int) -> int:
        if not (isinstance(sensor, int | np.integer) and 0 <= int(sensor) < self.n):
            raise ConfigurationError(f"sensor: {sensor!r} outside 0..{self.n - 1}")
        return int(sensor)
