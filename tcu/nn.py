"""Neural-network torque estimator of chapter 4 (Figs. 4.3-4.5, eqs. 28-38, appendix A).

Six two-layer sigmoid networks (eq. 28) give the state-dependent coefficients
of a partially known model; the torques follow from eqs. (29)-(34):

* NN1 input-shaft stiffness  f_n1(ω_e - ω_1, ω_e):      T̂_i(k+1) = T̂_i(k) + f_n1 ΔT (ω_e - ω_1)      (29)
* NN2 output-shaft stiffness f_n2(R_d ω_2 - ω_wf, ω_wf): T̂_s(k+1) = T̂_s(k) + f_n2 ΔT (R_d ω_2 - ω_wf) (30)
* NN3 input damping  T̂_fu = f_n3 (ω_e - ω_1)      (31)
* NN4 output damping T̂_fd = f_n4 (R_d ω_2 - ω_wf) (32)
* NN6 off-going friction T̂_c1 = f_n6(ω_1, ω_2, P_c1) P_c1 (33)
* NN5 on-coming friction T̂_c2 = f_n5(ω_1, ω_2, P_c2) P_c2 (34)

Each network maps normalised inputs through ``X = f(V [u; 1])``, ``y = f(W [X; 1])``
and scales ``y`` in (0, 1) to a physical range (``NNConfig.out_scale``), so every
coefficient is positive and bounded.  f_n5/f_n6 are friction coefficient times
clutch area (N m/kPa).

Training (§4.2.3, Fig. 4.4) predicts the measured speeds one step ahead with
the stage equations -- first gear (35), torque phase (36), speed phase (37)-(38)
-- and minimises ``E = Σ_p λ(p) Σ_k (ω̂_k(p) - ω_k(p))²`` with
``λ(p) = 1/(1 + 0.02 p)`` (appendix A) by gradient descent.  Stage 1 tunes
NN1-NN4 and the two initial torques T̂_i(0), T̂_s(0) (the recurrences (29)-(30)
need a start; they begin at the quasi-static first-gear values from the
reported engine torque, :func:`initial_torques`), stage 2 tunes NN5, stage 3 NN6; the other networks
stay fixed.  The recurrences make T̂_i, T̂_s cumulative sums of network outputs,
so the gradient through them is an exact reverse cumulative sum -- vectorised
numpy, no truncation.  Appendix A prints f' = f(1 - f)/2; the derivative of
eq. (28) is f(1 - f), used here.

The step is the normalised gradient (length α) plus ``MOMENTUM`` times the step
before (the generalised delta rule), with α adapted by the "bold driver" rule:
grow 10 % after a step that lowered E, halve α, undo the step and drop the
momentum after one that did not.  E is therefore non-increasing, and the best
weights are kept.  Stage 1's E is flat along the joint scale of NN1 and NN2 (the
first gear pins their ratio; the scale only through I_1 + I_2 R_1² and the
transient): without momentum 1000 epochs leave NN2 at 0.78 of K_s2 on the edge-time
test shifts, with it at 0.998 (:data:`EPOCHS`).

Stage changes (Fig. 4.5): Check 1 -- after stage 1, the first-gear model's
one-step residual |ω̂_1 - ω_1| exceeds ``check1_factor`` times its largest value
on the first-gear window for two samples in a row (the on-coming clutch has
begun to carry torque); Check 2 -- the off-going clutch slips: its slip angle
∫(ω_1 - ω_2/R_1)dt leaves its value at the shift command by ``check2_angle``.
The speed phase ends when the on-coming clutch locks: its slip angle
∫(ω_1 - ω_2/R_2)dt stands still (spread ≤ ``lock_angle`` over ``lock_window``).
Angles, not slip speeds: a pulse-count speed is quantised to 2π/(teeth dt)
(16 rad/s on ω_2/R_1 at 69 teeth, 16 ms), so a slip-speed threshold fires on
the first cycle after the command, while the integral of pulse-count speeds is
the counted angle, exact to one tooth.

Speeds are the mean over each loop interval, from the shaft angles at its ends
(:func:`mean_speeds`): what a pulse count and the edge-time angles measure, and how the
engine controller reports ω_e (``EcmEngineStatus``, eq. 29's engine speed).  Sample k of a
:class:`ShiftRecord` carries the means ω̄(k) of the interval that ends at kΔT and the
pressures and T_e of that instant.  Read so, eqs. (29)-(30) are exact integrals: with ω(k)
the mean of loop interval k, T̂(k+1) = T̂(k) + f ΔT (ω_e - ω_1)(k) is the shaft torque at the
instant (k+1)ΔT when f is the stiffness; :class:`NNTorqueEstimator` reports the torques of
the instant.  The stage equations (35)-(38) predict the next interval's mean, and the
difference of two interval means is the triangle mean of the acceleration about the instant
between them: so the stage equations take the torques' triangle means about that instant,
(T(k-1) + 10 T(k) + T(k+1))/12 for those known at the instants (eqs. 29, 30, 33, 34) and, for
the damping torques (31)-(32), the twist rate's, (-d(k-1) + 13 d(k) + 13 d(k+1) - d(k+2))/24
from its interval means (both exact for a cubic).  As printed -- a point-sample model whose
torques of sample k integrate the samples before it -- the equations put the minimum of E off
the plant on interval means: measured on exact means of the bus-free tip-in, E of stage 1 is
least at 0.78 of the plant's stiffnesses at 16 ms (0.95 at 4 ms), at 0.99 (1.000) read at the
instant (tests/test_nn.py; docs/nn.md).
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import itertools
import json
import zipfile
from pathlib import Path

import numpy as np

from ..files import LIMITS, read_input, size_text
from ..params import ParameterError, ParameterSet, param

__all__ = [
    "NNConfig", "ShiftRecord", "TorqueNetworks", "TrainingResult", "NNTorqueEstimator",
    "train", "detect_stages", "save_weights", "load_weights", "mean_speeds", "NETWORKS", "STAGE_NETWORKS", "EPOCHS",
]

NETWORKS = ("NN1", "NN2", "NN3", "NN4", "NN5", "NN6")
N_INPUTS = {"NN1": 2, "NN2": 2, "NN3": 2, "NN4": 2, "NN5": 3, "NN6": 3}
STAGE_NETWORKS = {1: ("NN1", "NN2", "NN3", "NN4"), 2: ("NN5",), 3: ("NN6",)}
#: momentum of the descent: the share of the last step carried into the next (see the module)
MOMENTUM = 0.9
#: training epochs per stage (``nn-train``'s default): stage 1's E is flat along the joint scale of NN1 and NN2,
#: which the descent needs this long to follow (measured on the edge-time test shifts: NN2 at 0.66 of K_s2 after
#: 150 epochs, 0.97 after 600, 0.998 after 1000)
EPOCHS = 1000
WEIGHTS_VERSION = 3   # 2: Checks on slip angles; 3: trained on interval means with the engine speed (eq. 29)


@dataclasses.dataclass(frozen=True)
class NNConfig(ParameterSet):
    """The TCU's partial model of the transmission and the estimator's design constants."""

    I_e: float = param(0.1995, "kg m^2", "positive", "engine + pump inertia (Table 4.1), for the start of eq. (29)", lo=0.01, hi=10)
    I_1: float = param(0.05623, "kg m^2", "positive", "transmission upstream inertia (Table 4.1)", lo=0.001, hi=10)
    I_2: float = param(0.03668, "kg m^2", "positive", "transmission downstream inertia", lo=0.001, hi=10)
    R_1: float = param(0.3609, "-", "positive", "first gear ratio", lo=0.05, hi=5)
    R_2: float = param(0.6481, "-", "positive", "second gear ratio", lo=0.05, hi=5)
    R_d: float = param(0.288, "-", "positive", "final drive ratio", lo=0.05, hi=5)
    hidden: int = param(8, "-", "count", "hidden neurons per network", lo=1, hi=256)
    scale_K1: float = param(4000.0, "N m/rad", "positive", "NN1 output range (input shaft stiffness)", lo=1, hi=10000000.0)
    scale_K2: float = param(16000.0, "N m/rad", "positive", "NN2 output range (output shaft stiffness)", lo=1, hi=10000000.0)
    scale_C1: float = param(150.0, "N m s/rad", "positive", "NN3 output range (input damping)", lo=0.001, hi=100000.0)
    scale_C2: float = param(600.0, "N m s/rad", "positive", "NN4 output range (output damping)", lo=0.001, hi=100000.0)
    scale_mu: float = param(3.0, "N m/kPa", "positive", "NN5/NN6 output range (friction x area)", lo=0.001, hi=1000.0)
    in_slip: float = param(1.0, "rad/s", "positive", "normalising twist rate", lo=0.001, hi=10000.0)
    in_speed: float = param(300.0, "rad/s", "positive", "normalising speed", lo=0.001, hi=10000.0)
    in_pressure: float = param(300.0, "kPa", "positive", "normalising pressure", lo=0.001, hi=10000.0)
    lam_rate: float = param(0.02, "-", "nonnegative", "λ(p) = 1/(1 + lam_rate p), appendix A", lo=0, hi=100)
    check1_factor: float = param(3.0, "-", "positive", "Check 1: residual / first-gear residual max", lo=0.001, hi=1000.0)
    check2_angle: float = param(0.05, "rad", "positive", "Check 2: off-going slip angle since the shift command", lo=0.0001, hi=100)
    lock_angle: float = param(0.02, "rad", "positive", "end of the speed phase: on-coming slip angle spread over lock_window", lo=0.0001, hi=100)
    lock_window: float = param(0.064, "s", "positive", "end of the speed phase: window of the on-coming slip angle", lo=0.001, hi=10)
    start_cycles: int = param(16, "-", "count", "first-gear cycles whose w_1 slope starts T_i, T_s (eqs. 29-30)", lo=1, hi=10000)

    @classmethod
    def for_pulse_counts(cls, teeth_input: int, teeth_output: int, **values):
        """The configuration for speeds from pulse counts: Checks at the slip angles' tooth quanta.

        The defaults suit exact speeds (a test cell's DAQ); from counts the off-going slip angle
        theta_1 - theta_2/R_1 is exact only to 2 pi/teeth_input + 2 pi/(teeth_output R_1)
        (0.34 rad at 69 teeth), so Check 2 waits for two quanta and the lock allows 1.3 quanta
        of the on-coming one -- the thresholds of the strategies' trigger #3 and lock check.
        """
        c = cls(**values)
        q1 = 2 * np.pi / teeth_input + 2 * np.pi / (teeth_output * c.R_1)
        q2 = 2 * np.pi / teeth_input + 2 * np.pi / (teeth_output * c.R_2)
        return c.replace(check2_angle=2.0 * q1, lock_angle=1.3 * q2)

    @classmethod
    def for_sensors(cls, kind: str, teeth_input: int, teeth_output: int, **values):
        """The configuration for the TCU's speeds of sensor kind ``kind``.

        ``edge-time`` speeds resolve the slip angles far below the defaults' Checks (the
        exact-speed configuration); ``pulse-count`` ones only to a tooth (:meth:`for_pulse_counts`);
        ``noisy-speed`` ones integrate the noise into the slip angles (a random walk of about
        0.02 rad per cycle at 0.22 (rad/s)^2, 0.12 rad over the 30 cycles to the slip: measured,
        the default Check 2 fires 8 cycles after the shift command), so they take the 69-tooth
        quanta's thresholds too.
        """
        if kind == "edge-time":
            return cls(**values)
        return cls.for_pulse_counts(teeth_input, teeth_output, **values)

    def out_scale(self, name):
        return {"NN1": self.scale_K1, "NN2": self.scale_K2, "NN3": self.scale_C1, "NN4": self.scale_C2,
                "NN5": self.scale_mu, "NN6": self.scale_mu}[name]

    def in_scale(self, name):
        if name in ("NN5", "NN6"):
            return np.array([self.in_speed, self.in_speed, self.in_pressure])
        return np.array([self.in_slip, self.in_speed])


@dataclasses.dataclass
class ShiftRecord:
    """One test shift's measured signals at a fixed sampling interval ``dt`` (arrays of equal length).

    Speeds rad/s, each the mean over the loop interval that ends at its sample (the engine
    speed as the engine controller reports it; see the module); pressures kPa and T_e N m
    (engine torque as reported) of the sample; t_shift s (when the TCU commanded the shift:
    the first-gear window ends there).
    """

    dt: float
    w_e: np.ndarray
    w_1: np.ndarray
    w_2: np.ndarray
    w_wf: np.ndarray
    P_c1: np.ndarray
    P_c2: np.ndarray
    T_e: np.ndarray
    t_shift: float

    def __post_init__(self):
        n = len(self.w_1)
        for f in ("w_e", "w_1", "w_2", "w_wf", "P_c1", "P_c2", "T_e"):
            a = np.asarray(getattr(self, f), dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ParameterError(f"shift record: {f} must be {n} finite samples")
            setattr(self, f, a)
        if n < 10 or not self.dt > 0:
            raise ParameterError("shift record: needs >= 10 samples and dt > 0")


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


class TorqueNetworks:
    """Weights of NN1-NN6 plus evaluation of eqs. (29)-(34) on arrays."""

    def __init__(self, config: NNConfig, weights: dict | None = None, seed: int = 0):
        self.config = config
        if weights is None:
            rng = np.random.default_rng(seed)
            h = config.hidden
            weights = {}
            for name in NETWORKS:
                weights[f"{name}_V"] = rng.normal(0.0, 0.5, (h, N_INPUTS[name] + 1))
                # output bias puts the coefficient near 30 % of its range, a neutral start
                W = rng.normal(0.0, 0.5, h + 1)
                W[-1] = -1.0
                weights[f"{name}_W"] = W
        self.weights = {k: np.array(v, dtype=float) for k, v in weights.items()}

    def copy(self):
        return TorqueNetworks(self.config, self.weights)

    def digest(self) -> str:
        """SHA-256 of the configuration and every weight (little-endian float64): names the networks in a provenance."""
        h = hashlib.sha256(json.dumps(dataclasses.asdict(self.config), sort_keys=True).encode())
        for key in sorted(self.weights):
            h.update(key.encode())
            h.update(np.ascontiguousarray(self.weights[key], dtype="<f8").tobytes())
        return h.hexdigest()

    def _inputs(self, name, sig):
        c = self.config
        if name in ("NN1", "NN3"):
            raw = np.stack([sig["d1"], sig["w_e"]], axis=-1)
        elif name in ("NN2", "NN4"):
            raw = np.stack([sig["d2"], sig["w_wf"]], axis=-1)
        else:
            P = sig["P_c2"] if name == "NN5" else sig["P_c1"]
            raw = np.stack([sig["w_1"], sig["w_2"], P], axis=-1)
        u = raw / c.in_scale(name)
        return np.concatenate([u, np.ones(u.shape[:-1] + (1,))], axis=-1)

    def forward(self, name, sig, grad=False):
        """Coefficient f_n (physical units) per sample and, if ``grad``, d f_n/d(V, W)."""
        U = self._inputs(name, sig)
        V, W = self.weights[f"{name}_V"], self.weights[f"{name}_W"]
        X = _sigmoid(U @ V.T)
        Xb = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)
        y = _sigmoid(Xb @ W)
        s = self.config.out_scale(name)
        if not grad:
            return s * y
        dy = s * y * (1 - y)
        dW = dy[:, None] * Xb
        dV = (dy[:, None] * W[None, :-1] * X * (1 - X))[:, :, None] * U[:, None, :]
        return s * y, dV, dW


def mean_speeds(theta, theta_before, dt):
    """Mean speeds (rad/s) over a loop interval of ``dt`` s from the shaft angles (rad) at its end and start:
    the speeds eqs. (29)-(38) take (see the module)."""
    return (np.asarray(theta, dtype=float) - np.asarray(theta_before, dtype=float)) / dt


def _signals(rec: ShiftRecord, c: NNConfig):
    """The networks' inputs: the record's interval means and twist rates (eqs. 29-30, 33-34), and (``*_at``) those
    about each sample's instant for the damping torques (31)-(32), the speeds as the mean of the intervals on
    either side and the twist rates as their triangle means (:func:`_rate_about`; the last samples keep their
    own)."""
    sig = {"w_e": rec.w_e, "w_1": rec.w_1, "w_2": rec.w_2, "w_wf": rec.w_wf, "P_c1": rec.P_c1,
           "P_c2": rec.P_c2, "d1": rec.w_e - rec.w_1, "d2": c.R_d * rec.w_2 - rec.w_wf}
    for name in ("w_e", "w_wf"):
        sig[name + "_at"] = np.append(0.5 * (sig[name][:-1] + sig[name][1:]), sig[name][-1])
    for name in ("d1", "d2"):
        sig[name + "_at"] = _rate_about(sig[name])
    return sig


def _damping_inputs(sig):
    """``sig`` with the speeds and twist rates about the instants in place of the interval means."""
    return {**sig, **{name: sig[name + "_at"] for name in ("w_e", "w_wf", "d1", "d2")}}


def _about(x):
    """Triangle mean about each sample of a quantity known at the instants: (x(k-1) + 10 x(k) + x(k+1))/12, exact
    for a cubic (the end samples held)."""
    xp = np.concatenate([x[:1], x, x[-1:]])
    return (xp[:-2] + 10 * xp[1:-1] + xp[2:]) / 12


def _about_transposed(g):
    """The transpose of :func:`_about` applied to ``g`` (the gradient through it)."""
    y = 10 * g / 12
    y[1:] += g[:-1] / 12
    y[:-1] += g[1:] / 12
    y[0] += g[0] / 12
    y[-1] += g[-1] / 12
    return y


def _rate_about(d):
    """Triangle mean about each sample of a rate known as interval means d(k) (the interval ending at sample k):
    the difference of the interval means of its integral, (-d(k-1) + 13 d(k) + 13 d(k+1) - d(k+2))/24, exact for
    a cubic integral (the end samples held)."""
    dp = np.concatenate([d[:1], d, d[-1:], d[-1:]])
    return (-dp[:-3] + 13 * dp[1:-2] + 13 * dp[2:-1] - dp[3:]) / 24


def start_acceleration(w_1, dt):
    """dw_1/dt (rad/s^2) as the least-squares slope of the first-gear speeds ``w_1``.

    One difference of pulse-count speeds is quantised to 2 pi/(teeth dt^2) (356 rad/s^2 at
    69 teeth, 16 ms): far too coarse to start T_s from; a slope over n cycles is ~n^1.5 finer.
    """
    w_1 = np.asarray(w_1, dtype=float)
    if len(w_1) < 2:
        return 0.0
    return float(np.polyfit(np.arange(len(w_1)) * dt, w_1, 1)[0])


def initial_torques(c: NNConfig, T_e, dw_1):
    """Quasi-static first-gear start of eqs. (29)-(30) from the reported engine torque.

    Locked converter, steady twist: ω̇_e = ω̇_1 and T_fu = 0, so T̂_i = T_e - I_e ω̇_1, and
    eq. (35) with T_fd = 0 gives T̂_s = (T̂_i - (I_1 + I_2 R_1²) ω̇_1) / (R_1 R_d).
    """
    J1 = c.I_1 + c.I_2 * c.R_1**2
    T_i = T_e - c.I_e * dw_1
    return float(T_i), float((T_i - J1 * dw_1) / (c.R_1 * c.R_d))


def detect_stages(rec: ShiftRecord, nets: TorqueNetworks, offsets):
    """Sample windows [start, end) of the three stages (Checks 1 and 2 of Fig. 4.5).

    ``nets``/``offsets`` must hold stage-1-trained weights: Check 1 is a residual of that model.
    """
    c = nets.config
    n = len(rec.w_1)
    k_shift = min(int(np.searchsorted(np.arange(n) * rec.dt, rec.t_shift)), n - 1)
    phi1 = np.cumsum(rec.w_1 - rec.w_2 / c.R_1) * rec.dt
    phi2 = np.cumsum(rec.w_1 - rec.w_2 / c.R_2) * rec.dt
    slipping = (np.arange(n) >= k_shift) & (np.abs(phi1 - phi1[k_shift]) > c.check2_angle)
    k_slip = int(np.argmax(slipping)) if np.any(slipping) else n - 1
    m = max(1, int(round(c.lock_window / rec.dt)))
    spread = np.full(n, np.inf)
    if n > m:
        win = np.lib.stride_tricks.sliding_window_view(phi2, m + 1)
        spread[:n - m] = win.max(axis=1) - win.min(axis=1)
    locked = (np.arange(n) > k_slip) & (spread <= c.lock_angle)
    k_lock = int(np.argmax(locked)) if np.any(locked) else n - 1
    res = np.abs(_predict(rec, nets, offsets, stage=1)[0][:, 0] - rec.w_1[1:])
    limit = c.check1_factor * res[:max(k_shift - 1, 1)].max()
    over = res > limit
    two = over[:-1] & over[1:]
    cand = np.nonzero(two & (np.arange(n - 2) >= k_shift))[0]
    # Check 1 never fires when the first-gear residual is quantisation (pulse-count speeds):
    # then the torque phase is taken from the shift command to Check 2
    k_torque = int(cand[0]) if len(cand) and cand[0] < k_slip else min(k_shift, k_slip - 2)
    return {1: (0, max(k_shift, 2)), 2: (k_torque, k_slip), 3: (k_slip, k_lock)}


def _predict(rec: ShiftRecord, nets: TorqueNetworks, offsets, stage, grads_for=()):
    """One-step speed predictions of a stage's equations over the whole record.

    Returns (pred (n-1, K), targets (n-1, K), torques, sens) where ``sens`` maps
    each torque name to d pred / d torque (K,), for the gradient.
    """
    c = nets.config
    sig = _signals(rec, c)
    at = _damping_inputs(sig)
    dt = rec.dt
    out, g = {}, {}
    for name in NETWORKS:
        inputs = at if name in ("NN3", "NN4") else sig
        if name in grads_for:
            out[name], *g[name] = nets.forward(name, inputs, grad=True)
        else:
            out[name] = nets.forward(name, inputs)
    T_i0, T_s0 = offsets
    # the torques at each sample's instant (T_i, T_s integrate the intervals up to it; the first sample's ends at
    # the start), the damping torques as their triangle means about it (see the module)
    inc_i = out["NN1"] * dt * sig["d1"]
    inc_s = out["NN2"] * dt * sig["d2"]
    T = {
        "T_i": T_i0 + np.concatenate([[0.0], np.cumsum(inc_i[1:])]),     # eq. (29)
        "T_s": T_s0 + np.concatenate([[0.0], np.cumsum(inc_s[1:])]),     # eq. (30)
        "T_fu": out["NN3"] * at["d1"],                                    # eq. (31)
        "T_fd": out["NN4"] * at["d2"],                                    # eq. (32)
        "T_c1": out["NN6"] * rec.P_c1,                                    # eq. (33)
        "T_c2": out["NN5"] * rec.P_c2,                                    # eq. (34)
    }
    R1, R2, Rd = c.R_1, c.R_2, c.R_d
    J1 = c.I_1 + c.I_2 * R1**2
    if stage in (1, 2):
        kc2 = (1 - R1 / R2) if stage == 2 else 0.0
        sens = {"T_i": [dt / J1], "T_fu": [dt / J1], "T_s": [-R1 * Rd * dt / J1],
                "T_fd": [-R1 * Rd * dt / J1], "T_c2": [-kc2 * dt / J1], "T_c1": [0.0]}
        targets = rec.w_1[1:, None]
        base = rec.w_1[:-1, None]
    else:
        I1, I2 = c.I_1, c.I_2
        sens = {"T_i": [dt / I1, 0.0], "T_fu": [dt / I1, 0.0], "T_c1": [-dt / I1, dt / (R1 * I2)],
                "T_c2": [-dt / I1, dt / (R2 * I2)], "T_s": [0.0, -Rd * dt / I2], "T_fd": [0.0, -Rd * dt / I2]}
        targets = np.stack([rec.w_1[1:], rec.w_2[1:]], axis=1)
        base = np.stack([rec.w_1[:-1], rec.w_2[:-1]], axis=1)
    sens = {k: np.array(v) for k, v in sens.items()}
    # a difference of two interval means is the triangle mean of the acceleration about the instant between them
    about = {k: _about(v) if k in AT_INSTANTS else v for k, v in T.items()}
    pred = base + sum(about[k][:-1, None] * sens[k][None, :] for k in T)
    return pred, targets, T, (sens, out, g, sig)


#: the torques known at the instants (the stage equations take their triangle means)
AT_INSTANTS = ("T_i", "T_s", "T_c1", "T_c2")


def _lambda(n, rate):
    return 1.0 / (1.0 + rate * np.arange(1, n + 1))


def _error_and_grad(rec, nets, offsets, stage, window, train_offsets):
    """E of eq. (A) on ``window`` and its gradient w.r.t. the stage's weights (and offsets)."""
    names = STAGE_NETWORKS[stage]
    pred, targets, T, (sens, out, g, sig) = _predict(rec, nets, offsets, stage, grads_for=names)
    a, b = window
    b = min(b, len(pred))
    lam = _lambda(b - a, nets.config.lam_rate)
    r = pred[a:b] - targets[a:b]
    E = float(np.sum(lam[:, None] * r**2))
    # dE/dT_x(p) for the prediction made at sample p
    G = {k: np.zeros(len(rec.w_1)) for k in T}
    for k in T:
        G[k][a:b] = 2 * lam * (r @ sens[k])
        if k in AT_INSTANTS:
            G[k] = _about_transposed(G[k])
    dt = rec.dt
    at = _damping_inputs(sig)
    grads = {}
    # T_i(p) and T_s(p) sum the increments 1 <= j <= p: dE/dinc(j) = sum_{p >= j} G(p), none for j = 0
    rev = lambda x: np.concatenate([[0.0], np.cumsum(x[::-1])[::-1][1:]])  # noqa: E731
    dfn = {"NN1": rev(G["T_i"]) * dt * sig["d1"], "NN2": rev(G["T_s"]) * dt * sig["d2"],
           "NN3": G["T_fu"] * at["d1"], "NN4": G["T_fd"] * at["d2"],
           "NN5": G["T_c2"] * rec.P_c2, "NN6": G["T_c1"] * rec.P_c1}
    for name in names:
        dV, dW = g[name]
        grads[f"{name}_V"] = np.einsum("n,nij->ij", dfn[name], dV)
        grads[f"{name}_W"] = dfn[name] @ dW
    if train_offsets:
        grads["T_i0"] = np.array(G["T_i"].sum())
        grads["T_s0"] = np.array(G["T_s"].sum())
    return E, grads


