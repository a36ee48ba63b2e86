"""The linear coefficients of the paper's eq. 12: derived (``fmu/linear.py``) vs printed.

``derived()`` takes them from :func:`scorpio.fmu.linear.linearize` with voltage inputs and
no friction (the paper's assumptions); ``printed()`` evaluates the formulas exactly as the
paper prints them, with Table 1's values in SI units (K_e = 0.26 V/(r/min) =
2.4828 V·s/rad). Run ``python -m scorpio.fmu.coefficients`` to print the Markdown table
used in ``docs/model.md``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from scorpio.fmu.linear import linearize
from scorpio.fmu.variables import default_parameters

NAMES = ("a22", "a23", "a42", "a43", "a66", "b21", "b41", "b61")


def _params(params: Mapping[str, float] | None) -> dict:
    p = dict(default_parameters())
    p.update({"b_motor": 0.0, "b_roll": 0.0})
    if params:
        p.update(params)
    return p


def derived(params: Mapping[str, float] | None = None) -> dict[str, float]:
    """Eq. 12's coefficients from this project's linearization (voltage inputs, no friction)."""
    A, B = linearize(_params(params), inputs="voltage")
    return {"a22": A[1, 1], "a23": A[1, 2], "a42": A[3, 1], "a43": A[3, 2], "a66": A[5, 5],
            "b21": B[1, 0], "b41": B[3, 0], "b61": B[5, 0]}


def printed(params: Mapping[str, float] | None = None) -> dict[str, float]:
    """Eq. 12's coefficients evaluated from the formulas as the paper prints them."""
    p = _params(params)
    M, m, r, L, D = p["M"], p["m"], p["r"], p["L"], p["D"]
    JW, Jp, Jd, g = p["J_W"], p["J_p"], p["J_delta"], p["g"]
    Km, Ke, ra = p["K_m"], p["K_e"], p["r_a"]
    Kx = 2 * m + M + 2 * JW / r**2
    Kth = Jp + M * L**2
    den = Kx * Kth + M**2 * L**2  # as printed (the mass matrix's determinant has a minus)
    Jyaw_p = D * m + 2 * Jd / D + D * JW / r**2  # eq. 10's yaw inertia factor
    return {
        "a22": 2 * Km * Ke * (M * L * r - M * L**2 - Jp) / (den * ra * r),
        "a23": M**2 * L**2 * g / den,
        "a42": -2 * Km * Ke * (Kx * r + M * L) / den,
        "a43": -M * g * L * Kx / den,
        "a66": -D * Km * Ke / (Jyaw_p * r**2 * ra),
        "b21": Km * (Kth - M * L * r) / (den * ra * r),
        "b41": Km * (Kx * r + M * L) / (den * ra * r),
        "b61": D * Km / (Jyaw_p * ra * r),
    }


def pitch_poles(params: Mapping[str, float] | None = None) -> np.ndarray:
    """Eigenvalues of the (x, v, theta, omega) block with current inputs (rad/s)."""
    A, _ = linearize(_params(params), inputs="current")
    return np.linalg.eigvals(A[:4, :4])


def markdown_table(params: Mapping[str, float] | None = None) -> str:
    """The derived and printed coefficients side by side, as a Markdown table."""
    d, pr = derived(params), printed(params)
    lines = ["| coefficient | derived (this model) | paper eq. 12 as printed | printed/derived |",
             "| --- | ---: | ---: | ---: |"]
    for n in NAMES:
        ratio = pr[n] / d[n] if d[n] != 0 else float("nan")
        lines.append(f"| {n} | {d[n]:.6g} | {pr[n]:.6g} | {ratio:.4g} |")
    return "\n".join(lines)


def parameters_markdown() -> str:
    """Every parameter of ``fmu/variables.toml`` with value, unit, source and meaning."""
    from scorpio.fmu.variables import load_variables

    lines = ["| parameter | value | unit | source | description |",
             "| --- | ---: | --- | --- | --- |"]
    for v in load_variables():
        if v.causality == "parameter":
            value = int(v.start) if v.type == "Integer" else v.start
            text = v.description.replace("|", "\\|")
            lines.append(f"| `{v.name}` | {value} | {v.unit or '–'} | {v.source} | {text} |")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    print(parameters_markdown())
    print()
    print(markdown_table())
    poles = pitch_poles()
    print()
    print("pitch-block eigenvalues (current inputs, default frictions off):",
          ", ".join(f"{z.real:.4g}" + (f"{z.imag:+.4g}j" if z.imag else "") for z in poles))
