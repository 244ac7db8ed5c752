"""The bundle as a measurement model: h(x; c, omega), its Jacobians and variance, one ONNX call.

Roles of the bundle's inputs: the filter's state are the inputs named in ``filter.state``;
the consider parameters are ``influential_parameters.parameters`` (held at their posterior
mean, their covariance carried by the filter); the one remaining input is the speed (its unit
must be rad/s). Nothing here knows what the parameters mean.

Which measured quantity each output is: ``outputs[j].measures`` = {"channel": c, "part":
"amplitude" | "real" | "imag"} when the bundle declares it; without it output j is the
amplitude of channel j (the version-1 default bundles). "real"/"imag" parts need a
keyphasor-referenced phase.

Jacobians: central differences on a stencil of 1 + 2 (n + p) rows, evaluated in one batched
ONNX call per frame; a state step that would leave the training domain is shortened to stay in
it (the difference quotient uses the actual step).

Many magnitudes at one location (``predict_many``, the acquisition grid): a bundle whose ensemble
is linear in its magnitude declares ``surrogate.architecture.magnitude_affine`` = {input, x_mean,
x_std, y_mean}. Per member y_m = s g_m(u) + y_mean with s = (x_0 - x_mean) / x_std and u the
other inputs, so per output the ensemble mean is s gbar(u) + y_mean and the raw (population)
variance s^2 v(u). One network row per distinct u, at a reference magnitude with s_ref, gives
gbar = (mean_ref - y_mean) / s_ref and v = var_ref / s_ref^2; every row's mean and raw variance
follow, equal to the graph's own up to float32 rounding, and the BVS correction is applied to
them as on the direct path.
"""

from __future__ import annotations

import bisect
import math
import operator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .bundle import Bundle
from .errors import ConfigError
from .spectrum import OneX

__all__ = ["OutputSpec", "Evaluation", "SurrogateModel", "PARTS"]

PARTS = ("amplitude", "real", "imag")
STATE_STEP_FRAC = 1e-3
"""State finite-difference step, fraction of the parameter's training range."""
ENVELOPE_MARGIN = 1.5
"""A measured 1X more than this times the largest prediction over the domain is out of domain."""


@dataclass(frozen=True)
class OutputSpec:
    """What bundle output j measures: a part of one channel's complex 1X displacement, um."""

    channel: int
    part: str


class Evaluation(NamedTuple):
    """The model at one state: h (m,) um, H (m, n), Hc (m, p) um per unit, var (m,) um^2 (BVS-corrected).

    A NamedTuple (immutable like the frozen dataclass it was, and built in a fraction of its time:
    one is made per ONNX call of the filter)."""

    h: np.ndarray
    H: np.ndarray
    Hc: np.ndarray
    var: np.ndarray