@dataclasses.dataclass
class TrainingResult:
    """Training history: E per epoch (index 0 = before training) for each stage, and the stage windows."""

    history: dict
    windows: dict
    offsets: tuple


def _descend(rec, nets, offsets, stage, window, epochs, alpha, train_offsets, momentum=MOMENTUM):
    offsets = list(offsets)

    def params():
        p = {k: nets.weights[k] for k in nets.weights if k.split("_")[0] in STAGE_NETWORKS[stage]}
        if train_offsets:
            p["T_i0"], p["T_s0"] = np.array(offsets[0]), np.array(offsets[1])
        return p

    def apply(p):
        for k, v in p.items():
            if k == "T_i0":
                offsets[0] = float(v)
            elif k == "T_s0":
                offsets[1] = float(v)
            else:
                nets.weights[k] = v

    E, grads = _error_and_grad(rec, nets, tuple(offsets), stage, window, train_offsets)
    history = [E]
    step = {k: 0.0 for k in grads}
    for _ in range(epochs):
        norm = np.sqrt(sum(float(np.sum(v**2)) for v in grads.values()))
        if norm == 0:
            history.append(E)
            continue
        old = {k: np.array(v, copy=True) for k, v in params().items()}
        step = {k: momentum * step[k] - alpha * grads[k] / norm for k in old}
        apply({k: old[k] + step[k] for k in old})
        E_new, g_new = _error_and_grad(rec, nets, tuple(offsets), stage, window, train_offsets)
        if E_new < E:
            E, grads, alpha = E_new, g_new, alpha * 1.1
        else:
            apply(old)
            alpha *= 0.5
            step = {k: 0.0 for k in step}
        history.append(E)
    return tuple(offsets), history


