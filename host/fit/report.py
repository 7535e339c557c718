"""What the data determines: standard errors from the Jacobian, correlations, singular values.

With J the Jacobian of the residuals in the fitted coordinates z (ln value for log-scale keys) and
s_c^2 the residual variance of each channel (eps, P) at the solution, the covariance of the estimate is
the sandwich (J^T J)^+ J^T diag(s_c^2) J (J^T J)^+ (pseudo-inverse by SVD); with one channel it is
s^2 (J^T J)^+. For a log-scale key the standard error of z is the relative standard error of the value.
The singular values are those of the noise-whitened Jacobian (rows divided by s_c): along its right
singular vector v_i the data fix sum_j v_ij z_j to a standard error of 1 / singular value.
A key is poorly determined when its relative standard error exceeds POOR_REL_SE, a combination when
its standard error does.
"""
from __future__ import annotations

import numpy as np

from .params import Param

POOR_REL_SE = 0.01       # relative standard error above which a key or combination is flagged
RANK_TOL = 1e-12         # singular values below this times the largest count as zero


def _coordinate(p: Param) -> str:
    return f"ln({p.key})" if p.log else p.key


def identifiability(params: list[Param], z: np.ndarray, J: np.ndarray, r: np.ndarray,
                    channels: dict[str, int] | None = None) -> dict:
    """channels: name -> number of residual rows, in the order of r (default: one channel)."""
    m, n = J.shape
    dof = max(m - n, 1)
    channels = channels or {"all": m}
    sizes = list(channels.values())
    var_rows = np.concatenate([np.full(k, float(rc @ rc) / max(k - n * k / m, 1.0))
                               for k, rc in zip(sizes, np.split(r, np.cumsum(sizes)[:-1]))])
    U, sv_raw, Vt_raw = np.linalg.svd(J, full_matrices=False)
    keep_raw = sv_raw > RANK_TOL * (sv_raw[0] if sv_raw.size and sv_raw[0] > 0 else 1.0)
    inv = np.where(keep_raw, 1.0 / np.where(keep_raw, sv_raw, 1.0) ** 2, 0.0)
    P = (Vt_raw.T * inv) @ Vt_raw                                  # (J^T J)^+
    cov = P @ (J.T * var_rows) @ J @ P
    se_z = np.sqrt(np.maximum(np.diag(cov), 0.0))
    Jw = J / np.sqrt(np.maximum(var_rows, 1e-300))[:, None]
    _, sv, Vt = np.linalg.svd(Jw, full_matrices=False)
    keep = sv > RANK_TOL * (sv[0] if sv.size and sv[0] > 0 else 1.0)
    # a direction with zero singular value leaves its keys undetermined: infinite standard error
    null = Vt_raw[~keep_raw]
    if null.size:
        touched = np.any(np.abs(null) > 1e-8, axis=0)
        se_z = np.where(touched, np.inf, se_z)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se_z, se_z)
    corr = np.where(np.isfinite(corr), corr, np.nan)
    np.fill_diagonal(corr, 1.0)
    keys = []
    for p, zi, se in zip(params, z, se_z):
        value = p.from_z(zi)
        if p.log:
            rel, se_value = se, value * se
        else:
            se_value = se
            rel = se / abs(value) if value != 0 else np.inf
        keys.append(dict(key=p.key, value=value, standard_error=se_value, relative_standard_error=rel,
                         scale="log" if p.log else "linear", bounds=[p.lower, p.upper],
                         at_bound=bool(np.isclose(zi, p.z_bounds[0]) or np.isclose(zi, p.z_bounds[1])),
                         poorly_determined=bool(not rel <= POOR_REL_SE)))
    combos = []
    for i, v in enumerate(Vt):
        spread = 1.0 / sv[i] if sv[i] > 0 and keep[i] else np.inf
        if spread > POOR_REL_SE:
            v = v * np.sign(v[np.argmax(np.abs(v))])
            terms = sorted(((c, p) for c, p in zip(v, params) if abs(c) >= 0.1), key=lambda t: -abs(t[0]))
            combos.append(dict(combination=" ".join(f"{c:+.2f} {_coordinate(p)}" for c, p in terms),
                               vector=v.tolist(), singular_value=float(sv[i]), standard_error=float(spread)))
    sigma = {c: float(np.sqrt(v[0])) for c, v in zip(channels, np.split(var_rows, np.cumsum(sizes)[:-1]))}
    return dict(residual_sigma=sigma, degrees_of_freedom=dof, keys=keys, correlation=corr.tolist(),
                singular_values=sv.tolist(), condition_number=float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf,
                poorly_determined_combinations=combos, poor_rel_se=POOR_REL_SE)


def residual_stats(pred: dict, data) -> dict:
    """rms and max |model - data| per channel, SI units."""
    out = {}
    for c in data.channels:
        d = pred[c] - getattr(data, c)
        out[c] = dict(rms=float(np.sqrt(np.mean(d * d))), max=float(np.max(np.abs(d))),
                      rms_relative_to_spread=float(np.sqrt(np.mean(d * d)) / (np.std(getattr(data, c)) or 1.0)))
    return out


def summary_lines(ident: dict) -> list[str]:
    """The human-readable verdict: one line per key, then the combinations the data does not fix."""
    lines = []
    for k in ident["keys"]:
        se = k["relative_standard_error"]
        se_text = "undetermined" if not np.isfinite(se) else f"+- {100 * se:.2g} %"
        flag = " POORLY DETERMINED by these data" if k["poorly_determined"] else ""
        bound = " (at a bound)" if k["at_bound"] else ""
        lines.append(f"{k['key']} = {k['value']:.6g} {se_text}{bound}{flag}")
    for c in ident["poorly_determined_combinations"]:
        lines.append(f"not determined: {c['combination']} (standard error {c['standard_error']:.3g})")
    return lines
