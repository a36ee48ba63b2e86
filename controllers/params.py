"""Controller parameter files (``data/controllers/*.toml``): schemas, loading, overrides.

Each controller's parameters live in one TOML file. Loading validates it against the
schema below with :func:`scorpio.config.validate`: an unknown key, a wrong type or an
out-of-range value is a :class:`~scorpio.errors.ConfigError` naming the file, the dotted
key and what was expected. Overrides use dotted keys, e.g. ``{"attitude.k1": 40.0}``,
and are validated the same way (their source is reported as ``overrides``).

Every key's unit and meaning is in its ``doc`` here and in a comment in the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from scorpio.config import Field, copy_tree, dotted, load_toml, validate
from scorpio.data import data_path
from scorpio.errors import ConfigError

#: Folder of the shipped parameter files.
DATA_DIR = data_path("controllers")

F = Field
_POS = 1e-12  # "strictly positive" lower bound for gains that divide or scale

ROBOT = {
    "r": F(float, 0.19, min=0.01, max=2.0, doc="wheel radius, m (plant: r)"),
    "enc_cpr": F(int, 4096, min=1, doc="encoder counts per wheel revolution (plant: enc_cpr)"),
    "dt": F(float, 0.005, min=1e-4, max=0.1, doc="controller period, s"),
    "i_max": F(float, 40.0, min=0.0, doc="current set-point limit per wheel, A (driver I_max)"),
}

KALMAN = {
    "q_theta": F(float, 1e-8, min=0.0, doc="process noise of pitch per step, rad^2"),
    "q_omega": F(float, 4e-4, min=0.0, doc="process noise of pitch rate per step, rad^2/s^2"),
    "q_bias": F(float, 2e-10, min=0.0, doc="process noise of gyro bias per step, rad^2/s^2"),
    "r_theta": F(float, 4e-4, min=_POS, doc="variance of accelerometer pitch, rad^2"),
    "r_omega": F(float, 4e-6, min=_POS, doc="variance of gyro pitch rate, rad^2/s^2"),
    "p0_theta": F(float, 1e-2, min=0.0, doc="initial variance of pitch, rad^2"),
    "p0_omega": F(float, 1e-2, min=0.0, doc="initial variance of pitch rate, rad^2/s^2"),
    "p0_bias": F(float, 1e-4, min=0.0, doc="initial variance of gyro bias, rad^2/s^2"),
    "gate": F(float, 0.0, min=0.0, doc="robust accelerometer update: innovations beyond "
              "gate standard deviations get an inflated variance (0: off)"),
    "acc_comp": F(bool, False, doc="remove the encoder-estimated base acceleration from the "
                  "accelerometer before atan2"),
}

VELOCITY = {
    "window": F(int, 10, min=1, max=1000, doc="sliding-window length of the speed estimate, "
                "samples"),
}

YAW = {
    "k_compass": F(float, 0.002, min=0.0, max=1.0, doc="compass correction gain per step"),
    "k_bias": F(float, 2e-4, min=0.0, max=1.0, doc="yaw-gyro bias correction gain per step, "
                "rad/s per rad"),
}

ANC_SCHEMA: dict[str, Any] = {
    "robot": ROBOT,
    "kalman": KALMAN,
    "velocity": VELOCITY,
    "yaw": YAW,
    "attitude": {
        "k1": F(float, min=0.0, doc="pitch gain of eq. 20, A per fal-unit"),
        "k2": F(float, min=0.0, doc="pitch-rate gain of eq. 20, A per fal-unit"),
        "lambda1": F(float, 0.75, min=0.0, max=1.0, doc="fal exponent, pitch"),
        "lambda2": F(float, 0.75, min=0.0, max=1.0, doc="fal exponent, pitch rate"),
        "h1": F(float, 0.05, min=_POS, doc="fal linear zone, pitch, rad"),
        "h2": F(float, 0.3, min=_POS, doc="fal linear zone, pitch rate, rad/s"),
        "nonlinear": F(bool, True, doc="false: linear law with fal's small-signal slope "
                       "(ablation)"),
    },
    "eso": {
        "enabled": F(bool, True, doc="false: no ESO, no compensation (ablation)"),
        "b": F(float, max=-_POS, doc="input gain, rad/s^2 per A common-mode (negative)"),
        "beta01": F(float, min=0.0, doc="observer gain on z1, 1/s"),
        "beta02": F(float, min=0.0, doc="observer gain on z2, 1/s^2 per fal-unit"),
        "beta03": F(float, min=0.0, doc="observer gain on z3, 1/s^3 per fal-unit"),
        "lambda1": F(float, 0.5, min=0.0, max=1.0, doc="fal exponent of the z2 correction"),
        "lambda2": F(float, 0.25, min=0.0, max=1.0, doc="fal exponent of the z3 correction"),
        "delta": F(float, 0.01, min=_POS, doc="fal linear zone, rad"),
        "z3_max": F(float, 200.0, min=0.0, doc="bound on |z3|, rad/s^2"),
    },
    "speed": {
        "k0": F(float, min=0.0, doc="gain on velocity error, rad per m/s"),
        "k1": F(float, min=0.0, doc="gain on velocity-error integral, rad per m"),
        "k2": F(float, 0.0, min=0.0, doc="gain on velocity-error difference, rad per m/s"),
        "w0": F(float, 0.0, min=0.0, doc="cosh scale of e0, s/m"),
        "w1": F(float, 0.0, min=0.0, doc="cosh scale of e1, 1/m"),
        "w2": F(float, 0.0, min=0.0, doc="cosh scale of e2, s/m"),
        "out_max": F(float, 0.15, min=_POS, max=1.0, doc="target-pitch limit, rad "
                     "(the integral term is limited to one third of it)"),
    },
    "steering": {
        "k0": F(float, min=0.0, doc="heading gain while no command (eq. 28), A/rad"),
        "k_rate": F(float, min=0.0, doc="yaw-rate gain, A per rad/s"),
        "out_max": F(float, 10.0, min=0.0, doc="differential-current limit, A"),
    },
    "adaptive": {
        "enabled": F(bool, True, doc="false: fixed gains (ablation)"),
        "kv0": F(float, 1.0, min=0.0, doc="speed-loop factor at zero pitch"),
        "kB0": F(float, 1.0, min=0.0, doc="attitude-loop factor at zero speed"),
        "kB_max": F(float, 1.5, min=0.0, doc="attitude-loop factor bound"),
        "theta_max": F(float, 0.3, min=_POS, max=1.5, doc="design maximum pitch, rad "
                       "(omega1 = asinh(1)/(theta_max/2))"),
        "omega2": F(float, 0.5, min=0.0, doc="speed scale of k_B, s/m"),
    },
    "cog": {
        "enabled": F(bool, True, doc="false: no CoG compensation (ablation)"),
        "window": F(int, 200, min=2, max=100000, doc="sliding-window length, samples"),
        "d0": F(float, 1.0, min=_POS, doc="integral-to-angle conversion (dimensionless)"),
        "mu": F(float, 1e-14, min=0.0, doc="convergence scale, rad^4"),
        "h_max": F(float, 0.002, min=0.0, max=1.0, doc="convergence factor bound per step"),
        "c0": F(float, 0.01, min=0.0, max=1.0, doc="output filter coefficient per step"),
        "threshold": F(float, 0.003, min=0.0, doc="freeze while |mean(theta) - theta_o| is "
                       "below this, rad"),
        "theta_o0": F(float, 0.0, min=-0.5, max=0.5, doc="initial compensation, rad"),
        "theta_max": F(float, 0.2, min=0.0, max=1.0, doc="bound on the compensation, rad"),
        "reset_on_rest": F(bool, True, doc="back to theta_o0 whenever the robot comes to "
                           "rest (a balance-to-rest switch); false: the estimate is "
                           "carried over to the next balancing"),
    },
}

PID_SCHEMA: dict[str, Any] = {
    "robot": ROBOT,
    "kalman": KALMAN,
    "velocity": VELOCITY,
    "attitude": {
        "kp": F(float, min=0.0, doc="pitch gain, A/rad"),
        "kd": F(float, min=0.0, doc="pitch-rate gain, A per rad/s"),
    },
    "speed": {
        "kp": F(float, min=0.0, doc="velocity-error gain, rad per m/s"),
        "ki": F(float, min=0.0, doc="velocity-error integral gain, rad per m"),
        "i_limit": F(float, min=0.0, doc="limit of the integral term's contribution, rad"),
        "out_max": F(float, 0.15, min=_POS, max=1.0, doc="target-pitch limit, rad"),
    },
    "steering": {
        "kp": F(float, min=0.0, doc="yaw-rate gain, A per rad/s"),
        "out_max": F(float, 10.0, min=0.0, doc="differential-current limit, A"),
    },
}

LQR_SCHEMA: dict[str, Any] = {
    "robot": ROBOT,
    "kalman": KALMAN,
    "velocity": VELOCITY,
    "yaw": YAW,
    "lqr": {
        "q_x": F(float, min=0.0, doc="weight of position error, 1/m^2"),
        "q_v": F(float, min=0.0, doc="weight of speed error, s^2/m^2"),
        "q_theta": F(float, min=0.0, doc="weight of pitch, 1/rad^2"),
        "q_omega": F(float, min=0.0, doc="weight of pitch rate, s^2/rad^2"),
        "r_u": F(float, min=_POS, doc="weight of common-mode current, 1/A^2"),
        "q_yaw": F(float, min=0.0, doc="weight of heading error, 1/rad^2"),
        "q_yaw_rate": F(float, min=0.0, doc="weight of yaw-rate error, s^2/rad^2"),
        "r_diff": F(float, min=_POS, doc="weight of differential current, 1/A^2"),
        "x_err_max": F(float, 0.5, min=_POS, doc="clamp on the position error fed back, m"),
        "steer_max": F(float, 10.0, min=0.0, doc="differential-current limit, A"),
    },
}

#: The LQI (the LQR with the position error's integral as a fifth state): the LQR's keys and
#: the integral's weight and limit (``controllers/lqr.py``, docs/controllers.md).
LQI_SCHEMA: dict[str, Any] = {
    **LQR_SCHEMA,
    "lqr": {
        **LQR_SCHEMA["lqr"],
        "q_i": F(float, min=_POS, doc="weight of the position error's integral, 1/(m^2 s^2)"),
        "i_theta_max": F(float, 0.2, min=_POS, max=1.0, doc="anti-windup: limit of the "
                         "integral's current, as the pitch whose feedback it equals, rad"),
    },
}

SCHEMAS: dict[str, dict[str, Any]] = {"anc": ANC_SCHEMA, "pid": PID_SCHEMA, "lqr": LQR_SCHEMA,
                                      "lqi": LQI_SCHEMA}


def default_file(name: str) -> Path:
    """The shipped parameter file of controller ``name``."""
    return DATA_DIR / f"{name}.toml"


def apply_overrides(data: dict, overrides: Mapping[str, Any] | None, schema: Mapping,
                    source: str = "overrides") -> dict:
    """Return a copy of ``data`` with dotted-key overrides applied.

    Keys must name a value (not a table) of ``schema``; anything else is a ConfigError.
    """
    out = copy_tree(data)  # deepcopy of a parameter tree, several times faster (config.copy_tree)
    if not overrides:
        return out
    for key, value in overrides.items():
        parts = str(key).split(".")
        node, spec = out, schema
        for i, part in enumerate(parts):
            if not isinstance(spec, Mapping) or part not in spec:
                where = ".".join(parts[: i + 1])
                allowed = ", ".join(sorted(spec)) if isinstance(spec, Mapping) else "none"
                raise ConfigError(f"{source}: unknown key '{where}' (allowed: {allowed})")
            spec = spec[part]
            if i < len(parts) - 1:
                if not isinstance(spec, Mapping):
                    raise ConfigError(f"{source}: key '{'.'.join(parts[: i + 1])}' is a "
                                      f"value, not a table")
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    raise ConfigError(f"{source}: key '{'.'.join(parts[: i + 1])}': "
                                      f"expected a table")
            else:
                if isinstance(spec, Mapping):
                    raise ConfigError(f"{source}: key '{key}' is a table; override its "
                                      f"values with dotted keys")
                node[part] = value
    return out


def load_params(name: str, params_file: str | Path | None = None,
                overrides: Mapping[str, Any] | None = None) -> dict:
    """Load, override and validate the parameters of controller ``name``.

    Parameters
    ----------
    name : {"anc", "pid", "lqr"}
    params_file : path, optional
        Parameter file (default: ``data/controllers/<name>.toml``).
    overrides : mapping, optional
        Dotted keys and values, e.g. ``{"attitude.k1": 40.0}``.

    Returns
    -------
    dict
        Validated nested parameters with defaults filled in.
    """
    if name not in SCHEMAS:
        raise ConfigError(f"unknown controller {name!r} (known: {', '.join(SCHEMAS)})")
    schema = SCHEMAS[name]
    path = Path(params_file) if params_file is not None else default_file(name)
    raw = load_toml(path)
    validated = validate(raw, schema, str(path))
    if overrides:
        merged = apply_overrides(validated, overrides, schema)
        # the overridden values are checked by their own source name
        validated = validate(merged, schema, f"{path} + overrides")
    return validated


def documented_keys(schema: Mapping, prefix: str = "") -> dict[str, Field]:
    """Flatten a schema to ``{dotted_key: Field}`` (for docs and tests)."""
    return dotted(schema, prefix)
