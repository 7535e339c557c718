"""Identification of the HEM from measured loops: `hemsmc fit`.

data (CSV with named columns and units -> SI samples) · params (config keys, scales, bounds)
· objective (the model of many parameter sets side by side, weighted residuals, batched Jacobian)
· solve (scipy.optimize.least_squares, multi-start, polish) · report (standard errors, correlation,
singular values, poorly determined combinations) · figures · driver (one fit into a directory)
· command (the arguments of `hemsmc fit`) · synthetic (model loops for checks and benches).
"""


class FitInputError(ValueError):
    """Bad data or fit arguments: one line naming the field and what is allowed (exit status 2)."""