def train(rec: ShiftRecord, nets: TorqueNetworks, epochs: int = EPOCHS, alpha: float = 0.05) -> TrainingResult:
    """Train the three stages in turn on one test shift (Fig. 4.4); ``nets`` is updated in place."""
    c = nets.config
    n = len(rec.w_1)
    k_shift = min(max(int(round(rec.t_shift / rec.dt)), 2), n - 1)
    dw_1 = start_acceleration(rec.w_1[:min(c.start_cycles, k_shift)], rec.dt)
    offsets = initial_torques(c, rec.T_e[0], dw_1)
    history = {}
    offsets, history[1] = _descend(rec, nets, offsets, 1, (0, k_shift), epochs, alpha, True)
    windows = detect_stages(rec, nets, offsets)
    for stage in (2, 3):
        a, b = windows[stage]
        if b - a < 2:
            raise ParameterError(f"test shift has no stage-{stage} samples (Checks 1/2 found none)")
        _, history[stage] = _descend(rec, nets, offsets, stage, (a, b), epochs, alpha, False)
    return TrainingResult(history=history, windows=windows, offsets=offsets)


def stage_errors(rec: ShiftRecord, nets: TorqueNetworks, result: TrainingResult):
    """E of each stage's window with the given weights (for comparing weight sets on a shift)."""
    return {s: _error_and_grad(rec, nets, result.offsets, s, result.windows[s], s == 1)[0] for s in (1, 2, 3)}