class SurrogateModel:
    """Maps (state, speed) to the bundle's outputs; knows the domain and the output envelope."""

    def __init__(self, bundle: Bundle) -> None:
        cfg = bundle.config
        names = bundle.input_names
        self.state_names: list[str] = list(cfg["filter"]["state"])
        self.consider_names: list[str] = list(cfg["influential_parameters"]["parameters"])
        missing = [p for p in self.state_names + self.consider_names if p not in names]
        if missing:
            raise ConfigError(f"{bundle.path}: filter state / influential parameters {missing} are not bundle inputs")
        rest = [p for p in names if p not in self.state_names + self.consider_names]
        if len(rest) != 1:
            raise ConfigError(f"{bundle.path}: expected exactly one speed input besides state and consider, got {rest}")
        speed_in = cfg["inputs"][names.index(rest[0])]
        if speed_in["unit"] != "rad/s":
            raise ConfigError(
                f"{bundle.path}: input {rest[0]!r} is taken as the speed but its unit is {speed_in['unit']}"
            )
        self.bundle = bundle
        self._idx_state = np.array([names.index(p) for p in self.state_names])
        self._idx_consider = np.array([names.index(p) for p in self.consider_names], dtype=int)
        self._idx_speed = names.index(rest[0])
        by = {i["name"]: i for i in cfg["inputs"]}
        self.low = np.array([by[p]["low"] for p in self.state_names], dtype=float)
        self.high = np.array([by[p]["high"] for p in self.state_names], dtype=float)
        self.speed_domain = (float(speed_in["low"]), float(speed_in["high"]))
        ip = cfg["influential_parameters"]
        self.c_mean = np.asarray(ip["posterior_mean"], dtype=float)
        self.c_cov = np.asarray(ip["posterior_cov"], dtype=float)
        p = len(self.consider_names)
        if self.c_mean.shape != (p,) or self.c_cov.shape != (p, p):
            raise ConfigError(f"{bundle.path}: influential_parameters mean/cov do not have {p} entries")
        c_range = np.array([by[q]["high"] - by[q]["low"] for q in self.consider_names], dtype=float)
        self._c_step = np.maximum(np.sqrt(np.clip(np.diag(self.c_cov), 0, None)), STATE_STEP_FRAC * c_range)
        self._x_step = STATE_STEP_FRAC * (self.high - self.low)
        self._stencil_template()
        self.outputs = self._output_specs(cfg)
        self.needs_phase = any(o.part != "amplitude" for o in self.outputs)
        self._z_part = np.array([PARTS.index(o.part) for o in self.outputs], dtype=int)
        self._z_channel = np.array([o.channel for o in self.outputs], dtype=int)
        self._channels_needed = 1 + max(o.channel for o in self.outputs)
        self._ood_floor_um = 5.0 * float(cfg["sensor_noise_um"])
        self._affine = self._magnitude_affine(cfg)
        self._envelope_speeds, self._envelope = self._build_envelope()
        # the same tables as Python lists for the per-frame check (out_of_domain)
        self._envelope_speed_list = self._envelope_speeds.tolist()
        self._envelope_rows = self._envelope.tolist()

    def _magnitude_affine(self, cfg: dict) -> tuple | None:
        """(state column k of the magnitude, the other state columns, x_mean, x_std (float32),
        y_mean (m,) um, reference magnitude) from ``magnitude_affine``; None when not declared."""
        arch = cfg["surrogate"].get("architecture", {})
        ma = arch.get("magnitude_affine")
        if ma is None:
            return None
        where = f"{self.bundle.path}: surrogate.architecture.magnitude_affine"
        if cfg["surrogate"].get("kind") != "deep_ensemble" or arch.get("linear_in_magnitude") is not True:
            raise ConfigError(f"{where} needs a deep_ensemble declared linear_in_magnitude")
        names = self.bundle.input_names
        if ma["input"] not in names or names.index(ma["input"]) != 0:
            # the graph scales by input column 0 (onnx_export): another column cannot be the magnitude
            raise ConfigError(f"{where}: input {ma['input']!r} is not the bundle's first input")
        if ma["input"] not in self.state_names:
            raise ConfigError(f"{where}: input {ma['input']!r} is not a filter state")
        x_mean, x_std = np.float32(ma["x_mean"]), np.float32(ma["x_std"])
        y_mean = np.asarray(ma["y_mean"], dtype=np.float32).astype(np.float64)
        if not (np.isfinite(x_mean) and np.isfinite(x_std) and x_std != 0):
            raise ConfigError(f"{where}: x_mean {ma['x_mean']} / x_std {ma['x_std']} cannot scale the magnitude")
        if y_mean.shape != (len(cfg["outputs"]),) or not np.isfinite(y_mean).all():
            raise ConfigError(f"{where}: y_mean needs {len(cfg['outputs'])} finite entries, got {ma['y_mean']}")
        k = self.state_names.index(ma["input"])
        others = np.array([i for i in range(self.n) if i != k], dtype=int)
        # the reference magnitude: the domain end farther from x_mean (largest |s_ref|, least relative rounding)
        m_ref = max(self.low[k], self.high[k], key=lambda v: abs(float(v) - float(x_mean)))
        if (np.float32(m_ref) - x_mean) / x_std == 0:
            raise ConfigError(f"{where}: the magnitude domain gives s = 0 at both ends")
        return k, others, x_mean, x_std, y_mean, float(m_ref)

    @staticmethod
    def _output_specs(cfg: dict) -> tuple[OutputSpec, ...]:
        specs = []
        for j, o in enumerate(cfg["outputs"]):
            m = o.get("measures", {"channel": j, "part": "amplitude"})
            if m.get("part") not in PARTS or not isinstance(m.get("channel"), int) or m["channel"] < 0:
                raise ConfigError(f"output {o['name']!r}: measures must be {{channel >= 0, part in {PARTS}}}, got {m}")
            specs.append(OutputSpec(m["channel"], m["part"]))
        return tuple(specs)

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def p(self) -> int:
        return len(self.consider_names)

    @property
    def channels_needed(self) -> int:
        """Channels a frame needs for the bundle's outputs (asked per frame: computed once)."""
        return self._channels_needed

    def measurement(self, onex: OneX) -> np.ndarray:
        """z (m,) um: the bundle's outputs as measured in ``onex``. ValueError if it lacks a channel/phase."""
        d = onex.displacement_um
        if d.size < self.channels_needed:
            raise ValueError(f"frame has {d.size} channels, the bundle's outputs need {self.channels_needed}")
        if self.needs_phase and not onex.phase_referenced:
            raise ValueError("the bundle measures real/imaginary 1X parts: the frame needs a keyphasor phase")
        if not self.needs_phase:  # every output an amplitude (the default bundle): no real/imag parts to gather
            return np.abs(d)[self._z_channel]
        # the amplitude, real and imaginary parts of every channel end to end (three C-level calls,
        # where np.stack is a dozen): output j is entry PARTS.index(part_j) * channels + channel_j
        values = np.concatenate((np.abs(d), d.real, d.imag))
        return values[self._z_part * d.size + self._z_channel]

    def _rows(self, X: np.ndarray, C: np.ndarray, speed: float) -> np.ndarray:
        rows = np.empty((X.shape[0], len(self.bundle.input_names)))
        rows[:, self._idx_state] = X
        if self.p:
            rows[:, self._idx_consider] = C
        rows[:, self._idx_speed] = speed
        return rows

    def predict(self, x: np.ndarray, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean (m,) um and BVS-corrected variance (m,) um^2 at state x (n,), consider mean, speed rad/s."""
        mean, _, var = self.bundle.predict(self._rows(np.atleast_2d(x), self.c_mean[None, :], speed))
        return mean[0], var[0]

    def predict_many(self, X: np.ndarray, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean (G, m) um and BVS-corrected variance (G, m) um^2 at states X (G, n) and speed rad/s.

        ``predict_speeds`` at one speed: what ``Bundle.predict`` returns for these rows (module
        docstring), one ONNX call. FloatingPointError as ``evaluate``.
        """
        mean, var = self.predict_speeds(X, (speed,))
        return mean[0], var[0]

    def predict_speeds(self, X: np.ndarray, speeds) -> tuple[np.ndarray, np.ndarray]:
        """Mean (K, G, m) um and BVS-corrected variance (K, G, m) um^2 at states X (G, n), each of K speeds rad/s.

        One ONNX call for all K speeds, with the rows written as float32 directly (the session's
        input type). With ``magnitude_affine`` declared and rows sharing their other state values,
        one network row per distinct other value and speed, and the affine reconstruction of the
        module docstring (equal to float32 rounding). FloatingPointError as ``evaluate``.
        """
        X = np.asarray(X, dtype=float)
        speeds = np.asarray(speeds, dtype=float).reshape(-1)
        G = X.shape[0]
        if self._affine is not None and G > 1:
            k, others, x_mean, x_std, y_mean, m_ref = self._affine
            if others.size == 1:  # one other state (the grid's location): a 1-D unique, ~10x cheaper than axis=0
                keys, inv = np.unique(X[:, others[0]], return_inverse=True)
                keys = keys[:, None]
            else:
                keys, inv = np.unique(X[:, others], axis=0, return_inverse=True)
            if keys.shape[0] < G:
                ref = np.empty((keys.shape[0], self.n))
                ref[:, others] = keys
                ref[:, k] = m_ref
                mean_ref, var_ref = self._raw_many(ref, speeds)  # (K, keys, m)
                # s as the graph computes it: (x_0 - x_mean) / x_std in float32
                s_ref = float((np.float32(m_ref) - x_mean) / x_std)
                s = ((X[:, k].astype(np.float32) - x_mean) / x_std).astype(np.float64)
                inv = inv.reshape(-1)
                mean = s[:, None] * ((mean_ref - y_mean) / s_ref)[:, inv] + y_mean  # s gbar + y_mean
                var = (s * s)[:, None] * (var_ref / (s_ref * s_ref))[:, inv]  # s^2 v
                return mean, self._bvs(var)
        mean, var = self._raw_many(X, speeds)
        return mean, self._bvs(var)

    def _raw_many(self, X: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (K, G, m) um and raw ensemble variance (K, G, m) um^2 at states X (G, n), speeds (K,) rad/s.

        One ONNX call of all K x G rows."""
        K, G = speeds.size, X.shape[0]
        rows = np.empty((K, G, len(self.bundle.input_names)), dtype=np.float32)
        rows[:, :, self._idx_state] = X
        if self.p:
            rows[:, :, self._idx_consider] = self.c_mean
        rows[:, :, self._idx_speed] = speeds[:, None]
        mean32, var32 = self.bundle.session.run(self._onnx_out, {self._onnx_in: rows.reshape(K * G, -1)})
        mean, var = mean32.astype(np.float64).reshape(K, G, -1), var32.astype(np.float64).reshape(K, G, -1)
        if not (math.isfinite(mean.sum()) and math.isfinite(var.sum()) and float(var.min(initial=0.0)) >= 0.0):
            raise FloatingPointError(f"surrogate output not finite (or a variance < 0) for {K * G} input rows")
        return mean, var

    def _bvs(self, var: np.ndarray) -> np.ndarray:
        """The BVS-corrected variance (..., m) um^2 of raw variances (..., m) um^2."""
        return np.stack([c.transform(var[..., j]) for j, c in enumerate(self.bundle.calibrators)], axis=-1)

    def _stencil_template(self) -> None:
        """The parts of the Jacobian stencil that do not change from frame to frame, built once.

        Rows: 0 the point, 1 + 2i / 2 + 2i state i up / down, then the consider parameters' pairs;
        the consider columns (mean +- step) are fixed, the state and speed columns are filled per frame.
        """
        n, p = self.n, self.p
        rows = 1 + 2 * (n + p)
        C = np.repeat(self.c_mean[None, :], rows, axis=0)
        for j in range(p):
            C[1 + 2 * (n + j), j] += self._c_step[j]
            C[2 + 2 * (n + j), j] -= self._c_step[j]
        # float32, the session's input type (as ``Bundle.predict`` sends it): evaluate's values are
        # rounded once, when they are written into it
        self._stencil = self._rows(np.zeros((rows, n)), C, 0.0).astype(np.float32)
        self._up_rows, self._down_rows = 1 + 2 * np.arange(n), 2 + 2 * np.arange(n)
        # every entry of the stencil as an index into v = [x (n), x + step (n), x - step (n), speed, the
        # consider columns' fixed values (float64, as the template was built from them)]: the state columns
        # of every row hold x except row 1 + 2i / 2 + 2i of state i, which hold its up / down value.
        # evaluate() builds the float32 rows from v in one conversion (the same rounding as writing them in)
        cols = len(self.bundle.input_names)
        src = np.zeros((rows, cols), dtype=np.intp)
        src[:, self._idx_state] = np.arange(n)
        src[self._up_rows, self._idx_state] = n + np.arange(n)
        src[self._down_rows, self._idx_state] = 2 * n + np.arange(n)
        src[:, self._idx_speed] = 3 * n
        if p:
            src[:, self._idx_consider] = 3 * n + 1 + np.arange(rows * p).reshape(rows, p)
        self._fill = operator.itemgetter(*src.ravel().tolist())  # v -> the stencil's entries, in one C call
        self._consider_values: list[float] = C.ravel().tolist()
        # Python-float copies of the domain for evaluate()'s per-frame step arithmetic (n values)
        self._x_step_list, self._low_list = self._x_step.tolist(), self.low.tolist()
        self._high_list = self.high.tolist()
        self._c_width_list: list[float] = (2.0 * self._c_step).tolist()  # the consider pairs' widths
        cfg = self.bundle.config["surrogate"]
        self._onnx_in, self._onnx_out = cfg["onnx_input"], list(cfg["onnx_outputs"])

    def evaluate(self, x: np.ndarray, speed: float) -> Evaluation:
        """h, H, Hc and variance at x (n,) and speed rad/s, from one batched ONNX call.

        The stencil's rows go to the session directly (float32, as ``Bundle.predict`` sends them);
        the BVS correction is applied to the centre row only, the one whose variance is used.
        FloatingPointError when the session returns a non-finite mean or a non-finite or negative
        variance (the pipeline then flags the frame ``filter_error`` and leaves the state as it was).
        """
        return self.evaluate_speeds(x, (speed,))[0]

    def evaluate_speeds(self, x: np.ndarray, speeds) -> list[Evaluation]:
        """``evaluate`` at x (n,) for each of K speeds rad/s, the K stencils in one ONNX call.

        What the filter's handover (tracker.start_state) needs at the grid's frames: one call, where
        one per speed paid the session's fixed cost K times.
        """
        n = self.n
        # the state steps on Python floats (n values; the same IEEE operations as numpy's, without its per-call cost)
        xs = np.asarray(x, dtype=float).tolist()
        lo_x = [max(v - d, lo) for v, d, lo in zip(xs, self._x_step_list, self._low_list, strict=True)]
        hi_x = [min(v + d, hi) for v, d, hi in zip(xs, self._x_step_list, self._high_list, strict=True)]
        K = len(speeds)
        R = self._stencil.shape[0]
        # every entry of the K stencils from v (_stencil_template), rounded to float32 in one conversion
        head = xs + hi_x + lo_x
        rows = np.array([self._fill(head + [float(w)] + self._consider_values) for w in speeds],
                        dtype=np.float32).reshape(K * R, -1)
        mean32, var32 = self.bundle.session.run(self._onnx_out, {self._onnx_in: rows})
        mean = mean32.astype(np.float64).reshape(K, R, -1)
        centre = var32[::R].tolist()  # (K, m): the variance used is the centre row's
        # a sum of float32 values in float64 cannot overflow: it is finite exactly when every value is
        if not (math.isfinite(mean.sum()) and all(0.0 <= v < math.inf for row in centre for v in row)):
            # numerical trouble, not bad input: the filter must not take it (the pipeline flags the frame)
            raise FloatingPointError(f"surrogate output not finite (or a variance < 0) at state {xs}, "
                                     f"speed(s) {list(speeds)} rad/s")
        # central differences of all n + p up/down row pairs at once, each over its actual width
        width = np.array([h - lo if h > lo else 1.0 for h, lo in zip(hi_x, lo_x, strict=True)] + self._c_width_list)
        J = ((mean[:, 1::2] - mean[:, 2::2]) / width[:, None]).transpose(0, 2, 1)  # (K, m, n + p) = [H  H_c]
        cal = self.bundle.calibrators
        return [Evaluation(mean[i, 0], J[i, :, :n], J[i, :, n:],
                           np.array([c.transform_one(v) for c, v in zip(cal, centre[i], strict=True)]))
                for i in range(K)]

    def _build_envelope(self, speeds: int = 64, per_dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(speeds (S,), largest |prediction| (S, m) um) over a grid of the state domain, one ONNX call."""
        k = per_dim or (5 if self.n <= 2 else 3 if self.n <= 4 else 2)
        axes = [np.linspace(lo, hi, k) for lo, hi in zip(self.low, self.high, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.n)
        w = np.linspace(*self.speed_domain, speeds)
        rows = np.concatenate([self._rows(grid, self.c_mean[None, :], s) for s in w])
        mean, _, _ = self.bundle.predict(rows)
        return w, np.abs(mean).reshape(speeds, grid.shape[0], -1).max(axis=1)

    def out_of_domain(self, z: np.ndarray, speed: float) -> list[str]:
        """Reasons (possibly none) why a measurement z (m,) um at speed rad/s is outside the training domain."""
        lo, hi = self.speed_domain
        if not lo <= speed <= hi:
            return ["speed_out_of_domain"]
        # the envelope at the two tabulated speeds around this one (the larger of each output's two)
        i = min(max(bisect.bisect_left(self._envelope_speed_list, speed), 1), len(self._envelope_speed_list) - 1)
        below, above = self._envelope_rows[i - 1], self._envelope_rows[i]
        for z_j, b0, b1 in zip(z.tolist(), below, above, strict=True):
            if abs(z_j) > ENVELOPE_MARGIN * max(b0, b1) + self._ood_floor_um:
                return ["amplitude_out_of_domain"]
        return []