def retrain(rec: ShiftRecord, nets: TorqueNetworks, epochs: int = EPOCHS, alpha: float = 0.05):
    """Retrain after a shift, keeping the best of the old and new weights on this shift (§4.2.3).

    Each stage's networks may come from the old or the new set; later stages' errors depend
    on the earlier networks, so every combination is scored and the one with the lowest
    total relative error among those no worse than the old weights on any stage is kept.
    Returns (networks to use, TrainingResult of the retraining).
    """
    new = nets.copy()
    result = train(rec, new, epochs, alpha)
    scored = []
    for choice in itertools.product((False, True), repeat=len(STAGE_NETWORKS)):
        cand = nets.copy()
        for take, names in zip(choice, STAGE_NETWORKS.values()):
            if take:
                cand.weights.update({k: new.weights[k].copy() for k in new.weights if k.split("_")[0] in names})
        scored.append((stage_errors(rec, cand, result), cand))
    e_old = scored[0][0]   # the first combination takes nothing new: the old weights
    ok = [(sum(e[s] / e_old[s] if e_old[s] > 0 else 1.0 for s in e), i, cand)
          for i, (e, cand) in enumerate(scored) if all(e[s] <= e_old[s] for s in e)]
    return min(ok)[2], result


class NNTorqueEstimator:
    """Runs eqs. (29)-(30) and (33)-(34) once per control cycle with trained networks."""

    def __init__(self, nets: TorqueNetworks, dt: float):
        self.nets, self.dt = nets, float(dt)
        self.reset()

    def reset(self):
        self._T_i = self._T_s = None
        self._w1_start = []
        self.torques = dict.fromkeys(("T_i", "T_s", "T_c1", "T_c2"), 0.0)

    def update(self, w_e, w_1, w_2, w_wf, P_c1, P_c2, T_e) -> dict:
        """One cycle -> the torques (N m) at its instant.

        ``w_e`` ... ``w_wf``: the mean speeds (rad/s) of the loop interval that ends now (:func:`mean_speeds`;
        the engine speed as reported); ``P_c1``, ``P_c2`` (kPa) and ``T_e`` (N m) of now.  T̂_i and T̂_s
        integrate the interval (eqs. 29-30, see the module); the damping torques (31)-(32) need the next
        interval's twist rate too, so training uses them and the estimate does not.
        """
        c = self.nets.config
        sig = {k: np.array([float(v)]) for k, v in dict(w_e=w_e, w_1=w_1, w_2=w_2, w_wf=w_wf, P_c1=P_c1,
                                                         P_c2=P_c2).items()}
        sig["d1"], sig["d2"] = sig["w_e"] - sig["w_1"], c.R_d * sig["w_2"] - sig["w_wf"]
        f = {name: float(self.nets.forward(name, sig)[0]) for name in ("NN1", "NN2", "NN5", "NN6")}
        clutches = {"T_c1": f["NN6"] * P_c1, "T_c2": f["NN5"] * P_c2}
        if self._T_i is None:
            # (29)-(30) integrate from a quasi-static start whose w_1 slope improves over the first
            # start_cycles cycles (see start_acceleration); until then the estimate is that start
            self._w1_start.append(float(w_1))
            if len(self._w1_start) < 2:
                return self.torques
            T_i, T_s = initial_torques(c, T_e, start_acceleration(self._w1_start, self.dt))
            self.torques = {"T_i": T_i, "T_s": T_s, **clutches}
            if len(self._w1_start) >= c.start_cycles:
                self._T_i, self._T_s = T_i, T_s
            return self.torques
        self._T_i += f["NN1"] * self.dt * float(sig["d1"][0])
        self._T_s += f["NN2"] * self.dt * float(sig["d2"][0])
        self.torques = {"T_i": self._T_i, "T_s": self._T_s, **clutches}
        return self.torques


def save_weights(path, nets: TorqueNetworks):
    """Write the networks and their configuration to ``path`` (.npz)."""
    meta = {"version": WEIGHTS_VERSION, "config": dataclasses.asdict(nets.config)}
    np.savez(Path(path), meta=np.array(json.dumps(meta)), **nets.weights)


def load_weights(path) -> TorqueNetworks:
    """Read a weights file written by :func:`save_weights`; a bad file is a ParameterError."""
    path = Path(path)
    raw = read_input(path, "weights", ParameterError)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:   # what the arrays inflate to, before they are read
            inflated = sum(member.file_size for member in archive.infolist())
        if inflated > LIMITS["weights"][0]:
            raise ParameterError(f"{path}: its arrays hold {inflated} bytes, more than NN weights may "
                                 f"({size_text(LIMITS['weights'][0])})")
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("version") != WEIGHTS_VERSION:
                raise ParameterError(f"{path}: NN weights version {meta.get('version')!r}, expected {WEIGHTS_VERSION}")
            config = NNConfig(**meta["config"])
            weights = {k: data[k] for k in data.files if k != "meta"}
    except ParameterError:
        raise
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        raise ParameterError(f"{path}: not an NN weights file ({exc})") from None
    h = config.hidden
    for name in NETWORKS:
        V, W = weights.get(f"{name}_V"), weights.get(f"{name}_W")
        if V is None or W is None or V.shape != (h, N_INPUTS[name] + 1) or W.shape != (h + 1,):
            raise ParameterError(f"{path}: NN weights for {name} missing or of the wrong shape")
    return TorqueNetworks(config, weights)
